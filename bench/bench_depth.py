"""Benchmark: RGB-D — recording depth beside colour, and what depth adds to the estimate.

``record``: the recorder is handed 640×480 frames at 30 fps in real time for ``--seconds``: colour only (the
realistic camera's, noisy),
colour + depth stored raw (16UC1), colour + depth as 16-bit PNG. The depth is the phantom's, with
the realistic L515-like noise redrawn every frame (so it compresses as a real one would). Printed
side by side, in one run: frames offered, written and dropped per topic, MB/s written, and the
ratio of each run's MB/s to the colour-only run's.

``evaluate``: records a dataset (``--size``, ``--realism``; sessions carry depth by default) and
evaluates it twice, RGB-only (the paper's estimator) and RGB-D (``EvaluateConfig(depth=True)``), then
prints per environment × condition cell: CC of the RGB-only norm, of the RGB-D norm, of norm3 and of
n, and n on the force-scale and breathing-noise sessions. Issue 16's goals are printed beside: n ≥
0.85 on force-scale and breathing-noise sessions, norm3 ≥ the RGB-only norm in every cell.

Run:  .venv/bin/python bench/bench_depth.py record --seconds 10
      .venv/bin/python bench/bench_depth.py evaluate --size paper --out depth_bench
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

W, H, FPS = 640, 480, 30


def _frames(n: int = 8) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Phantom colour frames as the realistic camera gives them (noise: they compress as a camera's do), their
    depth renders (m) and the camera matrix."""
    from sim.camera_realism import CameraDegrader, camera_realism
    from sim.phantom import Phantom, PhantomConfig

    ph = Phantom(PhantomConfig(width=W, height=H))
    camera = CameraDegrader(camera_realism("realistic"), ph.camera_matrix(), (H, W), seed=0)
    colour, depth = [], []
    for i in range(n):
        ph.step(20)
        colour.append(camera.degrade([ph.render()], i / FPS))
        depth.append(ph.render_depth())
    k = ph.camera_matrix()
    ph.close()
    return colour, depth, k


def record_once(fmt: str | None, seconds: float, colour: list[np.ndarray], depth: list[np.ndarray],
                k: np.ndarray, folder: Path) -> dict[str, Any]:  # fmt: skip
    """One real-time run: ``fmt`` None (colour only), "raw" or "png" depth."""
    from drivers.base import ImageSample
    from rig.record.image_codec import ImageEncoder, ImageStorage
    from rig.record.recorder import Recorder
    from sim.depth import DepthDegrader, depth_realism

    path = folder / f"{fmt or 'colour'}.mcap"
    noisy = DepthDegrader(depth_realism("realistic"), seed=1)
    n = int(seconds * FPS)
    encoder = ImageEncoder(ImageStorage(depth_format=fmt or "raw"))
    t0 = time.monotonic_ns()
    late = 0
    with Recorder(path, image_encoder=encoder) as rec:
        for i in range(n):
            due = t0 + round(i * 1e9 / FPS)
            while (now := time.monotonic_ns()) < due:
                time.sleep(min(0.002, (due - now) / 1e9))
            late += now - due > 1e9 / FPS
            meta: dict[str, Any] = {"K": k}
            if fmt is not None:  # the depth camera's own work (noise, holes) is part of the frame's cost
                meta.update(depth=noisy.degrade(depth[i % len(depth)], colour[i % len(colour)]), depth_scale_m=0.001)
            rec.write_sample("camera", ImageSample(t_device_ns=now, t_host_ns=now, seq=i, image=colour[i % len(colour)],
                                                   meta=meta))  # fmt: skip
    wall = (time.monotonic_ns() - t0) / 1e9
    size = path.stat().st_size
    return {"storage": "colour only" if fmt is None else f"colour + depth ({fmt})", "offered": n,
            "written": dict(rec.counts), "dropped": dict(rec.dropped), "late": late,
            "mb_s": size / 1e6 / wall, "mb": size / 1e6}  # fmt: skip


def bench_record(args: argparse.Namespace) -> int:
    colour, depth, k = _frames()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for fmt in (None, "raw", "png"):
            rows.append(record_once(fmt, args.seconds, colour, depth, k, Path(tmp)))
    base = rows[0]["mb_s"]
    print(f"# {W}×{H} @ {FPS} fps, {args.seconds:g} s per run, real time, one process")
    print("| storage | frames offered | /camera/color written | /camera/depth* written | dropped | late frames | MB | MB/s | × colour-only MB/s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        depth_written = sum(v for t, v in r["written"].items() if "/depth" in t and not t.endswith("/info"))
        print(f"| {r['storage']} | {r['offered']} | {r['written'].get('/camera/color', 0)} | {depth_written} | "
              f"{sum(r['dropped'].values())} | {r['late']} | {r['mb']:.1f} | {r['mb_s']:.1f} | {r['mb_s'] / base:.2f} |")
    return 0


def _cells(doc: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    for c in doc["clips"]:
        out.setdefault(f"{c['environment']} {c['variant']} {c['force_type']}", []).append(c)
    return out


def _mean(clips: list[dict[str, Any]], comp: str) -> float:
    return float(np.mean([c["metrics"][comp]["ncc"] for c in clips]))


def bench_evaluate(args: argparse.Namespace) -> int:
    from rig.dataset import DatasetConfig, generate_dataset
    from rig.execution import ExecutionConfig
    from surgemod.evaluation.config import EvaluateConfig
    from surgemod.evaluation.evaluate import evaluate_dataset

    exe = ExecutionConfig(workers=args.workers, progress=False)
    data = args.out / f"{args.size}_{args.realism}_seed{args.seed}"
    if not (data / "manifest.json").is_file():
        t0 = time.perf_counter()
        generate_dataset(data, DatasetConfig(size=args.size, seed=args.seed, realism=args.realism), overwrite=True,
                         execution=exe, log=lambda _s: None)  # fmt: skip
        print(f"# {data.name}: recorded in {time.perf_counter() - t0:.0f} s", flush=True)
    docs = {}
    for name, depth in (("rgb", False), ("rgbd", True)):
        report = args.out / f"report_{data.name}_{name}"
        if name == "rgb" and args.reuse_rgb and (report / "tables.json").is_file():
            docs[name] = json.loads((report / "tables.json").read_text())
            print(f"# {name}: the report in {report} reused", flush=True)
            continue
        t0 = time.perf_counter()
        evaluate_dataset(data, report, config=EvaluateConfig(plots=False, depth=depth), execution=exe, log=lambda _s: None)
        docs[name] = json.loads((report / "tables.json").read_text())
        print(f"# {name}: evaluated in {time.perf_counter() - t0:.0f} s", flush=True)
    rgb, rgbd = _cells(docs["rgb"]), _cells(docs["rgbd"])
    print("\n| cell | clips | CC norm, RGB-only | CC norm, RGB-D | CC norm3 | CC n | norm3 ≥ RGB-only norm |")
    print("|---|---|---|---|---|---|---|")
    ok_cells = True
    for key in rgb:
        a, b = _mean(rgb[key], "norm"), rgbd[key]
        ok = _mean(b, "norm3") >= a
        ok_cells &= ok
        print(f"| {key} | {len(b)} | {a:.3f} | {_mean(b, 'norm'):.3f} | {_mean(b, 'norm3'):.3f} | {_mean(b, 'n'):.3f} | "
              f"{'yes' if ok else 'NO'} |")
    every = [c for cl in rgbd.values() for c in cl]
    print(f"| all | {len(every)} | {_mean([c for cl in rgb.values() for c in cl], 'norm'):.3f} | {_mean(every, 'norm'):.3f} | "
          f"{_mean(every, 'norm3'):.3f} | {_mean(every, 'n'):.3f} | |")
    for exp in ("force_scale", "breathing_noise"):
        clips = [c for c in every if c["experiment"] == exp]
        if clips:
            ns = [c["metrics"]["n"]["ncc"] for c in clips]
            print(f"n on {exp}: {np.mean(ns):.3f} ± {np.std(ns):.3f} (min {min(ns):.3f}, {len(ns)} clips; goal ≥ 0.85)")
    print(f"norm3 ≥ RGB-only norm in every cell: {'yes' if ok_cells else 'no'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    r = sub.add_parser("record", help="depth beside colour at 640×480 @ 30 fps, real time")
    r.add_argument("--seconds", type=float, default=10.0)
    e = sub.add_parser("evaluate", help="RGB-only vs RGB-D on one dataset")
    e.add_argument("--size", choices=("small", "paper"), default="small")
    e.add_argument("--realism", choices=("clean", "realistic"), default="realistic")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    e.add_argument("--out", type=Path, default=Path("depth_bench"))
    e.add_argument("--reuse-rgb", action="store_true",
                   help="reuse OUT's RGB-only report when there (it does not read depth): only RGB-D is evaluated again")
    a = p.parse_args(argv)
    return bench_record(a) if a.what == "record" else bench_evaluate(a)


if __name__ == "__main__":
    sys.exit(main())
