"""Benchmark: the estimator on clean and realistic footage, beside the naive baseline, with each robustness piece off.

For every seed, records the dataset twice (``--realism clean`` and ``realistic``: the same physics,
the camera differs) and evaluates each with the estimator's defaults and with one robustness piece
switched off at a time (the ablation), then prints, per realism and variant:

- CC of the norm over all clips (mean ± std across clips; with several seeds, the mean over seeds
  and their spread), the worst environment × condition cell (static/pumping × normal/shear);
- the naive baseline (the ROI's mean flow as computed: camera motion left in, no modes, no solve)
  measured in the same evaluation, and the estimate's margin over it in the worst cell;
- u and v on the shear sessions, and the no-contact controls' std over a poke's (max).

The issue's goals are printed beside: CC norm ≥ 0.85 overall and ≥ 0.80 per cell (realistic),
margin ≥ 0.15 per cell, u and v ≥ 0.65 on shear, controls ≤ 0.10, clean ≥ 0.95 (paper size).

Run:  .venv/bin/python bench/bench_realism.py --out realism_bench                 (small: ≈ 12 min)
      .venv/bin/python bench/bench_realism.py --size paper --seeds 0 1 2 --out realism_bench --variants full
      .venv/bin/python bench/bench_realism.py --view oblique --environments phantom exvivo inclusion --out realism_bench
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

#: evaluation variants: the defaults, then each robustness piece off, then all of them off
VARIANTS: dict[str, dict[str, bool]] = {
    "full": {},
    "no global motion": {"global_motion": False},
    "no specular mask": {"specular": False},
    "no tool painting": {"paint_tool": False},
    "no low-pass": {"lowpass_hz": None},
    "cubic registration": {"register_interpolation": "cubic"},
    "all off": {"global_motion": False, "specular": False, "paint_tool": False, "lowpass_hz": None},
}


def cells(doc: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """Clips grouped by environment × variant × force type (the paper's condition cells)."""
    out: dict[str, list[dict[str, Any]]] = {}
    for c in doc["clips"]:
        out.setdefault(f"{c['environment']} {c['variant']} {c['force_type']}", []).append(c)
    return out


def summary(doc: dict[str, Any]) -> dict[str, Any]:
    """The figures of one evaluation (see the module doc)."""
    est = np.array([c["metrics"]["norm"]["ncc"] for c in doc["clips"]])
    base = np.array([c["baseline"]["norm"]["ncc"] for c in doc["clips"]])
    by = cells(doc)
    cell_est = {k: float(np.mean([c["metrics"]["norm"]["ncc"] for c in v])) for k, v in by.items()}
    cell_margin = {k: cell_est[k] - float(np.mean([c["baseline"]["norm"]["ncc"] for c in v])) for k, v in by.items()}
    shear = [c for c in doc["clips"] if c["force_type"] == "shear"]
    controls = [c["std_ratio"] for c in doc["controls"] if c.get("std_ratio") is not None]
    worst = min(cell_est, key=cell_est.__getitem__)
    return {
        "cc": float(est.mean()), "cc_std": float(est.std()), "baseline": float(base.mean()),
        "worst_cell": worst, "worst_cc": cell_est[worst], "min_margin": min(cell_margin.values()),
        "u_shear": float(np.mean([c["metrics"]["u"]["ncc"] for c in shear])) if shear else float("nan"),
        "v_shear": float(np.mean([c["metrics"]["v"]["ncc"] for c in shear])) if shear else float("nan"),
        "controls": max(controls) if controls else float("nan"), "n": len(est),
    }  # fmt: skip


def run(args: argparse.Namespace) -> dict[tuple[str, str], list[dict[str, Any]]]:
    from rig.dataset import DatasetConfig, generate_dataset
    from rig.dataset.manifest import read_manifest
    from rig.execution import ExecutionConfig
    from rig.execution.storage import Storage
    from surgemod.evaluation.config import EvaluateConfig
    from surgemod.evaluation.evaluate import evaluate_dataset
    from surgemod.robust import RobustConfig

    exe = ExecutionConfig(workers=args.workers, progress=False)
    results: dict[tuple[str, str], list[dict[str, Any]]] = {}
    scene = ("" if args.view == "overhead" else f"_{args.view}") + (
        "" if tuple(args.environments) == ("phantom", "exvivo") else "_" + "-".join(args.environments)
    )
    for seed in args.seeds:
        for realism in args.realism:
            data = args.out / f"{args.size}_{realism}{scene}_seed{seed}"
            doc = read_manifest(Storage.at(data)) if (data / "manifest.json").is_file() else None
            if args.collect:  # only what earlier runs left: their reports
                for name in args.variants:
                    tables = args.out / f"report_{data.name}_{name.replace(' ', '_')}" / "tables.json"
                    if tables.is_file():
                        results.setdefault((realism, name), []).append(summary(json.loads(tables.read_text())))
                continue
            same = doc and doc.get("camera_realism") == realism and doc.get("camera_view", "overhead") == args.view
            if not (same and doc.get("complete")):
                t0 = time.perf_counter()
                cfg = DatasetConfig(size=args.size, seed=seed, realism=realism, view=args.view,
                                    environments=tuple(args.environments))  # fmt: skip
                generate_dataset(data, cfg, overwrite=True, execution=exe, log=lambda _s: None)
                print(f"# {data.name}: recorded in {time.perf_counter() - t0:.0f} s", flush=True)
            for name in args.variants:
                off = VARIANTS[name]
                robust = RobustConfig(**{k: v for k, v in off.items() if k != "paint_tool"})
                cfg = EvaluateConfig(plots=False, robust=robust, paint_tool=off.get("paint_tool", True))
                report = args.out / f"report_{data.name}_{name.replace(' ', '_')}"
                t0 = time.perf_counter()
                evaluate_dataset(data, report, config=cfg, execution=exe, log=lambda _s: None)
                s = summary(json.loads((report / "tables.json").read_text()))
                results.setdefault((realism, name), []).append(s)
                print(f"# {data.name} {name}: CC norm {s['cc']:.3f}, baseline {s['baseline']:.3f} "
                      f"({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
    return results


def table(results: dict[tuple[str, str], list[dict[str, Any]]]) -> str:
    """Markdown: one row per realism × variant, means over seeds (± their spread when more than one)."""

    def cell(runs: list[dict[str, Any]], key: str) -> str:
        v = np.array([r[key] for r in runs], float)
        return f"{v.mean():.3f}" + (f" ± {v.std():.3f}" if len(v) > 1 else "")

    rows = ["| frames | estimator | CC norm (clips: mean ± std) | worst cell | naive baseline | margin, worst cell "
            "| u shear | v shear | controls std / poke |", "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for (realism, name), runs in results.items():
        spread = f"{np.mean([r['cc'] for r in runs]):.3f} ± {np.mean([r['cc_std'] for r in runs]):.3f}"
        if len(runs) > 1:
            spread += f" (seeds ± {np.std([r['cc'] for r in runs]):.3f})"
        worst = min(runs, key=lambda r: r["worst_cc"])
        rows.append(f"| {realism} | {name} | {spread} (n={runs[0]['n']}) | {worst['worst_cell']}: {worst['worst_cc']:.3f} "
                    f"| {cell(runs, 'baseline')} | {min(r['min_margin'] for r in runs):+.3f} | {cell(runs, 'u_shear')} "
                    f"| {cell(runs, 'v_shear')} | {max(r['controls'] for r in runs):.3f} |")  # fmt: skip
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", choices=["small", "paper"], default="small", help="dataset size (default small)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="dataset seeds (default 0)")
    p.add_argument("--realism", nargs="+", choices=["clean", "realistic"], default=["clean", "realistic"])
    p.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS), metavar="VARIANT",
                   help=f"evaluation variants (default all: {', '.join(VARIANTS)})")  # fmt: skip
    p.add_argument("--view", choices=["overhead", "oblique"], default="overhead", help="camera view (default overhead)")
    p.add_argument("--environments", nargs="+", choices=["phantom", "exvivo", "inclusion"],
                   default=["phantom", "exvivo"], help="environments to record (default: the paper's two)")  # fmt: skip
    p.add_argument("--workers", type=int, default=2, help="Dask workers (default 2; 1 = this process)")
    p.add_argument("--collect", action="store_true", help="run nothing: tabulate the reports earlier runs left")
    p.add_argument("--out", type=Path, default=Path("realism_bench"), help="working directory (datasets are reused)")
    a = p.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    print(table(run(a)))
    print("\ngoals (realistic, full): CC norm >= 0.85, every cell >= 0.80, margin >= 0.15 per cell, u and v "
          ">= 0.65 on shear, controls <= 0.10; clean (full) >= 0.95 on the paper size")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
