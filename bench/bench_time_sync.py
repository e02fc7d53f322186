"""Time sync: recovered capture times against sim truth, with realistic device clocks.

Each twin gets a clock offset of seconds, a drift of ±100 ppm, a constant latency and millisecond
one-sided jitter; the session is recorded, then capture times are recomputed offline from the raw
clock pairs in the file (``rig.session.reader``) and compared with the true capture times the twins kept.
Also prints, for contrast, the error of stamping on arrival (receive time).

    python bench/bench_time_sync.py [--seconds 60]
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from rig.record.sim_session import PokeSessionConfig, run_poke_session  # noqa: E402
from rig.session.reader import SessionReader  # noqa: E402
from sim.phantom import PhantomConfig  # noqa: E402
from sim.timing import TimingModel  # noqa: E402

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args()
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
