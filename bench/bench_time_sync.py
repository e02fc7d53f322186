"""Time sync: recovered capture times against sim truth, with realistic device clocks.

First, long sessions of a warming clock (array twins, no real-time waiting): the capture-time error
of the offline clock model for 1, 5, 20 and 60 minutes, beside one straight line per clock segment
(the model before issue 21) and the recorder's online model.

Then a recorded sim session: each twin gets a clock offset of seconds, a drift of ±100 ppm, a constant latency and millisecond
one-sided jitter; the session is recorded, then capture times are recomputed offline from the raw
clock pairs in the file (``rig.session.reader``) and compared with the true capture times the twins kept.
Also prints, for contrast, the error of stamping on arrival (receive time).

    python bench/bench_time_sync.py [--seconds 60] [--minutes 1 5 20 60]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from rig.record.clockmodel import map_offline  # noqa: E402
from rig.record.clockonline import OnlineClock  # noqa: E402
from rig.record.sim_session import PokeSessionConfig, run_poke_session  # noqa: E402
from rig.session.reader import SessionReader  # noqa: E402
from sim.phantom import PhantomConfig  # noqa: E402
from sim.timing import TimingModel, stamp_array  # noqa: E402

#: a crystal warming from 30 to 40 ppm (tau 5 min), exponential 2 ms delays, 1 % stalls of 20–80 ms
WARMUP = TimingModel(
    offset_s=5.0,
    drift_ppm=40.0,
    warmup_ppm=10.0,
    warmup_tau_s=300.0,
    jitter_s=0.002,
    burst_probability=0.01,
    burst_s=(0.02, 0.08),
    seed=21,
)

TIMING = {
    "camera": TimingModel(offset_s=12.5, drift_ppm=80.0, latency_s=0.030, jitter_s=0.004, seed=1),
    "ft": TimingModel(offset_s=-3.2, drift_ppm=-100.0, latency_s=0.002, jitter_s=0.001, seed=2),
    "arm": TimingModel(
        offset_s=7.0, drift_ppm=100.0, latency_s=0.001, jitter_s=0.002, jitter="halfnormal", seed=3
    ),
    "regulator": TimingModel(
        offset_s=1.7, drift_ppm=-60.0, latency_s=0.004, jitter_s=0.003, jitter="uniform", seed=4
    ),
}
TOPICS = {
    "camera": "/camera/color",
    "ft": "/ft/wrench",
    "arm": "/arm/state",
    "regulator": "/regulator/pressure",
}


def errors_by_stream(
    path: Path, truth: dict[str, list[tuple[int, int]]], anchor
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per device: |recovered − true| and |receive time − true| in ns."""
    reader = SessionReader(path)
    out = {}
    for device, topic in TOPICS.items():
        true_by_seq = {seq: anchor.to_utc(t) for seq, t in truth[device]}
        if device == "camera":
            cap, seq = reader.frame_times(topic)
            dev, host, pseq, log = reader.clock_pairs(device)
            recv = dict(zip(pseq.tolist(), log.tolist(), strict=True))
            rcv = np.array([recv[int(s)] for s in seq])
        else:
            s = reader.stream(topic)
            cap, seq, rcv = s.t_capture_ns, s.seq, s.t_log_ns
        true = np.array([true_by_seq[int(k)] for k in seq])
        out[device] = (np.abs(cap - true), np.abs(rcv - true))
    return out


def _p99_us(mapped: np.ndarray, true: np.ndarray) -> float:
    return float(np.percentile(np.abs(mapped - true), 99)) / 1e3


def long_sessions(minutes: list[float], rate_hz: float) -> float:
    """Capture-time error of a warming clock over long sessions: the wandering fit beside one line per segment.

    Pairs come from the array twin (:func:`sim.timing.stamp_array`): no real-time waiting, an hour of
    30 Hz pairs in milliseconds. Returns the worst p99 (µs) of the offline wandering fit.
    """
    print(
        f"warming clock: {WARMUP.drift_ppm - WARMUP.warmup_ppm:.0f} → {WARMUP.drift_ppm:.0f} ppm "
        f"(tau {WARMUP.warmup_tau_s:.0f} s), exponential {WARMUP.jitter_s * 1e3:.0f} ms delays, "
        f"{WARMUP.burst_probability:.0%} stalls of {WARMUP.burst_s[0] * 1e3:.0f}–{WARMUP.burst_s[1] * 1e3:.0f} ms, "
        f"{rate_hz:.0f} Hz"
    )
    print(
        f"{'minutes':>8} {'pairs':>7} {'pieces':>7} {'line p99 µs':>12} {'wander p99 µs':>14} {'ratio':>6}"
        f" {'online p99 µs':>14} {'fit s':>6}"
    )
    worst = 0.0
    for m in minutes:
        true = np.round(np.arange(int(m * 60 * rate_hz)) * 1e9 / rate_hz).astype(np.int64)
        dev, host, ok = stamp_array(WARMUP, true)
        true, dev, host = true[ok], dev[ok], host[ok]
        line, _, _ = map_offline(dev, host, wander=False)
        t0 = time.perf_counter()
        wander, fits, _ = map_offline(dev, host)
        fit_s = time.perf_counter() - t0
        clock = OnlineClock("bench")
        online = np.array([clock.update(int(d), int(h))[0] for d, h in zip(dev, host, strict=True)])
        p_line, p_wander = _p99_us(line, true), _p99_us(wander, true)
        skip = int(10 * rate_hz)  # the online model's first 10 s
        p_online = _p99_us(online[skip:], true[skip:])
        pieces = sum(max(1, len(f.knots_device_ns) - 1) for f in fits)
        worst = max(worst, p_wander)
        print(
            f"{m:>8.0f} {true.size:>7} {pieces:>7} {p_line:>12.1f} {p_wander:>14.1f} {p_line / p_wander:>6.1f}"
            f" {p_online:>14.1f} {fit_s:>6.2f}"
        )
    return worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "--seconds", type=float, default=60.0, help="recorded sim session length (0: skip it)"
    )
    parser.add_argument(
        "--minutes", type=float, nargs="+", default=[1, 5, 20, 60], help="long-session lengths"
    )
    parser.add_argument("--rate-hz", type=float, default=30.0, help="pair rate of the long sessions")
    args = parser.parse_args()
    worst_long = long_sessions(args.minutes, args.rate_hz)
    print(
        f"long sessions: worst p99 {worst_long:.1f} µs (target ≤ 500 µs): {'PASS' if worst_long <= 500 else 'FAIL'}"
    )
    if args.seconds <= 0:
        return
    print()
    cfg = PokeSessionConfig(seconds=args.seconds, timing=TIMING, phantom=PhantomConfig(width=320, height=240))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "sync.mcap"
        summary = run_poke_session(path, cfg)
        errs = errors_by_stream(path, summary.truth, summary.anchor)
    print(f"{args.seconds:.0f} s session; offsets of seconds, drift ±100 ppm, ms jitter (see TIMING)")
    print(f"{'stream':<10} {'n':>6} {'p50 µs':>8} {'p99 µs':>8} {'max µs':>8}   {'arrival p99 µs':>14}")
    worst = 0.0
    for device, (err, naive) in errs.items():
        p99 = np.percentile(err, 99) / 1e3
        worst = max(worst, p99)
        print(
            f"{device:<10} {err.size:>6} {np.percentile(err, 50) / 1e3:>8.1f} {p99:>8.1f} {err.max() / 1e3:>8.1f}"
            f"   {np.percentile(naive, 99) / 1e3:>14.0f}"
        )
    print(f"worst p99 {worst:.1f} µs (target < 500 µs): {'PASS' if worst < 500 else 'FAIL'}")


if __name__ == "__main__":
    main()
