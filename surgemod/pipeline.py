"""High-level estimator: modes from a natural-motion clip, then contact forces from an interaction clip.

Both steps take a `Clip`, so they run the same on a plain video, a recorded MCAP session, or a
simulator's frames:

    modes = compute_modes(natural_clip, organ_mask)                    # (H, W) bool mask
    result = estimate_forces(poke_clip, modes, Roi(box=(x, y, w, h)))  # per-frame u, v, norm
    result.write_csv("forces.csv")

Image-space axes: u right, v up. Force units are arbitrary (see surgemod.solve).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from surgemod.backend import get_backend
from surgemod.clip import Clip
from surgemod.displacement import iter_displacements
from surgemod.errors import ClipTooShortError, ConfigError, InputFileError, MaskSizeError, NoMotionError
from surgemod.filtering import FilterConfig
from surgemod.flow import FlowConfig, ToolMask, check_raft_available
from surgemod.masks import Roi, check_mask
from surgemod.modes import ModeBasis, ModeConfig, StreamingModes, check_clip_length, modes_from_displacements
from surgemod.robust import RobustConfig, force_lowpass, reference_region
from surgemod.solve import RoiSystem, SolveConfig, roi_system, solve_contact_force

__all__ = [
    "ModesPipelineConfig",
    "EstimateConfig",
    "ForceResult",
    "compute_modes",
    "estimate_forces",
    "read_forces_csv",
]


@dataclass(frozen=True, kw_only=True)
class ModesPipelineConfig:
    """Mode step settings.

    :param streaming: running K-bin DFT (memory O(N·K), default) instead of the full FFT (O(N·T)).
    :param backend: "numpy", "torch" or "auto" (torch on a CUDA GPU when present).
    :param robust: camera motion and highlights removed from the flow (on by default; the estimate
        step should use the same).
    :param depth: an RGB-D basis (u, v and w, :mod:`surgemod.depth`): None (default) when the clip carries
        depth and the camera's focal length, True to require it, False for an RGB-only basis.
    """

    modes: ModeConfig = field(default_factory=ModeConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    filtering: FilterConfig = field(default_factory=FilterConfig)
    robust: RobustConfig = field(default_factory=RobustConfig)
    streaming: bool = True
    backend: str = "numpy"
    depth: bool | None = None

    def __post_init__(self) -> None:
        if self.backend not in ("numpy", "torch", "auto"):
            raise ConfigError("backend", self.backend, "one of numpy, torch, auto")


@dataclass(frozen=True, kw_only=True)
class EstimateConfig:
    """Estimate step settings (flow, filtering and robust should match the mode step's)."""

    solve: SolveConfig = field(default_factory=SolveConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    filtering: FilterConfig = field(default_factory=FilterConfig)
    robust: RobustConfig = field(default_factory=RobustConfig)
    backend: str = "numpy"

    def __post_init__(self) -> None:
        if self.backend not in ("numpy", "torch", "auto"):
            raise ConfigError("backend", self.backend, "one of numpy, torch, auto")


def _check_flow(flow: FlowConfig) -> None:
    if flow.method == "raft":
        check_raft_available(flow)


def compute_modes(
    clip: Clip,
    mask: np.ndarray,
    *,
    config: ModesPipelineConfig | None = None,
    tool_mask: ToolMask | None = None,
    progress: bool = False,
) -> ModeBasis:
    """Mode shapes of the natural-motion `clip` over the organ `mask` ((H, W) bool, frame size).

    Raises ClipTooShortError before any flow is computed when the clip has fewer than 2K frames.
    """
    config = config or ModesPipelineConfig()
    assert clip.frame_hw is not None
    mask = check_mask(mask, clip.frame_hw, what="organ mask")
    check_clip_length(clip.n_frames, config.modes.k)  # before any flow is computed
    _check_flow(config.flow)
    be = get_backend(config.backend)
    depth = bool(clip.has_depth and clip.fx_px) if config.depth is None else config.depth
    n_dof = (3 if depth else 2) * int(mask.sum())
    stream = iter_displacements(clip, mask, flow=config.flow, filtering=config.filtering, tool_mask=tool_mask,
                                progress=progress, robust=config.robust, depth=depth)  # fmt: skip
    if config.streaming:
        acc = StreamingModes(
            n_frames=clip.n_frames, n_dof=n_dof, fps=clip.fps, config=config.modes, backend=be
        )
        ref = None
        for d in stream:
            ref = d.frame if ref is None else ref
            acc.update(d.x)
        return _with_modes(acc.finish(mask=mask, ref_frame=ref))
    x = np.empty((clip.n_frames, n_dof), np.float32)
    ref = None
    for d in stream:
        ref = d.frame if ref is None else ref
        x[d.index] = d.x
    return _with_modes(
        modes_from_displacements(x, fps=clip.fps, mask=mask, ref_frame=ref, config=config.modes, backend=be)
    )


#: the strongest kept bin must carry this many times the power of the noise floor (the median bin above
#: the kept band): below it, what the modes hold is camera noise, not the tissue's motion
MIN_MOTION_SNR = 10.0


def motion_snr(basis: ModeBasis) -> float | None:
    """Power of the strongest kept bin over the noise floor (median power above the kept band); None if no band."""
    power = np.asarray(basis.power, np.float64)
    above = power[int(np.max(basis.bins)) + 1 :]
    floor = float(np.median(above)) if len(above) >= 3 else 0.0
    return float(power[np.asarray(basis.bins)].max() / floor) if floor > 0 else None


def _with_modes(basis: ModeBasis) -> ModeBasis:
    """The basis, or a plain error when no frequency bin carried motion above the noise to build a mode from."""
    advice = "the modes would be noise: record a longer clip, or one with pumping or breathing"
    if basis.n_modes == 0:
        raise NoMotionError(f"the natural-motion clip shows no motion in the organ mask ({advice})")
    snr = motion_snr(basis)
    if snr is not None and snr < MIN_MOTION_SNR:
        top = float(np.max(basis.freqs_hz))
        raise NoMotionError(f"the natural-motion clip shows no motion above the noise floor in the organ mask: its "
                            f"strongest kept bin carries {snr:.1f}x the power of the bins above {top:.2f} Hz "
                            f"(at least {MIN_MOTION_SNR:g}x needed; {advice})")  # fmt: skip
    return basis


@dataclass(frozen=True, kw_only=True, eq=False)
class ForceResult:
    """Contact force per frame, image space (u right, v up), arbitrary units.

    :param t_ns: ndarray, shape (T,), int64: frame capture times (the clip's clock).
    :param u, v, norm: ndarray, shape (T,) each.
    :param reliable_fraction: ndarray, shape (T,): share of mask pixels with reliable flow.
    :param q_pred, g: modal series of methods B and C (for force textures), else None.
    :param roi_mean: ndarray, shape (T, 2), px: the mean displacement (u, v) of the ROI's pixels in the
        flow as computed (camera motion left in), the naive baseline that force estimates are scored
        beside (no robustness, no modes, no solve).
    :param shift_px: ndarray, shape (T, 2), px: the global (dx right, dy down) translation removed from
        each frame's flow (zeros with ``robust.global_motion`` off).
    :param roi_reliable_fraction: ndarray, shape (T,): share of the ROI's pixels with reliable flow (the
        tool, highlights and failed flow are not: their displacement is filled in from around them).
    :param lowpass_hz: cut-off of the causal low-pass u and v went through, Hz; None: unsmoothed.
    :param n: ndarray, shape (T,), or None: the force along the camera ray, positive into the tissue, from an
        RGB-D basis (None for RGB-only input: absent, not zero). :param norm3: sqrt(u² + v² + n²) or None.
    """

    t_ns: np.ndarray
    u: np.ndarray
    v: np.ndarray
    norm: np.ndarray
    method: str
    roi: Roi
    fps: float
    reliable_fraction: np.ndarray
    source: str = ""
    q_pred: np.ndarray | None = None
    g: np.ndarray | None = None
    roi_mean: np.ndarray | None = None
    shift_px: np.ndarray | None = None
    roi_reliable_fraction: np.ndarray | None = None
    lowpass_hz: float | None = None
    n: np.ndarray | None = None
    norm3: np.ndarray | None = None

    def warnings(self) -> list[str]:
        """What a user should know before trusting the force: a ROI the masks mostly hid."""
        out = []
        roi = self.roi_reliable_fraction
        if roi is not None and len(roi) > 1 and float(np.median(roi[1:])) < 0.5:
            out.append(f"the ROI is mostly masked (median {100 * float(np.median(roi[1:])):.0f} % of its pixels "
                       "reliable: tool, highlights or failed flow); its force rests on the flow filled in from "
                       "around it: move the ROI off the instrument")  # fmt: skip
        return out

    def write_csv(self, path: str | Path) -> Path:
        """A plain CSV (header first: t_ns,t_s,u,v,norm,reliable_fraction; then n,norm3 from an RGB-D basis)
        and a JSON sidecar beside it.

        The sidecar (``forces.csv`` → ``forces.json``) says what the columns are: source, method, ROI,
        fps, axes and units, so the CSV itself opens in ``pandas.read_csv`` or ``csv.DictReader`` with
        no options. Returns the sidecar's path.
        """
        path = Path(path)
        t0 = int(self.t_ns[0])
        rgbd = self.n is not None and self.norm3 is not None
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(FORCE_COLUMNS + (DEPTH_COLUMNS if rgbd else ()))
            for i in range(len(self.t_ns)):
                row = [int(self.t_ns[i]), f"{(int(self.t_ns[i]) - t0) / 1e9:.9f}", f"{self.u[i]:.9g}",
                       f"{self.v[i]:.9g}", f"{self.norm[i]:.9g}", f"{self.reliable_fraction[i]:.4f}"]  # fmt: skip
                if rgbd:
                    row += [f"{self.n[i]:.9g}", f"{self.norm3[i]:.9g}"]  # type: ignore[index]
                w.writerow(row)
        sidecar = path.with_suffix(".json")
        sidecar.write_text(json.dumps(self.describe(), indent=2) + "\n", encoding="utf-8")
        return sidecar

    def describe(self) -> dict[str, object]:
        """What the CSV's columns are (the JSON sidecar's content)."""
        return {
            "producer": "surgemod estimate",
            "source": self.source,
            "method": self.method,
            "roi": self.roi.describe(),
            "fps": float(self.fps),
            "t0_ns": int(self.t_ns[0]) if len(self.t_ns) else None,
            "columns": {
                "t_ns": "frame capture time, int ns (the clip's clock)",
                "t_s": "seconds since the first frame",
                "u": "image-space force, u right (arbitrary units)",
                "v": "image-space force, v up (arbitrary units)",
                "norm": "sqrt(u^2 + v^2)",
                "reliable_fraction": "share of organ-mask pixels with reliable flow",
                **({} if self.n is None else {
                    "n": "force along the camera ray, positive into the tissue (RGB-D; same units as u and v)",
                    "norm3": "sqrt(u^2 + v^2 + n^2)"}),
            },
            "depth": self.n is not None,
            "lowpass_hz": self.lowpass_hz,
            "note": ("the normal force n comes from the change of depth at each tracked point" if self.n is not None
                     else "out-of-plane force is invisible to 2D flow (RGB-only input: no n column)")
            + ("" if self.lowpass_hz is None else f"; the force passed a causal low-pass at {self.lowpass_hz:g} Hz"),
        }  # fmt: skip


FORCE_COLUMNS = ("t_ns", "t_s", "u", "v", "norm", "reliable_fraction")
#: the columns an RGB-D basis adds
DEPTH_COLUMNS = ("n", "norm3")


def read_forces_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a forces CSV back: {'t_ns', 't_s', 'u', 'v', 'norm', 'reliable_fraction'} arrays."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    cols = {name: [r[i] for r in body] for i, name in enumerate(head)}
    out = {k: np.asarray(v, np.float64) for k, v in cols.items() if k != "t_ns"}
    out["t_ns"] = np.asarray([int(s) for s in cols["t_ns"]], np.int64)
    return out


def estimate_forces(
    clip: Clip,
    modes: ModeBasis,
    roi: Roi,
    *,
    config: EstimateConfig | None = None,
    tool_mask: ToolMask | None = None,
    progress: bool = False,
) -> ForceResult:
    """Contact force in `roi` for every frame of `clip`.

    Frame 0 of `clip` is the rest reference (no contact): flow and force are relative to it. The
    camera must not have moved since the modal clip, since the basis lives on that pixel grid.
    """
    config = config or EstimateConfig()
    assert clip.frame_hw is not None
    if tuple(modes.mask.shape) != tuple(clip.frame_hw):
        raise MaskSizeError("the modes file's organ mask", modes.mask.shape, clip.frame_hw)  # type: ignore[arg-type]
    roi_px = roi.pixels_in(modes.mask)
    if clip.n_frames < 2:
        raise ClipTooShortError(clip.n_frames, 2, "a rest reference frame and at least one more")
    _check_flow(config.flow)
    system = contact_system(modes, roi, config.solve)
    be = get_backend(config.backend)
    need_q = config.solve.method == "C"
    x_roi = np.empty((clip.n_frames, len(system.rows)), np.float32)
    q = np.empty((clip.n_frames, modes.n_modes)) if need_q else None
    rel = np.empty(clip.n_frames)
    shift = np.zeros((clip.n_frames, 2))
    roi_rel = np.ones(clip.n_frames)
    roi_px_idx = system.rows[: system.n_pixels]  # u rows = the ROI pixels' positions in the mask
    if modes.has_depth and not (clip.has_depth and clip.fx_px):
        raise InputFileError(clip.source, "the modes are RGB-D (u, v, w) but this clip has no depth (or no "
                                          "CameraInfo): record it with depth, or compute RGB-only modes")  # fmt: skip
    phi = np.ascontiguousarray(modes.phi, np.float32) if need_q else None
    buf: list[np.ndarray] = []  # C: project frames in batches (one matrix product per 64 frames)

    def flush(end: int) -> None:
        if q is not None and phi is not None and buf:
            q[end - len(buf) : end] = np.stack(buf) @ phi  # Φ orthonormal: least-squares modal coordinates
            buf.clear()

    reference = reference_region(modes.mask, roi_px, min_px=config.robust.min_reference_px)
    stream = iter_displacements(clip, modes.mask, flow=config.flow, filtering=config.filtering, tool_mask=tool_mask,
                                progress=progress, robust=config.robust, reference=reference,
                                depth=modes.has_depth)  # fmt: skip
    for d in stream:
        x_roi[d.index] = d.x[system.rows]
        rel[d.index] = d.reliable_fraction
        shift[d.index] = d.shift_px
        if d.reliable_px is not None:
            roi_rel[d.index] = float(d.reliable_px[roi_px_idx].mean())
        if need_q:
            buf.append(d.x)
            if len(buf) == 64:
                flush(d.index + 1)
    flush(clip.n_frames)
    cf = solve_contact_force(
        x_roi, system, fps=clip.fps, config=config.solve, q_full=q, backend=be, progress=progress
    )
    u, v, n = smoothed_force(cf.u, cf.v, config.robust, clip.fps, n=cf.n)
    return ForceResult(
        n=n,
        norm3=None if n is None else np.sqrt(u * u + v * v + n * n),
        t_ns=clip.t_ns.copy(),
        u=u,
        v=v,
        norm=np.hypot(u, v),
        method=cf.method,
        roi=roi,
        fps=clip.fps,
        reliable_fraction=rel,
        source=clip.source,
        q_pred=cf.q_pred,
        g=cf.g,
        roi_mean=_roi_mean(x_roi, system.n_pixels) + shift * [1.0, -1.0],  # the shift back in (v up): the flow as computed
        shift_px=shift,
        roi_reliable_fraction=roi_rel,
        lowpass_hz=None if force_lowpass(config.robust, clip.fps) is None else config.robust.lowpass_hz,
    )


def contact_system(modes: ModeBasis, roi: Roi, solve: SolveConfig) -> RoiSystem:
    """The solve's rows for ``roi``: u and v from its pixels; with an RGB-D basis, w from the region
    ``solve.depth_roi_scale`` times its size (:class:`surgemod.solve.SolveConfig`)."""
    px = roi.pixels_in(modes.mask)
    if not modes.has_depth:
        return roi_system(modes, px, area_px=roi.area_px)
    wide = roi.grown(solve.depth_roi_scale)
    return roi_system(modes, px, area_px=roi.area_px, depth_pixels=wide.mask(modes.mask.shape) & modes.mask,
                      depth_area_px=wide.area_px)  # fmt: skip


def smoothed_force(u: np.ndarray, v: np.ndarray, robust: RobustConfig, fps: float, *,
                   n: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:  # fmt: skip
    """(u, v, n) through the robust config's causal low-pass (:func:`surgemod.robust.force_lowpass`), or as they are."""
    lowpass = force_lowpass(robust, fps)
    if lowpass is None:
        return u, v, n
    uvn = lowpass(np.stack([u, v] if n is None else [u, v, n], axis=1))
    return uvn[:, 0], uvn[:, 1], (None if n is None else uvn[:, 2])


def _roi_mean(x_roi: np.ndarray, n_roi: int) -> np.ndarray:
    """(T, 2) mean u and v of the ROI rows (the first ``n_roi`` rows are u, the next v; w, if any, after)."""
    p = n_roi
    return np.stack([x_roi[:, :p].mean(axis=1), x_roi[:, p:].mean(axis=1)], axis=1).astype(np.float64)
