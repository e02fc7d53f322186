"""Benchmark: generate the `paper` size simulated dataset and score SurgeMOD on it (not run in CI).

Records the paper's design on the sim bench (two environments, natural-motion baselines, 15 poke
sessions per environment over force scale, shear, force positioning and breathing noise, static
and pumping, plus no-contact controls), evaluates it with `surgemod evaluate`'s defaults (method
A, K = 20, ±1 s lag window), and prints our CC on the norm, u and v beside the paper's
0.832 / 0.63 / 0.496 (Complete column), the per-environment figures, and the timings.

Run:  .venv/bin/python bench/bench_paper_dataset.py --out paper_ds     (≈ 25–35 min on 2 cores)
      .venv/bin/python bench/bench_paper_dataset.py --out paper_ds --reuse   (score an existing dataset)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--out", type=Path, default=Path("paper_dataset"), help="dataset directory"
    )
    p.add_argument("--seed", type=int, default=0, help="dataset seed")
    p.add_argument("--reuse", action="store_true", help="score the dataset already in --out (no recording)")
    p.add_argument("--method", default="A", help="force estimator (A, B, C, disp, vel, acc)")
    a = p.parse_args(argv)

    from rig.dataset.generate import DatasetConfig, generate_dataset
    from surgemod.evaluation.evaluate import EvaluateConfig, evaluate_dataset
    from surgemod.evaluation.report import PAPER_CC, has_signal

    t_gen = 0.0
    manifest = a.out / "manifest.json"
    if not (a.reuse and manifest.is_file() and json.loads(manifest.read_text())["complete"]):
        t0 = time.perf_counter()
        generate_dataset(a.out, DatasetConfig(size="paper", seed=a.seed))
        t_gen = time.perf_counter() - t0
    t0 = time.perf_counter()
    ev = evaluate_dataset(a.out, a.out / "report", config=EvaluateConfig(method=a.method))
    t_eval = time.perf_counter() - t0
    tables = json.loads((ev.out_dir / "tables.json").read_text())
    cells = tables["overall"]["cells"]["ncc"]
    cols = [c["key"] for c in tables["overall"]["columns"]]
    print(f"\npaper-size dataset, seed {a.seed}: {len(ev.scores)} clips; method {a.method}")
    print(f"{'CC mean ± std':<16}" + "".join(f"{c + ' ours':>22}{'paper':>16}" for c in cols))
    for comp in ("norm", "u", "v", "u_all", "v_all"):  # u, v: clips where the projected component has signal
        row = f"{comp:<16}"
        for c in cols:
            s = cells[comp][c]
            ref = PAPER_CC.get(c, {}).get(comp.removesuffix("_all"))
            row += f"{s['mean']:>10.3f} ± {s['std']:.3f} n={s['n']:<2}" + (
                f"{ref[0]:>10.3f} ± {ref[1]:.3f}" if ref else f"{'–':>16}"
            )
        print(row)
    for comp, rows in tables["left_out"].items():
        why = ", ".join(f"{r['clip_id']} ({r['why']})" for r in rows)
        print(f"{comp}: {len(rows)} of {len(ev.scores)} clips left out (projected std or 5–95 % range < "
              f"{tables['config']['signal_fraction']:g} × the norm's): {why}")  # fmt: skip
    u_sig = [s.metrics["u"]["ncc"] for s in ev.scores if has_signal(s, "u", ev.config.signal_fraction)]
    if u_sig:
        print(f"u CC over the clips with u signal: min {min(u_sig):.3f} (target >= 0.8 on every one)")
    norm = cells["norm"]["complete"]["mean"]
    print(f"target CC(norm) mean >= 0.85: {'met' if norm >= 0.85 else 'NOT met'} ({norm:.3f})")
    for c in ev.controls:
        print(f"control {c.session}: predicted |F| std = {c.std_ratio:.4f} × the pokes' std" if c.std_ratio is not None
              else f"control {c.session}: no pokes to compare")  # fmt: skip
    print(f"time: generation {t_gen:.0f} s, evaluation {t_eval:.0f} s; report in {ev.out_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
