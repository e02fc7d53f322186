"""Rest-relative displacement of the organ-mask pixels, frame by frame: flow → filtering → mask.

This is x_t ∈ R^{2N} of estimator.md §1 (u of the N mask pixels, then v; u right, v up, px),
produced lazily so that neither the flow nor x is ever held for the whole clip. With ``depth`` on an
RGB-D clip it is x_t ∈ R^{3N}: u, v, then w, the change of depth at each tracked point in
pixel-equivalent units (:mod:`surgemod.depth`; positive away from the camera, into the tissue).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass, replace

import cv2
import numpy as np

from surgemod.ahead import read_ahead
from surgemod.clip import Clip
from surgemod.depth import depth_displacement, mean_depth
from surgemod.errors import InputFileError, MaskSizeError
from surgemod.filtering import FilterConfig, contrast_weight, masked_vector, normalized_convolution
from surgemod.flow import FlowConfig, ToolMask, flow_window, iter_flow
from surgemod.masks import check_mask
from surgemod.robust import RobustConfig, Stabiliser, global_shift, specular_mask
from surgemod.window import Window

__all__ = ["DisplacementFrame", "iter_displacements"]


@dataclass(frozen=True, kw_only=True, eq=False)
class DisplacementFrame:
    """One frame's filtered, masked displacement.

    :param x: ndarray, shape (2N,) or, with depth, (3N,), float32, px: u of the mask pixels, then v (v up),
        then w (into the tissue).
    :param reliable_fraction: share of mask pixels that passed the reliability tests.
    :param frame: ndarray, shape (H, W, 3), uint8 RGB: the frame as recorded, whole (for overlays and the
        modes' reference picture; the flow ran on its window moved back onto frame 0).
    :param shift_px: the global (dx right, dy down) translation removed from the flow, px (zero when off).
    :param reliable_px: ndarray, shape (N,), bool: which mask pixels had reliable flow (the others are
        filled from their neighbours).
    """

    index: int
    x: np.ndarray
    reliable_fraction: float
    frame: np.ndarray
    shift_px: tuple[float, float] = (0.0, 0.0)
    reliable_px: np.ndarray | None = None


def iter_displacements(
    clip: Clip,
    mask: np.ndarray,
    *,
    flow: FlowConfig | None = None,
    filtering: FilterConfig | None = None,
    tool_mask: ToolMask | None = None,
    progress: bool = False,
    robust: RobustConfig | None = None,
    reference: np.ndarray | None = None,
    depth: bool = False,
) -> Iterator[DisplacementFrame]:
    """Yield x_t for every frame of the clip (frame 0 is the rest reference, x_0 = 0 up to filtering).

    With ``robust`` (default :class:`RobustConfig`: on) specular highlights are unreliable and the
    median translation of the ``reference`` region ((H, W) bool, default the organ mask) is removed.
    With ``depth`` (the clip must carry depth and the camera's ``fx_px``) x_t has the third component w.
    The flow runs on the window around the mask that ``flow.window_margin_px`` sets
    (:mod:`surgemod.window`), and each frame is read and prepared on a second thread while the flow of the
    one before is computed (:func:`surgemod.ahead.read_ahead`).
    """
    assert clip.frame_hw is not None
    mask = check_mask(mask, clip.frame_hw, what="organ mask")
    flow = flow or FlowConfig()
    filtering = filtering or FilterConfig()
    depths = _depth_frames(clip, filtering.depth_reference_frames) if depth else None
    robust = robust or RobustConfig()
    region = mask if reference is None else check_mask(reference, clip.frame_hw, what="reference region")
    window = flow_window(mask, flow)
    prepared = _Prepared(clip, window, region=region, tool_mask=tool_mask, robust=robust, depths=depths)
    region = window.crop(region)
    flat = np.flatnonzero(window.crop(mask).ravel())
    weight: np.ndarray | None = None
    ref_spec: np.ndarray | None = None
    tools = None if tool_mask is None else prepared.tool_mask
    for ff in iter_flow(prepared.clip, config=flow, tool_mask=tools, progress=progress):
        raw, moved, z_t = prepared.pop(ff.index)
        if weight is None:  # the flow lives on the reference grid: weight by the reference contrast
            gray = cv2.cvtColor(ff.frame, cv2.COLOR_RGB2GRAY)
            weight = contrast_weight(gray, sigma_px=filtering.sigma_px, weighting=filtering.weighting)
            ref_spec = specular_mask(ff.frame, robust) if robust.specular else None
        reliable = ff.reliable
        if ref_spec is not None:  # a highlight hides the tissue where it is in either frame
            reliable = reliable & ~ref_spec & ~specular_mask(ff.frame, robust)
        flow_px, shift = ff.flow, (0.0, 0.0)
        if robust.global_motion and ff.index > 0:  # what the stabiliser left: the flow's median on the region
            s = global_shift(ff.flow, region & reliable, min_px=robust.min_reference_px)
            if s is not None:
                flow_px = ff.flow - s
            shift = (moved[0] + (0.0 if s is None else float(s[0])), moved[1] + (0.0 if s is None else float(s[1])))
        certainty = weight * reliable
        uv = np.stack([flow_px[..., 0], -flow_px[..., 1]])  # u right, v up
        uv = normalized_convolution(uv, certainty, sigma_px=filtering.sigma_px, eps_rel=filtering.eps_rel)
        x = masked_vector(uv, flat)
        if z_t is not None:
            assert depths is not None and prepared.z_0 is not None
            x = np.concatenate([x, _w_component((z_t, prepared.z_0, depths.fx_px), ff, moved, region & reliable,
                                                certainty, flat, filtering, robust)])  # fmt: skip
        yield DisplacementFrame(
            index=ff.index,
            x=x,
            reliable_fraction=float(reliable.ravel()[flat].mean()),
            frame=raw,
            shift_px=shift,
            reliable_px=reliable.ravel()[flat],
        )


class _Prepared:
    """The clip's frames read, checked and prepared on a second thread, ahead of the flow: each frame's window
    (moved back onto frame 0 by the stabiliser when ``robust.global_motion``), and beside it, by frame
    index, the frame as recorded, the shift undone, the tool's pixels (found once, on the recorded frame)
    and the window of the frame's depth."""

    def __init__(self, clip: Clip, window: Window, *, region: np.ndarray, tool_mask: ToolMask | None,
                 robust: RobustConfig, depths: _DepthFrames | None):  # fmt: skip
        self.source, self.window, self.robust, self.depths = clip, window, robust, depths
        self.tool = tool_mask
        self.stabiliser = Stabiliser(region, min_px=robust.min_reference_px, window=window,
                                     interpolation=robust.register_interpolation) \
            if robust.global_motion else None  # fmt: skip
        self.z_0 = None if depths is None or depths.reference is None else window.crop(depths.reference)
        self._side: dict[int, tuple[np.ndarray, tuple[float, float], np.ndarray | None]] = {}
        self._tools: dict[int, np.ndarray] = {}
        self.clip = replace(clip, frames=self._frames, frame_hw=window.hw, source_start=0, depth=None)

    def tool_mask(self, index: int, frame: np.ndarray) -> np.ndarray | None:
        """The window of frame ``index``'s tool mask (a :class:`ToolMask` for the flow), found by the reader."""
        return self._tools.pop(index, None)

    def pop(self, index: int) -> tuple[np.ndarray, tuple[float, float], np.ndarray | None]:
        """(frame ``index`` as recorded, the (dx, dy) px the stabiliser undid, the window of its depth or None)."""
        return self._side.pop(index)

    def _frames(self, _start: int, _stop: int) -> Iterator[np.ndarray]:
        return read_ahead(self._prepare(), depth=2, name="surgemod:prepare")

    def _prepare(self) -> Iterator[np.ndarray]:
        win, hw, robust = self.window, self.source.frame_hw, self.robust
        for i, frame in enumerate(self.source.iter_frames()):
            if frame.shape[:2] != hw:
                raise InputFileError(self.source.source, f"frame {i} is {frame.shape[1]}x{frame.shape[0]}, "
                                                         f"expected {hw[1]}x{hw[0]}")  # fmt: skip
            tool = None
            if self.tool is not None:
                tool = np.asarray(self.tool(i, frame), bool)
                if tool.shape != hw:
                    raise MaskSizeError(f"tool mask of frame {i}", tool.shape, hw)  # type: ignore[arg-type]
                tool = win.crop(tool)
                self._tools[i] = tool
            z_t = None if self.depths is None else win.crop(next(self.depths)[0])
            view, shift = win.crop(frame), (0.0, 0.0)
            if self.stabiliser is not None:
                exclude = tool
                if robust.specular:
                    spec = specular_mask(view, robust)
                    exclude = spec if exclude is None else exclude | spec
                view, shift = self.stabiliser(frame, exclude)
            self._side[i] = (frame, shift, z_t)
            yield view


class _DepthFrames:
    """The clip's depth frames in step with its flow frames, and the reference depth every w is measured from.

    The reference is the mean of the first ``reference_frames`` depth frames (per pixel, over the frames
    with a return; a hole where fewer than half had one): a single frame's range noise would be one
    fixed pattern in every w, which the modes turn into a constant offset of n. Those frames are read
    ahead and then handed out in turn, so the depth is still read once.
    """

    def __init__(self, clip: Clip, reference_frames: int = 1):
        self.frames = clip.iter_depth()
        self.fx_px = float(clip.fx_px)  # type: ignore[arg-type]
        self.ahead = list(itertools.islice(self.frames, max(1, reference_frames)))
        self.reference = mean_depth(self.ahead) if self.ahead else None

    def __next__(self) -> tuple[np.ndarray, np.ndarray, float]:
        z = self.ahead.pop(0) if self.ahead else next(self.frames, None)
        if z is None or self.reference is None:
            raise InputFileError("depth", "the clip has fewer depth frames than colour frames")
        return z, self.reference, self.fx_px


def _depth_frames(clip: Clip, reference_frames: int) -> _DepthFrames:
    if not clip.has_depth:
        raise InputFileError(clip.source, "RGB-D displacement needs depth aligned to the frames; this clip has none "
                                          "(record with depth, or estimate RGB-only)")  # fmt: skip
    if not clip.fx_px or clip.fx_px <= 0:
        raise InputFileError(clip.source, "RGB-D displacement needs the camera's focal length (a CameraInfo on the "
                                          "camera's info topic); none was found")  # fmt: skip
    return _DepthFrames(clip, reference_frames)


def _w_component(depth: tuple[np.ndarray, np.ndarray, float], ff, moved: tuple[float, float],
                 usable: np.ndarray, certainty: np.ndarray, flat: np.ndarray, filtering: FilterConfig,
                 robust: RobustConfig) -> np.ndarray:  # fmt: skip
    """w of the mask pixels (N,) for one flow frame: depth change at the tracked point, rigid part removed."""
    z_t, z_0, fx = depth
    w, valid = depth_displacement(z_t, z_0, ff.flow, fx_px=fx, camera_shift_px=moved)
    if robust.global_motion and ff.index > 0:  # the tissue moving as one body along the ray: not a deformation
        idx = np.flatnonzero((usable & valid).ravel())
        if idx.size >= robust.min_reference_px:
            w = np.where(valid, w - np.float32(np.median(w.ravel()[idx])), np.float32(0.0))
    filled = normalized_convolution(w[None], certainty * valid, sigma_px=filtering.depth_sigma_px,
                                    eps_rel=filtering.eps_rel)  # fmt: skip
    return filled[0].ravel()[flat].astype(np.float32, copy=False)
