"""Live force estimate against bare OpenCV DIS, side by side in one run: can it keep up with a camera?

On the same synthetic 640×480 lattice frames (rendered speckle, the organ mask covering the lattice):
- DIS alone: OpenCV DIS, medium preset, reference → frame, one thread (``cv2.setNumThreads(1)``);
- the live estimate (:class:`rig.live.estimate.LiveEstimate`, what ``--modes/--roi`` runs): flow with
  the forward–backward and brightness checks, filtering, mask, the method-A solve, frames offered as
  fast as it takes them, end to end (offer → /surgemod/force written);
- latency: the same estimate fed at the camera's 30 fps; capture (offer) to publish, p50 and p99,
  with the frames it had to drop (its queue holds 64).
The goal of issue 17 is a ratio ≥ 1.0 (the estimate as fast as DIS alone) and ≥ 30 fps.

Run:  .venv/bin/python bench/bench_live_estimate.py [--frames 60]    (about a minute on 2 cores)
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from rig.live.estimate import LiveEstimate
from rig.record.recorder import TimeAnchor
from surgemod.modes import ModeBasis
from surgemod.synthetic import LatticeConfig, make_synthetic

TOPIC = "/camera/color/compressed"


class _Sink:
    """Stands where the recorder stands: notes when each force is written (host ns)."""

    def __init__(self) -> None:
        self.anchor = TimeAnchor(monotonic_ns=0, utc_ns=0)
        self.published: list[tuple[int, int]] = []  # (capture ns, publish ns)

    def write_raw(
        self, topic: str, suffix: str, message: dict, *, t_host_ns: int, t_capture_ns: int, seq: int
    ) -> None:
        self.published.append((t_capture_ns, time.monotonic_ns()))


def _modes(mask: np.ndarray, path: Path, k: int = 20) -> Path:
    """A seeded orthonormal basis on the mask: the solve's cost does not depend on what the modes are."""
    n = int(mask.sum())
    phi, _ = np.linalg.qr(np.random.default_rng(0).standard_normal((2 * n, k)))
    ModeBasis(
        phi=phi.astype(np.float32), mask=mask, bins=np.arange(1, k + 1), freqs_hz=np.arange(1, k + 1) * 0.5,
        spectrum_freqs_hz=np.linspace(0, 15, 61), power=np.ones(61), fps=30.0, n_frames=300, window="hann",
        selection="peaks", components="uv", ref_frame=np.zeros((*mask.shape, 3), np.uint8),
    ).save(path)  # fmt: skip
    return path


def dis_alone_fps(frames: np.ndarray) -> float:
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        gray = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames]
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        t0 = time.perf_counter()
        for g in gray[1:]:
            dis.calc(gray[0], g, None)
        return (len(gray) - 1) / (time.perf_counter() - t0)
    finally:
        cv2.setNumThreads(threads)


def estimate_fps(frames: np.ndarray, modes: Path, roi: str) -> float:
    sink, est = _Sink(), LiveEstimate(modes, roi, block_when_full=True, camera_topic=TOPIC)
    est.attach_recorder(sink)
    t0 = time.monotonic_ns()
    for f in frames:
        now = time.monotonic_ns()
        est.offer_image(TOPIC, f, stamp_ns=now, log_time=now)
    est.flush()
    assert len(sink.published) == len(frames), est.stats()
    return len(frames) / ((sink.published[-1][1] - t0) / 1e9)


def paced_latency(
    frames: np.ndarray, modes: Path, roi: str, fps: float = 30.0
) -> tuple[float, float, int, int]:
    sink, est = _Sink(), LiveEstimate(modes, roi, block_when_full=False, camera_topic=TOPIC)
    est.attach_recorder(sink)
    t0 = time.monotonic()
    for i, f in enumerate(frames):
        time.sleep(max(0.0, t0 + i / fps - time.monotonic()))
        now = time.monotonic_ns()
        est.offer_image(TOPIC, f, stamp_ns=now, log_time=now)
    est.flush(timeout_s=30.0)
    lat_ms = np.array([(pub - cap) / 1e6 for cap, pub in sink.published])
    late = len(frames) - len(lat_ms) - est.dropped  # still queued when the wait ran out
    return float(np.percentile(lat_ms, 50)), float(np.percentile(lat_ms, 99)), len(lat_ms), est.dropped + late


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="frames per run (default: %(default)s)")
    a = ap.parse_args()
    print(f"load average at the start: {', '.join(f'{v:.1f}' for v in os.getloadavg())}", flush=True)
    s = make_synthetic(
        LatticeConfig(image_hw=(480, 640), n_natural=4, n_interaction=a.frames, margin_px=12), seed=0
    )
    frames = np.stack(list(s.interaction.iter_frames()))
    x, y = (int(round(c)) for c in s.contact_xy)
    roi = f"{x - 10},{y - 10},20,20"
    with tempfile.TemporaryDirectory() as tmp:
        modes = _modes(s.mask, Path(tmp) / "modes.npz")
        dis = est = 0.0
        for _ in range(2):  # best of two, interleaved: other processes share these cores
            dis = max(dis, dis_alone_fps(frames))  # DIS first: the estimate below uses the cv2 threads back
            est = max(est, estimate_fps(frames, modes, roi))
        p50, p99, n_pub, n_drop = paced_latency(frames, modes, roi)
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"\nLive estimate vs OpenCV DIS, 640x480, {len(frames)} frames, mask {int(s.mask.sum())} px, K = 20, "
          f"ROI 20x20 px; {os.cpu_count()} cores, load average {load} at the end")  # fmt: skip
    print(f"{'estimate fps':>13} {'DIS-alone fps':>14} {'ratio':>6} {'goal':>5} {'latency p50':>12} {'p99':>8} "
          f"{'at 30 fps: published':>21} {'dropped or late':>16}")  # fmt: skip
    print(f"{est:>13.1f} {dis:>14.1f} {est / dis:>6.2f} {'1.00':>5} {p50:>10.0f}ms {p99:>6.0f}ms "
          f"{n_pub:>21d} {n_drop:>16d}")  # fmt: skip


if __name__ == "__main__":
    main()
