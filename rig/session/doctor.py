"""Quality report of a session: rates, jitter, gaps, drops, clock fits, F/T bias drift, pressure tracking,
and for an RGB-D camera its depth (colour frames without depth, the share of pixels with no return).

``rig doctor F [--json]`` prints it with a pass/fail verdict and the reasons, against thresholds that
can come from a TOML file. Everything is computed from the file alone.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from rig.errors import UserError
from rig.record.clockmodel import fit_offline
from rig.session.clockquality import clock_quality, is_unexplained
from rig.session.reader import SessionReader

SEQ_MODULO = {"ft": 65536}
STREAMS = {"/camera/color": "camera", "/ft/wrench": "ft", "/arm/state": "arm", "/regulator/pressure": "regulator"}


@dataclass(frozen=True, kw_only=True)
class Thresholds:
    """What a session must meet to pass.

    :param max_drop_fraction: lost samples over expected, per stream.
    :param max_jitter_p99_ms: 99th percentile of |interval − nominal| of capture times, per stream.
    :param max_clock_residual_p99_ms: 99th percentile of receive delay above the fitted clock line.
    :param max_clock_resets: clock resets or jumps allowed per device.
    :param max_clock_unexplained_ms: highest local floor of the receive delays above the clock fit (see
        :mod:`rig.session.clockquality`): above it, the pairs hold a structure no clock model explains.
    :param max_ft_bias_drift_n: change of the resting F/T force between rest phases.
    :param max_pressure_rms_bar: RMS of measured − commanded pressure outside the settling windows.
    :param pressure_settle_s: time after each setpoint change excluded from tracking error.
    :param max_depth_missing_fraction: colour frames without their depth frame, over the colour frames.
        (The share of pixels with no depth return is reported, not judged: it counts whatever lies beyond
        the camera's range around the tissue, as the simulated bench's empty surroundings.)
    """

    max_drop_fraction: float = 0.001
    max_jitter_p99_ms: float = 5.0
    max_clock_residual_p99_ms: float = 20.0
    max_clock_resets: int = 0
    max_clock_unexplained_ms: float = 0.5
    max_ft_bias_drift_n: float = 0.2
    max_pressure_rms_bar: float = 0.03
    pressure_settle_s: float = 0.15
    max_depth_missing_fraction: float = 0.001

    @classmethod
    def from_toml(cls, path: str | Path) -> Thresholds:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except FileNotFoundError:
            raise UserError(f"{p}: no such thresholds file") from None
        except tomllib.TOMLDecodeError as exc:
            raise UserError(f"{p}: not valid TOML ({exc})") from None
        known = {f.name: f.type for f in fields(cls)}
        for key, value in data.items():
            if key not in known:
                raise UserError(f"{p}: unknown key {key!r} (expected one of {', '.join(sorted(known))})")
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise UserError(f"{p}: {key} must be a number, got {value!r}")
        return cls(**data)


@dataclass
class StreamQuality:
    topic: str
    count: int
    rate_hz: float
    nominal_period_ms: float
    jitter_p50_ms: float
    jitter_p99_ms: float
    seq_gaps: int
    lost: int
    drop_fraction: float
    clock_segments: int = 1
    clock_residual_p99_ms: float = 0.0
    drift_ppm: float = 0.0
    drift_change_ppm: float = 0.0
    clock_unexplained_ms: float = 0.0
    clock_unexplained_at_s: float = 0.0
    clock_noise_ms: float = 0.0


@dataclass
class Report:
    path: str
    verdict: str
    reasons: list[str]
    streams: list[StreamQuality]
    ft_bias_drift_n: float | None = None
    pressure_rms_bar: float | None = None
    partial: bool = False
    thresholds: dict[str, Any] = field(default_factory=dict)
    damaged: list[dict[str, Any]] = field(default_factory=list)
    depth: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    def to_text(self) -> str:
        lines = [f"{self.path}: {self.verdict.upper()}" + (" (partial file)" if self.partial else "")]
        lines.append(f"  {'stream':<22}{'n':>7}{'rate Hz':>9}{'jitter p99 ms':>15}{'gaps':>6}{'lost':>6}"
                     f"{'clock p99 ms':>14}{'drift ppm':>11}{'resets':>8}{'Δrate ppm':>11}{'unexpl. ms':>12}")
        for s in self.streams:
            lines.append(f"  {s.topic:<22}{s.count:>7}{s.rate_hz:>9.1f}{s.jitter_p99_ms:>15.2f}{s.seq_gaps:>6}"
                         f"{s.lost:>6}{s.clock_residual_p99_ms:>14.2f}{s.drift_ppm:>11.1f}{s.clock_segments - 1:>8}"
                         f"{s.drift_change_ppm:>11.2f}{s.clock_unexplained_ms:>12.3f}")
        if self.ft_bias_drift_n is not None:
            lines.append(f"  F/T bias drift between rest phases: {self.ft_bias_drift_n:.3f} N")
        if self.pressure_rms_bar is not None:
            lines.append(f"  pressure tracking RMS error: {self.pressure_rms_bar * 1000:.1f} mbar")
        if (d := self.depth) is not None:
            lines.append(f"  depth {d['topic']}: {d['frames']} frames for {d['colour_frames']} colour frames, "
                         f"{d['missing']} without depth; no return in {d['hole_fraction_mean']:.1%} of the pixels "
                         f"(worst frame {d['hole_fraction_max']:.1%}, {d['frames_sampled']} frames looked at)")
        lines += [f"  - {r}" for r in self.reasons]
        return "\n".join(lines)


def _seq_gaps(seq: np.ndarray, modulo: int | None) -> tuple[int, int]:
    """(number of gaps, samples lost) from a sequence in capture order (rolling at ``modulo``)."""
    if seq.size < 2:
        return 0, 0
    d = np.diff(seq.astype(np.int64))
    if modulo is not None:
        d = np.mod(d, modulo)
    missing = d[d > 1] - 1
    return int(missing.size), int(missing.sum())


def _stream_quality(reader: SessionReader, topic: str, device: str) -> StreamQuality | None:
    if topic not in reader.topics:
        return None
    if topic == "/camera/color":
        t_cap, seq = reader.frame_times(topic)
        order = np.argsort(t_cap, kind="stable")
        t_cap, seq_ordered = t_cap[order], seq[order]
    else:
        s = reader.stream(topic)  # already in capture-time order
        t_cap, seq_ordered = s.t_capture_ns, s.seq
    n = int(t_cap.size)
    dt = np.diff(t_cap) / 1e6
    period = float(np.median(dt)) if dt.size else 0.0
    dev = np.abs(dt - period) if dt.size else np.zeros(1)
    gaps, lost = _seq_gaps(seq_ordered, SEQ_MODULO.get(device))
    # a lost sample shows up as one interval of k periods; that is a drop, not jitter
    jitter = np.abs(dt - np.maximum(1, np.round(dt / period)) * period) if period > 0 else dev
    span = (t_cap[-1] - t_cap[0]) / 1e9 if n > 1 else 0.0
    q = StreamQuality(topic=topic, count=n, rate_hz=(n - 1) / span if span > 0 else 0.0,
                      nominal_period_ms=period, jitter_p50_ms=float(np.percentile(jitter, 50)),
                      jitter_p99_ms=float(np.percentile(jitter, 99)), seq_gaps=gaps, lost=lost,
                      drop_fraction=lost / max(1, n + lost))
    d, h, _, _ = reader.clock_pairs(device)
    if d.size:
        fits, segment = fit_offline(d, h)
        cq = clock_quality(d, h, fits, segment)
        q.drift_change_ppm, q.clock_unexplained_ms = cq.drift_change_ppm, cq.unexplained_ms
        q.clock_unexplained_at_s, q.clock_noise_ms = cq.unexplained_at_s, cq.noise_ms
        q.clock_segments = len(fits)
        q.clock_residual_p99_ms = max(f.residual_p99_ns for f in fits) / 1e6
        main = max(fits, key=lambda f: f.n)
        q.drift_ppm = main.drift * 1e6
    return q


def _ft_bias_drift(reader: SessionReader) -> float | None:
    """Largest change of the mean resting force vector between rest phases (N)."""
    if "/ft/wrench" not in reader.topics:
        return None
    phases = reader.phases()
    if not phases:
        return None
    s = reader.stream("/ft/wrench")
    ends = [t for t, _ in phases[1:]] + [int(s.t_capture_ns[-1]) + 1]
    means = []
    for (start, name), end in zip(phases, ends, strict=True):
        if name != "rest":
            continue
        mask = (s.t_capture_ns >= start + 0.2e9) & (s.t_capture_ns < end)  # skip the settling transient
        if mask.sum() >= 10:
            means.append(s.values[mask, :3].mean(axis=0))
    if len(means) < 2:
        return None
    m = np.array(means)
    return float(max(np.linalg.norm(m[i] - m[0]) for i in range(1, len(m))))


def _pressure_tracking(reader: SessionReader, settle_s: float) -> float | None:
    if "/regulator/pressure" not in reader.topics or "/regulator/setpoint" not in reader.topics:
        return None
    measured = reader.stream("/regulator/pressure")
    setpoint = reader.stream("/regulator/setpoint")
    t_sp, v_sp = setpoint.t_capture_ns, setpoint.values[:, 0]
    idx = np.searchsorted(t_sp, measured.t_capture_ns, side="right") - 1
    valid = idx >= 0
    since = np.where(valid, measured.t_capture_ns - t_sp[np.clip(idx, 0, None)], 0) / 1e9
    keep = valid & (since > settle_s)
    if keep.sum() < 5:
        return None
    err = measured.values[keep, 0] - v_sp[idx[keep]]
    return float(np.sqrt(np.mean(err**2)))


def _depth_quality(reader: SessionReader, colour: str = "/camera/color", max_sampled: int = 300) -> dict[str, Any] | None:
    """Depth beside the colour frames, or None without depth: colour frames with no depth frame within half a
    frame (by capture time), and the share of no-return pixels over up to ``max_sampled`` evenly spaced frames."""
    topic = reader.depth_topic()
    if topic is None or colour not in reader.topics:
        return None
    t_colour, _ = reader.frame_times(colour)
    t_depth, _ = reader.frame_times(topic)
    period_s = float(np.median(np.diff(t_colour))) / 1e9 if len(t_colour) > 1 else 1.0 / 30
    missing = int(np.sum(reader.match_frames(t_colour, topic, max_gap_s=period_s / 2) < 0))
    every = max(1, -(-len(t_depth) // max_sampled))
    holes = [float(np.mean(d == 0)) for _, _, d in reader.iter_depth(topic, every=every)]
    return {"topic": topic, "frames": int(len(t_depth)), "colour_frames": int(len(t_colour)), "missing": missing,
            "missing_fraction": missing / max(1, len(t_colour)), "frames_sampled": len(holes),
            "hole_fraction_mean": float(np.mean(holes)) if holes else 1.0,
            "hole_fraction_max": float(np.max(holes)) if holes else 1.0}  # fmt: skip


def diagnose(path: str | Path, thresholds: Thresholds | None = None) -> Report:
    """Compute the quality report of one session file."""
    th = thresholds or Thresholds()
    reader = SessionReader(path)
    streams = [q for topic, dev in STREAMS.items() if (q := _stream_quality(reader, topic, dev)) is not None]
    reasons: list[str] = []
    for q in streams:
        if q.drop_fraction > th.max_drop_fraction:
            reasons.append(f"{q.topic}: {q.lost} samples lost in {q.seq_gaps} gaps "
                           f"({q.drop_fraction:.2%} > {th.max_drop_fraction:.2%})")
        if q.jitter_p99_ms > th.max_jitter_p99_ms:
            reasons.append(f"{q.topic}: capture jitter p99 {q.jitter_p99_ms:.2f} ms > {th.max_jitter_p99_ms} ms")
        if q.clock_segments - 1 > th.max_clock_resets:
            reasons.append(f"{q.topic}: device clock reset or jumped {q.clock_segments - 1} time(s)")
        if is_unexplained(q.clock_unexplained_ms, q.clock_noise_ms, th.max_clock_unexplained_ms):
            reasons.append(f"{q.topic}: receive delays sit {q.clock_unexplained_ms:.2f} ms above the clock fit "
                           f"around {q.clock_unexplained_at_s:.0f} s into the clock segment "
                           f"(> {th.max_clock_unexplained_ms} ms): a structure no clock model explains "
                           f"(a rate change faster than the fit follows, a small offset step, or a lasting delay)")
        if q.clock_residual_p99_ms > th.max_clock_residual_p99_ms:
            reasons.append(f"{q.topic}: receive delay p99 {q.clock_residual_p99_ms:.1f} ms above the clock fit "
                           f"> {th.max_clock_residual_p99_ms} ms")
    bias = _ft_bias_drift(reader)
    if bias is not None and bias > th.max_ft_bias_drift_n:
        reasons.append(f"/ft/wrench: resting force drifted {bias:.3f} N between rest phases "
                       f"> {th.max_ft_bias_drift_n} N (re-tare)")
    rms = _pressure_tracking(reader, th.pressure_settle_s)
    if rms is not None and rms > th.max_pressure_rms_bar:
        reasons.append(f"/regulator/pressure: tracking RMS error {rms * 1000:.1f} mbar "
                       f"> {th.max_pressure_rms_bar * 1000:.0f} mbar")
    depth = _depth_quality(reader)
    if depth is not None and depth["missing_fraction"] > th.max_depth_missing_fraction:
        reasons.append(f"{depth['topic']}: {depth['missing']} of {depth['colour_frames']} colour frames have no depth "
                       f"({depth['missing_fraction']:.2%} > {th.max_depth_missing_fraction:.2%})")
    reasons += [f"damaged: {d.describe()}" for d in reader.damaged if d.loses_messages]
    if not reader.closed:
        reasons.append("file was not closed: run `rig recover` first")
    return Report(path=str(path), verdict="fail" if reasons else "pass", reasons=reasons or ["all checks passed"],
                  streams=streams, ft_bias_drift_n=bias, pressure_rms_bar=rms, partial=reader.partial,
                  thresholds=asdict(th), damaged=[d.to_json() for d in reader.damaged], depth=depth)


def save_sidecar(report: Report) -> Path:
    """Write ``<file>.quality.json`` beside the session (read by ``rig sessions``)."""
    p = Path(report.path)
    out = p.with_name(p.name + ".quality.json")
    out.write_text(json.dumps(report.to_json(), indent=2))
    return out
