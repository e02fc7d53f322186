"""Scoring one session of a dataset: segments per contact point, ROI, tool handling, pump compensation.

The steps for a poke session (see :mod:`surgemod.evaluation.evaluate` for the whole dataset):

1. **Segments.** Consecutive trials at the same contact point form one clip, from the rest phase
   before them (skipping the first ``settle_s`` of the session, where the simulated slab still
   settles under gravity) to the next group's trial; frame 0 of each clip is a rest frame.
2. **Tool.** Its pixels (projected capsule, :func:`surgemod.evaluation.groundtruth.tool_masks`) are marked
   unreliable, and painted with the reference frame's pixels before the flow, so the moving grey
   silhouette cannot drag the flow of the tissue around it.
3. **ROI** a ``roi_size_mm`` square on the surface, ``roi_offset_mm`` from the contact towards
   the camera (the visible side of the tool), projected to a pixel box.
4. **Pump compensation** (pumping sessions): the estimator turns any displacement into force, the
   2 Hz pumping included. The free pumping response is learned from the clip's own rest frames (the
   tool away) and subtracted from u and v: what is left is the force that makes the tissue deviate
   from its free motion, the paper's constraint force. ``pump_compensation="pressure"`` (default)
   learns it as a linear filter of the recorded chamber pressure, so it follows beats that vary and
   breathing; ``"template"`` folds the rest frames on the nominal pump period (exactly periodic
   pumping only). The uncompensated scores are kept beside. The estimator's force low-pass
   (:class:`surgemod.robust.ForceLowPass`) is applied after the compensation, which learns from the
   unsmoothed frames: fitted to smoothed (coloured) noise, the 18-tap filter followed the noise of half
   a control clip and raised the pumping controls' std by half. A static clip gets exactly what
   ``surgemod estimate`` gives.
5. **Signal** per component: the std of the projected sensor u and v over the norm's
   (:func:`signal_ratios`); the report scores u and v only where it reaches ``signal_fraction``
   (:mod:`surgemod.evaluation.report`).

Issue 22 (u ran opposite to the sensor in the phantom): the projection (u right, v up, Jacobian at
the contact pixel) and the ROI are right. The mean flow in the ROI correlates +0.998 to +0.999
with the projected sensor u at every off-centre contact of the phantom ((±15, 0), (10, 10), lag 0);
the simulated surface moves towards the slab centre as it sinks (4 N at (15, 0): world dx =
−0.044 mm, image du = −0.16 px, dv = −0.41 px around the contact), the sign the projection gives.
The sign was lost in the modal inverse, see :mod:`surgemod.solve` (residual compliance).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from surgemod.clip import Clip
from surgemod.evaluation.config import EnvContext, EvaluateConfig
from surgemod.evaluation.groundtruth import (
    SessionStreams,
    read_streams,
    sensor_image_force,
)
from surgemod.evaluation.metrics import compare_components, resample_to_frames
from surgemod.evaluation.segments import (
    ContactGroup,
    _pump,
    groups,
    phase_names,
    prepare,
    pressure_response,
    pump_template,
    roi_box,
    segment,
    session_clip,
)
from surgemod.masks import Roi
from surgemod.pipeline import EstimateConfig, estimate_forces, smoothed_force

__all__ = ["EvaluateConfig", "ClipScore", "ContactGroup", "ControlScore", "EnvContext", "groups", "pump_template",
           "score_session", "score_control", "signal_ratios", "texture_frames"]  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class ClipScore:
    """Scores of one evaluated clip (a session, or one contact point of it).

    :param metrics: component (norm, u, v) → :class:`surgemod.evaluation.metrics.ForceMetrics` as a dict.
    :param metrics_raw: the same without pump compensation (pumping sessions), else None.
    :param pred_norm_std: spread of the predicted norm (as scored), estimator units.
    :param signal: "u", "v" → std of the projected sensor component over the projected norm's
        (:func:`signal_ratios`).
    :param baseline: the same metrics for the naive baseline, the mean flow in the ROI (pump-compensated
        like the estimate), scored in the same run; None in reports written before it existed.
    """

    clip_id: str
    session: str
    environment: str
    experiment: str
    variant: str
    force_type: str
    contact_mm: tuple[float, float]
    roi_box: tuple[int, int, int, int]
    n_frames: int
    duration_s: float
    metrics: dict[str, dict[str, float]]
    metrics_raw: dict[str, dict[str, float]] | None
    pred_norm_std: float
    series: str = ""
    signal: dict[str, float] = field(default_factory=dict)
    baseline: dict[str, dict[str, float]] | None = None


@dataclass(frozen=True, kw_only=True)
class ControlScore:
    """A no-contact control: its predicted norm should stay flat.

    The statistics are over the second half of the clip; a pumping control learns its pump
    compensation on the first half only (held out, unlike a poke clip's rest frames).

    :param std_ratio: its norm std over the mean norm std of the environment's poke clips.
    :param pred_norm_std_raw: the norm std without pump compensation (the pumping seen as force).
    """

    session: str
    environment: str
    variant: str
    roi_box: tuple[int, int, int, int]
    n_frames: int
    pred_norm_std: float
    pred_norm_ptp: float
    sensor_norm_std_n: float
    compensated: bool
    pred_norm_std_raw: float = 0.0
    std_ratio: float | None = None
    series: str = ""


# --------------------------------------------------------------------------- clips


# --------------------------------------------------------------------------- scoring


def _estimate(clip: Clip, env: EnvContext, streams: SessionStreams, box: tuple[int, int, int, int],
              cfg: EvaluateConfig) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Estimated contact force (T, 2) (u right, v up; (T, 3) with n from an RGB-D basis) in ``box``, not yet
    low-passed (:func:`_smooth`), and the ROI's mean flow (T, 2) px."""
    assert env.modes is not None
    flow_clip, tool = prepare(clip, env, streams, cfg)
    est = EstimateConfig(solve=cfg.solve_config(), flow=cfg.flow, robust=replace(cfg.robust, lowpass_hz=None))
    res = estimate_forces(flow_clip, env.modes, Roi(box=box), config=est, tool_mask=tool)
    assert res.roi_mean is not None
    return np.stack([res.u, res.v] + ([] if res.n is None else [res.n]), axis=1), res.roi_mean


def _smooth(uv: np.ndarray, cfg: EvaluateConfig, fps: float) -> np.ndarray:
    """(T, 2) or (T, 3) force through the estimator's low-pass (``cfg.robust``), as ``surgemod estimate`` gives it."""
    u, v, n = smoothed_force(uv[:, 0], uv[:, 1], cfg.robust, fps, n=uv[:, 2] if uv.shape[1] == 3 else None)
    return np.stack([u, v] + ([] if n is None else [n]), axis=1)


def _compensate(pred: np.ndarray, clip: Clip, spec: dict[str, Any], streams: SessionStreams,
                cfg: EvaluateConfig, *, learn: np.ndarray | None = None) -> np.ndarray | None:  # fmt: skip
    """Prediction minus the free pumping response, or None when there is nothing to compensate.

    :param learn: (T,) bool: frames to learn the response from (default: every rest-phase frame).
    """
    pump = _pump(spec, streams)
    if pump is None or cfg.pump_compensation == "none":
        return None
    rest = np.array([p == "rest" for p in phase_names(clip)]) if learn is None else learn
    if cfg.pump_compensation == "pressure":
        free = pressure_response(pred, clip.t_ns, rest, pressure_t_ns=streams.pressure_t_ns,
                                 pressure_bar=streams.pressure_bar, fps=clip.fps)  # fmt: skip
        if free is not None:
            return pred - free
    return pred - pump_template(pred, clip.t_ns, rest, pump_hz=pump[0], t_pump_ns=pump[1], fps=clip.fps)


def _sensor(
    clip: Clip, env: EnvContext, streams: SessionStreams, contact_mm: tuple[float, float]
) -> np.ndarray:
    contact = (contact_mm[0] / 1000.0, contact_mm[1] / 1000.0, env.surface_z_m)
    normal = env.modes is not None and env.modes.has_depth  # an RGB-D estimate is scored on n too
    return sensor_image_force(streams, clip.t_ns, env.bundle, contact_base_m=contact, fps=clip.fps, normal=normal)


def write_series(
    path: Path, clip: Clip, pred: np.ndarray, sensor_uv: np.ndarray, raw: np.ndarray | None = None
) -> None:
    """Per-frame CSV: time, predicted u/v/norm (as scored), sensor u/v/norm (image space), raw u/v, phase; with
    an RGB-D estimate (3 columns) also pred_n and sensor_n."""
    raw = pred if raw is None else raw
    t0 = int(clip.t_ns[0])
    rgbd = pred.shape[1] == 3
    with open(path, "w", encoding="utf-8") as f:
        f.write("t_s,pred_u,pred_v,pred_norm,sensor_u,sensor_v,sensor_norm,raw_u,raw_v,phase"
                + (",pred_n,sensor_n\n" if rgbd else "\n"))  # fmt: skip
        for i, name in enumerate(phase_names(clip)):
            (pu, pv), (su, sv), (ru, rv) = pred[i, :2], sensor_uv[i, :2], raw[i, :2]
            f.write(f"{(int(clip.t_ns[i]) - t0) / 1e9:.6f},{pu:.9g},{pv:.9g},{np.hypot(pu, pv):.9g},"
                    f"{su:.9g},{sv:.9g},{np.hypot(su, sv):.9g},{ru:.9g},{rv:.9g},{name}"
                    + (f",{pred[i, 2]:.9g},{sensor_uv[i, 2]:.9g}\n" if rgbd else "\n"))  # fmt: skip


def _spread(x: np.ndarray) -> float:
    """The 5–95 % range: the spread of a sustained signal, blind to a few frames of spikes."""
    return float(np.percentile(x, 95) - np.percentile(x, 5))


def signal_ratios(sensor_uv: np.ndarray) -> dict[str, float]:
    """How much of the projected sensor force each of u and v carries, against the norm (finite frames).

    "u", "v": the component's std over the norm's std (population std). "u_range", "v_range": the
    same with the 5–95 % range. A vertical push on the x = 0 line projects onto v only: its u is
    friction noise and both ratios are near 0. A stroke's stick-slip can put a one-frame spike
    into u (phantom shear along y at x = 0: one frame of −940 against a norm of ~1000 gives a std
    ratio of 0.12 but a range ratio of 0.03), which is no u to see either; the report needs both.
    """
    s = np.asarray(sensor_uv, float)
    s = s[np.all(np.isfinite(s), axis=1)]
    if len(s) < 2:
        return {"u": 0.0, "v": 0.0, "u_range": 0.0, "v_range": 0.0}
    norm = np.hypot(s[:, 0], s[:, 1])
    sd, rng = float(np.std(norm)), _spread(norm)
    out = {}
    for i, c in enumerate(("u", "v")):
        out[c] = float(np.std(s[:, i]) / sd) if sd > 0 else 0.0
        out[f"{c}_range"] = _spread(s[:, i]) / rng if rng > 0 else 0.0
    return out


def _metrics(
    pred: np.ndarray, sensor: np.ndarray, fps: float, cfg: EvaluateConfig
) -> dict[str, dict[str, float]]:
    ok = np.all(np.isfinite(sensor), axis=1)
    return {
        k: v.as_dict()
        for k, v in compare_components(pred[ok], sensor[ok], fps=fps, max_lag_s=cfg.max_lag_s).items()
    }


def score_session(spec: dict[str, Any], env: EnvContext, root: Path, cfg: EvaluateConfig, series_dir: Path,
                  textures: dict[str, Any] | None = None) -> list[ClipScore]:  # fmt: skip
    """Score each contact-point group of a poke session; with ``textures`` (a dict) also store its
    environment's force-texture frames from the first group, if not there yet."""
    clip = session_clip(spec, root, cfg)
    streams = read_streams(root / spec["file"])
    out = []
    found = groups(streams, int(clip.t_ns[0]), int(clip.t_ns[-1]) + 1, spec.get("rest_s"))
    for j, (point, start, end) in enumerate(found):
        seg = segment(clip, start, end)
        box = roi_box(env, point, cfg)
        unsmoothed, naive_raw = _estimate(seg, env, streams, box, cfg)
        comp = _compensate(unsmoothed, seg, spec, streams, cfg)
        raw = _smooth(unsmoothed, cfg, seg.fps)  # the estimator's output
        pred = raw if comp is None else _smooth(comp, cfg, seg.fps)
        naive_comp = None if comp is None else _compensate(naive_raw, seg, spec, streams, cfg)
        naive = naive_raw if naive_comp is None else naive_comp
        sensor = _sensor(seg, env, streams, point)
        if textures is not None and env.name not in textures:
            textures[env.name] = texture_frames(seg, env, streams, cfg)
        clip_id = spec["name"] if len(found) == 1 else f"{spec['name']}#{j + 1}"
        series = series_dir / f"{clip_id.replace('#', '_p')}.csv"
        write_series(series, seg, pred, sensor, raw)
        out.append(ClipScore(
            clip_id=clip_id, session=spec["name"], environment=spec["environment"], experiment=spec["experiment"],
            variant=spec["variant"], force_type=spec.get("force_type") or "normal", contact_mm=point, roi_box=box,
            n_frames=seg.n_frames, duration_s=round((int(seg.t_ns[-1]) - int(seg.t_ns[0])) / 1e9, 6),
            metrics=_metrics(pred, sensor, seg.fps, cfg),
            metrics_raw=None if comp is None else _metrics(raw, sensor, seg.fps, cfg),
            pred_norm_std=float(np.std(np.hypot(pred[:, 0], pred[:, 1]))),
            series=f"{series_dir.name}/{series.name}", signal=signal_ratios(sensor[:, :2]),
            baseline=_metrics(naive, sensor[:, :2], seg.fps, cfg),
        ))  # fmt: skip
    return out


def score_control(
    spec: dict[str, Any], env: EnvContext, root: Path, cfg: EvaluateConfig, series_dir: Path
) -> ControlScore:
    """Estimate a no-contact session with the ROI of a centre poke; its force should stay flat."""
    clip = session_clip(spec, root, cfg)
    lead = spec.get("lead_in_s")
    if lead:
        clip = clip.select_time(0.0, max(0.5, float(lead) - cfg.settle_s - 0.1))  # before the final vent
    streams = read_streams(root / spec["file"])
    box = roi_box(env, (0.0, 0.0), cfg)
    unsmoothed, _ = _estimate(clip, env, streams, box, cfg)
    first = (
        np.arange(clip.n_frames) < clip.n_frames // 2
    )  # learn the pumping on the first half, score the second
    comp = _compensate(unsmoothed, clip, spec, streams, cfg, learn=first)
    raw = _smooth(unsmoothed, cfg, clip.fps)
    pred = raw if comp is None else _smooth(comp, cfg, clip.fps)
    series = series_dir / f"{spec['name']}.csv"
    write_series(series, clip, pred, _sensor(clip, env, streams, (0.0, 0.0)), raw)
    f = resample_to_frames(streams.wrench_t_ns, streams.force_n, clip.t_ns, fps=clip.fps)[~first]
    norm = np.hypot(pred[~first, 0], pred[~first, 1])
    return ControlScore(session=spec["name"], environment=spec["environment"], variant=spec["variant"], roi_box=box,
                        n_frames=clip.n_frames, pred_norm_std=float(np.std(norm)), pred_norm_ptp=float(np.ptp(norm)),
                        sensor_norm_std_n=float(np.nanstd(np.linalg.norm(f, axis=1))), compensated=comp is not None,
                        pred_norm_std_raw=float(np.std(np.hypot(raw[~first, 0], raw[~first, 1]))),
                        series=f"{series_dir.name}/{series.name}")  # fmt: skip


def texture_frames(seg: Clip, env: EnvContext, streams: SessionStreams,
                   cfg: EvaluateConfig) -> tuple[list[np.ndarray], list[np.ndarray], list[str], np.ndarray]:  # fmt: skip
    """Force textures (method A, or the causal method chosen) at the end of the push, mid lock, mid
    shear and early release of the clip's first trial: (frames, (H, W, 2) textures, titles, organ mask)."""
    from surgemod.displacement import iter_displacements
    from surgemod.filtering import unmask
    from surgemod.texture import TextureSolver

    modes = env.modes
    assert modes is not None
    ph = sorted((e.t_ns, e.detail) for e in seg.events if e.kind == "phase")
    spans = [(t, ph[i + 1][0] if i + 1 < len(ph) else int(seg.t_ns[-1]), n) for i, (t, n) in enumerate(ph)]
    picks: dict[int, str] = {}
    for name, where in (("push", 0.95), ("lock", 0.5), ("shear", 0.5), ("release", 0.25)):
        span = next((sp for sp in spans if sp[2] == name), None)
        if span is not None:
            i = int(
                np.clip(np.searchsorted(seg.t_ns, span[0] + where * (span[1] - span[0])), 1, seg.n_frames - 1)
            )
            picks.setdefault(i, f"{name}, t = {(int(seg.t_ns[i]) - int(seg.t_ns[0])) / 1e9:.1f} s")
    if not picks:
        return [], [], [], modes.mask
    sub = seg.slice(0, max(picks) + 1)
    flow_clip, tool = prepare(sub, env, streams, cfg)
    method = cfg.method if cfg.method in ("A", "disp", "vel", "acc") else "A"
    solver = TextureSolver(modes, fps=sub.fps, config=replace(cfg.solve_config(), method=method))  # type: ignore[arg-type]
    texs = []
    # the whole organ is the camera-motion reference here: the contact moves a minority of its pixels
    for d in iter_displacements(flow_clip, modes.mask, flow=cfg.flow, tool_mask=tool, robust=cfg.robust,
                                depth=modes.has_depth):  # fmt: skip
        tex = solver.frame(d.x)  # every frame, in order (vel/acc remember the last two)
        if d.index in picks:
            texs.append(np.moveaxis(unmask(tex, modes.flat_idx, modes.mask.shape), 0, -1))
    frames = [
        f for i, f in enumerate(sub.iter_frames()) if i in picks
    ]  # the frames as recorded (tool visible)
    return frames, texs, [picks[i] for i in sorted(picks)], modes.mask
