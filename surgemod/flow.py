"""Optical flow from the reference frame to every frame, with a forward–backward reliability map.

Flow is always reference frame (frame 0) → frame t, initialised with the result for t−1, so the
output is a displacement relative to rest, never a frame-to-frame velocity (estimator.md §1).
The arrays hold OpenCV's order (dx right, dy down) in pixels; `FlowFrame.uv()` returns the
estimator's image-space convention: **u right, v up, so v = −dy**.

Methods: OpenCV DIS (default, preset medium; fast for live), Farneback, and RAFT through torch +
torchvision from a local weights file only (never downloaded).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

import cv2
import numpy as np
from tqdm import tqdm

from surgemod.ahead import read_ahead
from surgemod.clip import Clip
from surgemod.errors import ConfigError, InputFileError, MaskSizeError, MissingDependencyError
from surgemod.window import DEFAULT_MARGIN_PX, Window, pixel_grid

__all__ = [
    "FlowConfig",
    "FlowFrame",
    "ToolMask",
    "ColourToolMask",
    "ArrayToolMask",
    "VideoToolMask",
    "iter_flow",
    "forward_backward_reliability",
    "photometric_reliability",
    "make_flow_engine",
    "flow_window",
]

FlowMethod = Literal["dis", "farneback", "raft"]
DisPreset = Literal["ultrafast", "fast", "medium"]
_DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


@dataclass(frozen=True, kw_only=True)
class FlowConfig:
    """How flow is computed.

    :param method: "dis" (default), "farneback" or "raft".
    :param dis_preset: DIS preset "ultrafast", "fast" or "medium".
    :param fb_check: compute the backward flow too and mark pixels failing the forward–backward test.
    :param fb_alpha: relative tolerance of the test |f + b|² < α(|f|² + |b|²) + β.
    :param fb_beta_px2: absolute tolerance β of the test, in px².
    :param fb_coarser: compute the backward flow of the test this many DIS pyramid levels coarser than the
        forward flow (1: half the resolution, a third of the work); the test's tolerance (β = 0.5 px²,
        0.7 px) is far above what the coarser level loses on tissue, so it flags the same occlusions. 0:
        the same resolution. The forward flow, the displacement, is never coarsened.
    :param photo_threshold_gray: also mark pixels whose brightness residual |I_ref(p) − I_t(p + f(p))|
        (Gaussian-smoothed, σ 1.5 px) exceeds this many gray levels: catches occluders that DIS
        fills with a smooth, forward–backward-consistent flow. None turns the test off.
    :param tool_dilate_px: grow the tool mask by this many pixels before masking.
    :param paint_tool: replace the (grown) tool pixels of each frame, and those of the reference frame,
        by the reference frame's before the flow, so the moving silhouette cannot drag the flow of the
        tissue around it (the pixels stay unreliable).
    :param window_margin_px: compute the flow only on the organ mask's bounding box grown by this many
        pixels and laid on DIS's grid (:func:`flow_window`; the estimator reads no flow outside the mask);
        None: the whole frame.
    :param raft_weights: local RAFT (torchvision raft_large) state-dict file; required for "raft".
    :param raft_iters: RAFT refinement iterations.
    :param device: torch device for RAFT ("cpu", "cuda").
    """

    method: FlowMethod = "dis"
    dis_preset: DisPreset = "medium"
    fb_check: bool = True
    fb_alpha: float = 0.01
    fb_beta_px2: float = 0.5
    fb_coarser: int = 1
    photo_threshold_gray: float | None = 20.0
    tool_dilate_px: int = 3
    paint_tool: bool = True
    window_margin_px: int | None = DEFAULT_MARGIN_PX
    raft_weights: Path | None = None
    raft_iters: int = 12
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.method not in ("dis", "farneback", "raft"):
            raise ConfigError("flow.method", self.method, "one of dis, farneback, raft")
        if self.dis_preset not in _DIS_PRESETS:
            raise ConfigError("flow.dis_preset", self.dis_preset, f"one of {', '.join(_DIS_PRESETS)}")
        if not (self.fb_alpha >= 0 and self.fb_beta_px2 >= 0):
            raise ConfigError("flow.fb_alpha/fb_beta_px2", (self.fb_alpha, self.fb_beta_px2), ">= 0")
        if self.photo_threshold_gray is not None and not self.photo_threshold_gray > 0:
            raise ConfigError(
                "flow.photo_threshold_gray",
                self.photo_threshold_gray,
                "a positive number of gray levels or None",
            )
        if self.tool_dilate_px < 0:
            raise ConfigError("flow.tool_dilate_px", self.tool_dilate_px, ">= 0")
        if self.fb_coarser not in (0, 1, 2):
            raise ConfigError("flow.fb_coarser", self.fb_coarser, "0, 1 or 2 pyramid levels")
        if self.window_margin_px is not None and self.window_margin_px < 0:
            raise ConfigError("flow.window_margin_px", self.window_margin_px, ">= 0 px, or None for the whole frame")
        if self.raft_iters < 1:
            raise ConfigError("flow.raft_iters", self.raft_iters, ">= 1")


@dataclass(frozen=True, kw_only=True)
class FlowFrame:
    """Flow from the reference frame to frame `index`.

    :param flow: ndarray, shape (H, W, 2), float32, px, OpenCV order (dx right, dy down), on the
        reference-frame grid.
    :param reliable: ndarray, shape (H, W), bool: passed the forward–backward test and not under the tool.
    :param frame: ndarray, shape (H, W, 3), uint8 RGB: frame `index`.
    """

    index: int
    flow: np.ndarray
    reliable: np.ndarray
    frame: np.ndarray

    def uv(self) -> np.ndarray:
        """Displacement as (2, H, W) float32 px in image space: u right, v up (v = −dy)."""
        return np.stack([self.flow[..., 0], -self.flow[..., 1]])


class ToolMask(Protocol):
    """Pixels covered by the tool in frame `index` of the clip: (H, W) bool, True = tool."""

    def __call__(self, index: int, frame: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True, kw_only=True)
class ColourToolMask:
    """Tool = pixels whose RGB lies in [lo, hi] per channel (e.g. a grey or green instrument)."""

    lo_rgb: tuple[int, int, int]
    hi_rgb: tuple[int, int, int]

    def __call__(self, index: int, frame: np.ndarray) -> np.ndarray:
        return cv2.inRange(frame, np.array(self.lo_rgb, np.uint8), np.array(self.hi_rgb, np.uint8)) > 0


@dataclass(frozen=True, kw_only=True, eq=False)
class ArrayToolMask:
    """Tool masks known in advance, e.g. the tool geometry rendered by a simulator.

    :param masks: ndarray, shape (T, H, W), bool, one mask per clip frame.
    """

    masks: np.ndarray

    def __call__(self, index: int, frame: np.ndarray) -> np.ndarray:
        return np.asarray(self.masks[index], bool)


class VideoToolMask:
    """Tool masks from a mask video (same size and frame count as the clip; bright = tool)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise InputFileError(self.path, "no such tool-mask video")
        self._cap: cv2.VideoCapture | None = None
        self._next = 0

    def __call__(self, index: int, frame: np.ndarray) -> np.ndarray:
        if self._cap is None or index < self._next:
            if self._cap is not None:
                self._cap.release()
            self._cap, self._next = cv2.VideoCapture(str(self.path)), 0
        img = None
        while self._next <= index:
            ok, img = self._cap.read()
            if not ok:
                raise InputFileError(self.path, f"tool-mask video ends before frame {index}")
            self._next += 1
        assert img is not None
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) > 127


FlowEngine = Callable[[np.ndarray, np.ndarray, np.ndarray | None], np.ndarray]


def _gray(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def make_flow_engine(config: FlowConfig, *, coarser: int = 0) -> tuple[FlowEngine, bool]:
    """A function (ref, cur, init) -> (H, W, 2) float32 flow, and whether it takes gray images.

    ``coarser``: DIS stops this many pyramid levels above its preset's finest scale (the others ignore it).
    """
    if config.method == "dis":
        dis = cv2.DISOpticalFlow_create(_DIS_PRESETS[config.dis_preset])
        dis.setFinestScale(dis.getFinestScale() + coarser)

        def run_dis(a: np.ndarray, b: np.ndarray, init: np.ndarray | None) -> np.ndarray:
            # DIS uses a same-size CV_32FC2 input flow as its initialisation
            return dis.calc(a, b, None if init is None else init.copy())

        return run_dis, True
    if config.method == "farneback":

        def run_fb(a: np.ndarray, b: np.ndarray, init: np.ndarray | None) -> np.ndarray:
            flags = 0 if init is None else cv2.OPTFLOW_USE_INITIAL_FLOW
            flow = None if init is None else init.copy()
            return cv2.calcOpticalFlowFarneback(a, b, flow, 0.5, 4, 15, 5, 5, 1.1, flags)

        return run_fb, True
    from surgemod.raft import make_raft_engine

    return make_raft_engine(config), False


#: (finest scale, patch size, patch stride) of OpenCV's DIS presets (``cv2.DISOpticalFlow_create(preset)``)
_DIS_GRID = {"ultrafast": (2, 8, 4), "fast": (2, 8, 4), "medium": (1, 8, 3)}


def flow_window(mask: np.ndarray, config: FlowConfig) -> Window:
    """The window the flow runs on: the organ mask's bounding box grown by ``config.window_margin_px``, laid on DIS's
    grid of the whole frame.

    DIS builds a pyramid (2× steps down to a coarsest scale it picks from the image's size) and lays a grid of
    patches every ``stride`` pixels of each level from the image's corner. A window that starts on a multiple of
    stride × 2^coarsest, spans whole pyramid steps and keeps the frame's coarsest scale sees the same pyramid
    pixels and the same patches as the whole frame; only what lies beyond its edges differs. On realistic bench
    footage (overhead view) that brought the flow inside the mask within 0.002–0.008 px of the whole frame's,
    against 0.013–0.033 px for a window off the grid.
    """
    h, w = mask.shape
    window = Window.around(mask, margin_px=config.window_margin_px)
    if config.method != "dis" or window == Window.full((h, w)):
        return window
    finest, patch, stride = _DIS_GRID[config.dis_preset]
    # OpenCV's choice (dis_flow.cpp): min(int(log2(max side / (4 · patch)) + 0.5), int(log2(min side / patch)))
    coarsest = max(finest, min(int(math.log2(max(h, w) / (4.0 * patch)) + 0.5), int(math.log2(min(h, w) / patch))))
    sides = (patch << coarsest, math.ceil(4 * patch * 2 ** (coarsest - 0.5)))  # the least that keeps that scale
    return window.on_grid((h, w), origin_step=stride << coarsest, size_step=1 << coarsest, min_sides=sides)


def forward_backward_reliability(
    fwd: np.ndarray, bwd: np.ndarray, *, alpha: float = 0.01, beta_px2: float = 0.5
) -> np.ndarray:
    """Pixels whose forward flow is undone by the backward flow: |f + b(p + f)|² < α(|f|² + |b|²) + β.

    :param fwd: ndarray, shape (H, W, 2), px: flow ref → t on the reference grid.
    :param bwd: ndarray, shape (H, W, 2), px: flow t → ref on the grid of frame t.
    :returns: ndarray, shape (H, W), bool; pixels mapped outside the image are unreliable.
    """
    h, w = fwd.shape[:2]
    xs, ys = pixel_grid(h, w)
    mx, my = xs + fwd[..., 0], ys + fwd[..., 1]
    b = cv2.remap(bwd, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    fx, fy, bx, by = fwd[..., 0], fwd[..., 1], b[..., 0], b[..., 1]
    err = (fx + bx) ** 2 + (fy + by) ** 2
    tol = alpha * (fx * fx + fy * fy + bx * bx + by * by) + beta_px2
    inside = (mx >= 0) & (mx <= w - 1) & (my >= 0) & (my <= h - 1)
    return (err < tol) & inside


def photometric_reliability(
    ref_gray: np.ndarray,
    cur_gray: np.ndarray,
    fwd: np.ndarray,
    *,
    threshold_gray: float,
    sigma_px: float = 1.5,
) -> np.ndarray:
    """Pixels whose smoothed brightness residual |I_ref(p) − I_t(p + f(p))| is below threshold_gray, (H, W) bool."""
    h, w = ref_gray.shape
    xs, ys = pixel_grid(h, w)
    warped = cv2.remap(
        cur_gray.astype(np.float32),
        xs + fwd[..., 0],
        ys + fwd[..., 1],
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    res = cv2.GaussianBlur(np.abs(ref_gray.astype(np.float32) - warped), (0, 0), sigma_px)
    return res < threshold_gray


def _grow(mask: np.ndarray, px: int) -> np.ndarray:
    """``mask`` dilated by a disc of radius ``px``."""
    if px <= 0:
        return mask
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
    return cv2.dilate(mask.astype(np.uint8), k) > 0


def _tool_on_ref_grid(tool: np.ndarray, fwd: np.ndarray, dilate_px: int) -> np.ndarray:
    """Tool pixels of frame t pulled back to the reference grid through the flow (p -> p + f(p))."""
    t = _grow(tool, dilate_px).astype(np.uint8)
    h, w = t.shape
    xs, ys = pixel_grid(h, w)
    pulled = cv2.remap(
        t, xs + fwd[..., 0], ys + fwd[..., 1], cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT
    )
    return pulled > 0


def iter_flow(
    clip: Clip,
    *,
    config: FlowConfig | None = None,
    tool_mask: ToolMask | None = None,
    progress: bool = False,
) -> Iterator[FlowFrame]:
    """Yield one FlowFrame per clip frame: flow frame 0 → frame t, warm-started from t−1.

    Frame 0 gets zero flow. With `config.fb_check` the backward flow t → 0 (also warm-started) is
    computed and pixels failing the forward–backward test are marked unreliable; so are pixels
    failing the brightness-residual test (`photo_threshold_gray`) and pixels under the tool, in
    frame t (pulled back to the reference grid through the flow) or in the reference frame. The flows of
    the next frame are computed on a second thread while this one's reliability is tested (the backward
    flow on a third); what comes out is what one thread computes, in order.
    """
    config = config or FlowConfig()
    engine, gray = make_flow_engine(config)
    # the backward flow (frame t -> reference) runs on a thread of its own while the forward one runs: OpenCV
    # releases the GIL, so on two cores they take the time of one. Its own engine: DIS keeps buffers per call.
    # RAFT holds a network per engine and torch threads itself: it stays one engine, one call after the other.
    concurrent = config.fb_check and config.method != "raft"
    backward_engine = make_flow_engine(config, coarser=config.fb_coarser)[0] if concurrent else engine
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="flow:backward") if concurrent else None
    try:
        yield from _flow_frames(clip, config, engine, backward_engine, pool, gray, tool_mask, progress)
    finally:
        if pool is not None:
            pool.shutdown(wait=True)


@dataclass(frozen=True, eq=False)
class _Flows:
    """One frame's flows as :func:`_compute_flows` hands them on: what the reliability tests then need."""

    index: int
    recorded: np.ndarray
    gray: np.ndarray
    tool: np.ndarray | None
    fwd: np.ndarray
    bwd: np.ndarray | None


def _flow_frames(clip: Clip, config: FlowConfig, engine: FlowEngine, backward_engine: FlowEngine,
                 pool: ThreadPoolExecutor | None, gray: bool, tool_mask: ToolMask | None,
                 progress: bool) -> Iterator[FlowFrame]:  # fmt: skip
    """The body of :func:`iter_flow` (which owns the backward flow's thread): the flows of frame t+1 are computed
    on a second thread while frame t's reliability is tested here (the flows depend only on the flows before)."""
    hw = clip.frame_hw
    assert hw is not None
    ref_gray: np.ndarray | None = None
    ref_tool: np.ndarray | None = None  # tissue hidden by the tool in the reference frame: never reliable
    flows = _compute_flows(clip, config, engine, backward_engine, pool, gray, tool_mask, progress)
    for f in read_ahead(flows, depth=2, name="surgemod:flow"):
        if ref_gray is None:
            ref_gray = f.gray
            reliable = np.ones(hw, bool)
        else:
            reliable = np.ones(hw, bool) if f.bwd is None else \
                forward_backward_reliability(f.fwd, f.bwd, alpha=config.fb_alpha, beta_px2=config.fb_beta_px2)
            if config.photo_threshold_gray is not None:
                reliable &= photometric_reliability(ref_gray, f.gray, f.fwd, threshold_gray=config.photo_threshold_gray)
        if f.tool is not None:
            covered = _tool_on_ref_grid(f.tool, f.fwd, config.tool_dilate_px)
            if ref_tool is None:
                ref_tool = covered
            reliable = reliable & ~covered & ~ref_tool
        yield FlowFrame(index=f.index, flow=f.fwd, reliable=reliable, frame=f.recorded)


def _compute_flows(clip: Clip, config: FlowConfig, engine: FlowEngine, backward_engine: FlowEngine,
                   pool: ThreadPoolExecutor | None, gray: bool, tool_mask: ToolMask | None,
                   progress: bool) -> Iterator[_Flows]:  # fmt: skip
    """Each frame checked, its tool painted out, and its forward (and backward) flow, warm-started from the last."""
    hw = clip.frame_hw
    assert hw is not None
    ref_img: np.ndarray | None = None
    fwd_prev: np.ndarray | None = None
    bwd_prev: np.ndarray | None = None
    ref_frame: np.ndarray | None = None
    ref_painted: np.ndarray | None = None  # the reference frame's tool pixels, grown
    frames = tqdm(clip.iter_frames(), total=clip.n_frames, desc="flow", unit="frame", disable=not progress)
    for i, frame in enumerate(frames):
        if frame.shape[:2] != hw:
            raise InputFileError(
                clip.source, f"frame {i} is {frame.shape[1]}x{frame.shape[0]}, expected {hw[1]}x{hw[0]}"
            )
        tool: np.ndarray | None = None
        if tool_mask is not None:
            tool = np.asarray(tool_mask(i, frame), bool)
            if tool.shape != hw:
                raise MaskSizeError(f"tool mask of frame {i}", tool.shape, hw)  # type: ignore[arg-type]
        recorded = frame
        if tool is not None and config.paint_tool:
            grown = _grow(tool, config.tool_dilate_px)
            if ref_frame is None:
                ref_frame, ref_painted = frame, grown
            paint = grown | ref_painted  # type: ignore[operator]
            frame = frame.copy()
            frame[paint] = ref_frame[paint]
        g = _gray(frame)
        img = g if gray else frame
        bwd = None
        if ref_img is None:
            ref_img = img
            fwd = np.zeros((*hw, 2), np.float32)
        else:
            backward = None if pool is None else pool.submit(backward_engine, img, ref_img, bwd_prev)
            fwd = engine(ref_img, img, fwd_prev)
            if config.fb_check:
                bwd = backward_engine(img, ref_img, bwd_prev) if backward is None else backward.result()
                bwd_prev = bwd
        fwd_prev = fwd
        yield _Flows(index=i, recorded=recorded, gray=g, tool=tool, fwd=fwd, bwd=bwd)


def check_raft_available(config: FlowConfig) -> None:
    """Raise MissingDependencyError naming whatever RAFT lacks (package and/or weights file)."""
    missing = []
    try:
        import torchvision  # noqa: F401
    except ImportError:
        missing.append("the 'torchvision' package (pip install torchvision)")
    if config.raft_weights is None:
        missing.append("a local weights file (--raft-weights PATH, a torchvision raft_large state dict)")
    elif not Path(config.raft_weights).is_file():
        missing.append(f"the weights file {config.raft_weights} (not found)")
    if missing:
        raise MissingDependencyError(
            "RAFT optical flow", " and ".join(missing), "nothing is downloaded; or use --flow dis"
        )
