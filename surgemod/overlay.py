"""Force-texture video: per-pixel force magnitude and arrows over the clip, plus the contact-force arrow.

Textures of the causal methods (A, disp, vel, acc) come from one flow pass; B and C need their
modal series from the ROI solve first (`estimate_forces`), so they take two flow passes. The
textures are kept at 1/`store_stride` resolution (float32; 2 → 0.6 MB per 640×480 frame) between
the flow pass and the drawing pass, which re-reads only the frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from surgemod.backend import get_backend
from surgemod.clip import Clip
from surgemod.displacement import iter_displacements
from surgemod.errors import ConfigError, InputFileError, MaskSizeError
from surgemod.filtering import unmask
from surgemod.flow import ToolMask
from surgemod.masks import Roi
from surgemod.modes import ModeBasis
from surgemod.pipeline import EstimateConfig, ForceResult, contact_system, estimate_forces, smoothed_force
from surgemod.plots import overlay_frame
from surgemod.solve import solve_contact_force
from surgemod.texture import TextureSolver

__all__ = ["TextureVideo", "render_texture_video"]


@dataclass(frozen=True, kw_only=True)
class TextureVideo:
    """What `render_texture_video` wrote: the file, the magnitude at the top of the colour map, frames."""

    path: Path
    scale: float
    n_frames: int
    contact: ForceResult | None


def render_texture_video(
    clip: Clip,
    modes: ModeBasis,
    out: str | Path,
    *,
    roi: Roi | None = None,
    config: EstimateConfig | None = None,
    tool_mask: ToolMask | None = None,
    store_stride: int = 2,
    grid_px: int = 16,
    progress: bool = False,
) -> TextureVideo:
    """Write an mp4 of the force texture over `clip`; with `roi`, also draw the contact force there."""
    config = config or EstimateConfig()
    method = config.solve.method
    assert clip.frame_hw is not None
    hw = clip.frame_hw
    if tuple(modes.mask.shape) != tuple(hw):
        raise MaskSizeError("the modes file's organ mask", modes.mask.shape, hw)  # type: ignore[arg-type]
    if store_stride < 1:
        raise ConfigError("store_stride", store_stride, ">= 1")
    if method in ("B", "C") and roi is None:
        raise ConfigError("roi", None, f"a region of interest for method {method} textures (--roi x,y,w,h)")
    contact: ForceResult | None = None
    if method in ("B", "C"):
        assert roi is not None
        contact = estimate_forces(clip, modes, roi, config=config, tool_mask=tool_mask, progress=progress)
    elif roi is not None:
        roi.pixels_in(modes.mask)  # fail early on an empty ROI
    be = get_backend(config.backend)
    solver = TextureSolver(modes, fps=clip.fps, config=config.solve, backend=be)
    flat = modes.flat_idx
    small_hw = ((hw[0] + store_stride - 1) // store_stride, (hw[1] + store_stride - 1) // store_stride)
    store = np.zeros((clip.n_frames, *small_hw, 2), np.float32)
    system = contact_system(modes, roi, config.solve) if roi is not None else None
    x_roi = np.zeros((clip.n_frames, len(system.rows)), np.float32) if system is not None else None
    for d in iter_displacements(clip, modes.mask, flow=config.flow, filtering=config.filtering, tool_mask=tool_mask,
                                progress=progress, robust=config.robust, depth=modes.has_depth):  # fmt: skip
        i = d.index
        tex = solver.frame(
            d.x,
            q_pred=None if contact is None or contact.q_pred is None else contact.q_pred[i],
            g=None if contact is None or contact.g is None else contact.g[i],
        )
        img = unmask(tex, flat, hw)  # (2, H, W)
        store[i] = np.moveaxis(img[:, ::store_stride, ::store_stride], 0, -1)
        if x_roi is not None and system is not None:
            x_roi[i] = d.x[system.rows]
    if contact is None and system is not None and x_roi is not None and roi is not None:
        cf = solve_contact_force(x_roi, system, fps=clip.fps, config=config.solve, backend=be)
        u, v, _ = smoothed_force(cf.u, cf.v, config.robust, clip.fps)  # as estimate_forces gives them
        contact = ForceResult(
            t_ns=clip.t_ns.copy(),
            u=u,
            v=v,
            norm=np.hypot(u, v),
            method=cf.method,
            roi=roi,
            fps=clip.fps,
            reliable_fraction=np.full(clip.n_frames, np.nan),
            source=clip.source,
        )
    small_mask = modes.mask[::store_stride, ::store_stride]
    mags = np.hypot(store[..., 0], store[..., 1])[:, small_mask]
    scale = float(np.percentile(mags, 99)) if mags.size else 1.0
    scale = scale if np.isfinite(scale) and scale > 0 else 1.0
    c_scale = 1.0
    if contact is not None:
        peak = float(np.max(contact.norm)) if len(contact.norm) else 0.0
        c_scale = 0.25 * min(hw) / peak if peak > 0 else 1.0

    out = Path(out)
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), float(clip.fps), (hw[1], hw[0]))
    if not writer.isOpened():
        raise InputFileError(out, "OpenCV cannot write this video (use an .mp4 path in an existing folder)")
    try:
        frames = tqdm(
            clip.iter_frames(), total=clip.n_frames, desc="render", unit="frame", disable=not progress
        )
        for i, frame in enumerate(frames):
            tex = cv2.resize(store[i], (hw[1], hw[0]), interpolation=cv2.INTER_LINEAR)
            rgb = overlay_frame(
                frame,
                tex,
                modes.mask,
                scale=scale,
                contact_uv=None if contact is None else (float(contact.u[i]), float(contact.v[i])),
                contact_xy=None if roi is None else roi.centre_xy,
                contact_scale=c_scale,
                grid_px=grid_px,
            )
            writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    finally:
        writer.release()
    return TextureVideo(path=out, scale=scale, n_frames=clip.n_frames, contact=contact)
