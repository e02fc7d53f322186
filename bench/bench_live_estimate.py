"""Live force estimate against bare OpenCV DIS, side by side in one run: does it keep up with a 30 fps camera?

On realistic 640×480 footage of the simulated bench (``rig dataset --realism realistic``: shot and read
noise, gain flicker, blur, lens distortion, JPEG, a swaying mount; the phantom's force-scale poke,
its organ mask from the dataset), once per camera view (overhead: the bench camera, the organ a
quarter of the frame; oblique: close and low, the organ filling most of it), on the same decoded frames:

- DIS alone: OpenCV DIS, medium preset, reference → frame, one thread (``cv2.setNumThreads(1)``), on
  the whole frame;
- the live estimate (:class:`rig.live.estimate.LiveEstimate`, what ``rig record --modes/--roi`` runs,
  with the estimator's defaults: ECC stabilisation, instrument and highlight masks, forward–backward and
  brightness checks, filtering, the method-A solve, the low-pass), frames offered as fast as it takes
  them, end to end (offer → /surgemod/force written);
- latency: the same estimate fed at the camera's 30 fps; capture (offer) to publish, p50 and p99,
  with the frames it dropped (its queue holds 64).

The goals of issue 17: estimate ≥ 30 fps, ratio to DIS alone ≥ 1.0, latency p99 ≤ 100 ms.

Run:  .venv/bin/python bench/bench_live_estimate.py [--frames 150] [--data DIR]   (3–4 minutes on 2 cores;
      the footage is recorded into DIR, default .bench_footage, once, and reused)
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from rig.live.estimate import FORCE_TOPIC, LiveEstimate
from rig.record.recorder import TimeAnchor
from surgemod.clip import load_clip
from surgemod.modes import ModeBasis

TOPIC = "/camera/color/compressed"
SESSION = "phantom_01_force_scale_static"


class _Sink:
    """Stands where the recorder stands: notes when each force is written (host ns)."""

    def __init__(self) -> None:
        self.anchor = TimeAnchor(monotonic_ns=0, utc_ns=0)
        self.published: list[tuple[int, int]] = []  # (capture ns, publish ns)

    def write_raw(
        self, topic: str, suffix: str, message: dict, *, t_host_ns: int, t_capture_ns: int, seq: int
    ) -> None:
        if topic == FORCE_TOPIC:  # the overlay image goes out too, every 10th frame
            self.published.append((t_capture_ns, time.monotonic_ns()))


def footage(data: Path, view: str, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(frames (T, 480, 640, 3) uint8 RGB, organ mask) of the phantom's poke seen from ``view``, recorded once."""
    root = data / view
    mcap = root / "phantom" / f"{SESSION}.mcap"
    if not mcap.is_file():
        print(f"recording the {view} footage into {root} (about a minute) ...", flush=True)
        subprocess.run([str(Path(sys.executable).with_name("rig")), "dataset", "--sim", "--out", str(root), "--size", "small",
                        "--image-size", "640x480", "--environments", "phantom", "--no-depth", "--view", view,
                        "--only", SESSION, "--no-progress"], check=True, stdout=subprocess.DEVNULL)  # fmt: skip
    clip = load_clip(mcap)
    frames = np.stack([f for _, f in zip(range(n_frames), clip.iter_frames(), strict=False)])
    mask = cv2.imread(str(root / "phantom" / "organ_mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    return frames, mask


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
    ap.add_argument("--frames", type=int, default=150, help="frames per run (default: %(default)s, 5 s)")
    ap.add_argument("--data", type=Path, default=Path(".bench_footage"),
                    help="where the footage is recorded once and reused (default: %(default)s)")  # fmt: skip
    ap.add_argument("--views", nargs="+", default=["overhead", "oblique"], choices=["overhead", "oblique"])
    a = ap.parse_args()
    rows = []
    for view in a.views:
        frames, mask = footage(a.data, view, a.frames)
        ys, xs = np.nonzero(mask)
        x, y = int(round(xs.mean())), int(round(ys.mean()))
        roi = f"{x - 10},{y - 10},20,20"
        print(f"load average before the {view} runs: {', '.join(f'{v:.1f}' for v in os.getloadavg())}", flush=True)
        with tempfile.TemporaryDirectory() as tmp:
            modes = _modes(mask, Path(tmp) / "modes.npz")
            dis = est = 0.0
            for _ in range(2):  # best of two, interleaved: other processes share these cores
                dis = max(dis, dis_alone_fps(frames))  # DIS first: the estimate below uses the cv2 threads back
                est = max(est, estimate_fps(frames, modes, roi))
            p50, p99, n_pub, n_drop = paced_latency(frames, modes, roi)
        rows.append((view, int(mask.sum()), len(frames), est, dis, p50, p99, n_pub, n_drop))
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"\nLive estimate vs OpenCV DIS on realistic 640x480 sim footage, K = 20, ROI 20x20 px; "
          f"{os.cpu_count()} cores, load average {load} at the end")  # fmt: skip
    print(f"{'view':>9} {'mask px':>8} {'frames':>6} {'estimate fps':>13} {'DIS-alone fps':>14} {'ratio':>6} "
          f"{'goal':>5} {'latency p50':>12} {'p99':>8} {'at 30 fps: published':>21} {'dropped or late':>16}")  # fmt: skip
    for view, n_px, n, est, dis, p50, p99, n_pub, n_drop in rows:
        print(f"{view:>9} {n_px:>8d} {n:>6d} {est:>13.1f} {dis:>14.1f} {est / dis:>6.2f} {'1.00':>5} "
              f"{p50:>10.0f}ms {p99:>6.0f}ms {n_pub:>21d} {n_drop:>16d}")  # fmt: skip


if __name__ == "__main__":
    main()
