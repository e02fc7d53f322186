"""Cutting a session into scored clips: contact groups, segments, the tool painted out, ROI, pump template."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from surgemod.clip import Clip, load_session
from surgemod.errors import InputFileError
from surgemod.evaluation.config import EnvContext, EvaluateConfig
from surgemod.evaluation.groundtruth import (
    SessionStreams,
    tool_masks,
)
from surgemod.flow import ArrayToolMask

__all__ = [
    "ContactGroup",
    "groups",
    "phase_names",
    "prepare",
    "pump_template",
    "pressure_response",
    "roi_box",
    "segment",
    "session_clip",
]


def session_clip(spec: dict[str, Any], root: Path, cfg: EvaluateConfig) -> Clip:
    """The session from ``settle_s`` after its first rest frame (frame 0 must be at rest)."""
    clip = load_session(root / spec["file"]).select_phases("rest", "rest")
    return clip.select_time(cfg.settle_s, None) if cfg.settle_s > 0 else clip


class ContactGroup(NamedTuple):
    """Consecutive trials at one contact point: the point (x, y mm, base frame) and the clip's span (ns)."""

    point_mm: tuple[float, float]
    start_ns: int
    end_ns: int


def groups(streams: SessionStreams, t0_ns: int, t_end_ns: int, rest_s: float | None) -> list[ContactGroup]:
    """One :class:`ContactGroup` per run of consecutive trials at the same point.

    A group starts at the rest phase before its first trial (not before ``t0_ns``) and ends where
    the next group's first trial starts; the last one ends ``rest_s`` after its final rest began
    (before the end-of-session vent).
    """
    trials = [(t, json.loads(d)) for t, k, d in streams.events if k == "trial"]
    rests = [t for t, k, d in streams.events if k == "phase" and d.split()[0] == "rest"]
    if not trials or not rests:
        return []
    runs: list[list[tuple[int, dict]]] = []
    for t, d in trials:
        if runs and tuple(runs[-1][-1][1]["point_mm"]) == tuple(d["point_mm"]):
            runs[-1].append((t, d))
        else:
            runs.append([(t, d)])
    out = []
    for i, run in enumerate(runs):
        start = max(t0_ns, max((r for r in rests if r <= run[0][0]), default=rests[0]))
        if i + 1 < len(runs):
            end = runs[i + 1][0][0]
        else:
            last_rest = max(rests)
            end = (
                min(t_end_ns, last_rest + int(rest_s * 1e9))
                if rest_s and last_rest > run[-1][0]
                else t_end_ns
            )
        x, y = (float(v) for v in run[0][1]["point_mm"])
        out.append(ContactGroup(point_mm=(x, y), start_ns=int(start), end_ns=int(end)))
    return out


def segment(clip: Clip, start_ns: int, end_ns: int) -> Clip:
    """Frames with start_ns <= t < end_ns."""
    keep = np.flatnonzero((clip.t_ns >= start_ns) & (clip.t_ns < end_ns))
    if len(keep) < 4:
        raise InputFileError(clip.source, f"segment {start_ns}..{end_ns} ns holds {len(keep)} frames")
    return clip.slice(int(keep[0]), int(keep[-1]) + 1)


def prepare(
    clip: Clip, env: EnvContext, streams: SessionStreams, cfg: EvaluateConfig
) -> tuple[Clip, ArrayToolMask]:
    """(clip to run the flow on, tool mask) for ``clip``: the tool projected from the arm pose.

    The estimator paints the tool out itself (``FlowConfig.paint_tool``, :attr:`EvaluateConfig.flow`),
    after it has undone the camera's motion: painting before would leave a still patch in a moving frame.
    """
    masks = tool_masks(streams, clip.t_ns, env.camera, env.tool, hw=env.mask.shape)
    return clip, ArrayToolMask(masks=masks)


def roi_box(
    env: EnvContext, contact_mm: tuple[float, float], cfg: EvaluateConfig
) -> tuple[int, int, int, int]:
    """Pixel box around the surface square of side roi_size_mm, roi_offset_mm from the contact towards the camera."""
    c = np.array([contact_mm[0] / 1000.0, contact_mm[1] / 1000.0, env.surface_z_m])
    towards = env.camera.T_base_cam[:2, 3] - c[:2]
    d = towards / (np.linalg.norm(towards) or 1.0)
    centre = c + np.array([*d * cfg.roi_offset_mm / 1000.0, 0.0])
    half = cfg.roi_size_mm / 2000.0
    corners = np.array([centre + [sx * half, sy * half, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
    px = env.camera.project(corners)
    x0, y0 = np.floor(px.min(axis=0)).astype(int)
    x1, y1 = np.ceil(px.max(axis=0)).astype(int)
    return int(x0), int(y0), int(max(2, x1 - x0)), int(max(2, y1 - y0))


def phase_names(clip: Clip) -> list[str]:
    """The phase each frame lies in ("rest" before the first phase event)."""
    ph = sorted((e.t_ns, e.detail) for e in clip.events if e.kind == "phase")
    times = np.array([t for t, _ in ph], np.int64)
    idx = np.searchsorted(times, clip.t_ns, side="right") - 1
    return [ph[i][1] if i >= 0 else "rest" for i in idx]


def pump_template(uv: np.ndarray, t_ns: np.ndarray, rest: np.ndarray, *, pump_hz: float, t_pump_ns: int,
                  fps: float) -> np.ndarray:  # fmt: skip
    """The free pumping response at every frame, (T, C): rest frames phase-folded on the pump period.

    :param uv: ndarray, shape (T, C): estimated force (u, v and, from an RGB-D basis, n). :param rest: (T,) bool: frames with the tool away.
    """
    n_bins = max(4, int(round(fps / pump_hz)))
    phase = (((np.asarray(t_ns, np.int64) - t_pump_ns) / 1e9 * pump_hz) % 1.0 + 0.5 / n_bins) % 1.0
    b = np.minimum((phase * n_bins).astype(int), n_bins - 1)
    tmpl = np.full((n_bins, uv.shape[1]), np.nan)
    for k in range(n_bins):
        sel = rest & (b == k)
        if sel.any():
            tmpl[k] = uv[sel].mean(axis=0)
    have = np.flatnonzero(np.isfinite(tmpl[:, 0]))
    if len(have) == 0:
        return np.zeros_like(uv)
    for c in range(uv.shape[1]):  # empty bins: periodic interpolation from their neighbours
        tmpl[:, c] = np.interp(np.arange(n_bins), have, tmpl[have, c], period=n_bins)
    return tmpl[b]


def pressure_response(uv: np.ndarray, t_ns: np.ndarray, rest: np.ndarray, *, pressure_t_ns: np.ndarray,
                      pressure_bar: np.ndarray, fps: float, memory_s: float = 0.6) -> np.ndarray | None:  # fmt: skip
    """The free response to the recorded chamber pressure at every frame, (T, C), or None without pressure.

    A linear filter (the pressure now and over the last ``memory_s``, and a constant), fitted by ridge
    least squares on the ``rest`` frames (the tool away): unlike a phase-folded template it follows beats
    that vary in rate and size and the breathing swell, because it sees the pressure that drove them.
    """
    if len(pressure_t_ns) < 2:
        return None
    lags = max(1, int(round(memory_s * fps)))
    t = np.asarray(t_ns, np.int64)
    dt = int(round(1e9 / fps))
    x = np.stack([np.interp(t - k * dt, pressure_t_ns, pressure_bar) for k in range(lags)] + [np.ones(len(t))], 1)
    if int(rest.sum()) < 2 * (lags + 1):
        return None
    a = x[rest]
    ridge = 1e-3 * np.trace(a.T @ a) / a.shape[1]
    coef = np.linalg.solve(a.T @ a + ridge * np.eye(a.shape[1]), a.T @ uv[rest])
    return x @ coef


def _pump(spec: dict[str, Any], streams: SessionStreams) -> tuple[float, int] | None:
    """(pump frequency Hz, pump start ns) of a pumping session, else None."""
    if not spec.get("pumping"):
        return None
    start = next((t for t, k, d in streams.events if k == "pump" and d.startswith("start")), None)
    hz = spec.get("pump_hz")
    if hz is None:
        detail = next((d for t, k, d in streams.events if k == "pump" and d.startswith("start")), "")
        hz = next(
            (float(w) for w, u in zip(detail.split(), detail.split()[1:], strict=False) if u == "Hz"), None
        )
    return (float(hz), int(start)) if hz and start is not None else None
