"""``rig demo``: a small simulated session set end to end: record → modes → estimate → evaluate → scores.

Records, on the simulated bench, a natural-motion baseline and a few pokes in each environment
(silicone-like phantom, ex-vivo-like slab: static force scale, pumped breathing noise, a static
shear stroke) plus a no-contact control, as a small dataset (:mod:`rig.dataset.generate`); computes the mode
shapes, estimates the contact forces and scores them against the simulated F/T sensor like the
paper (:mod:`surgemod.evaluation.evaluate`); prints what was recorded and the score table. A few minutes on
two cores.
"""

from __future__ import annotations

import sys
from pathlib import Path

from rig.dataset.generate import DatasetConfig, SessionSpec, generate_dataset
from rig.session.inspect import inspect_session

__all__ = ["demo_plan", "run_demo"]


def demo_plan(*, seconds: float = 6.0, seed: int = 0) -> list[SessionSpec]:
    """The demo's sessions: ``seconds`` of natural motion per environment, then short pokes."""
    short = ("protocol.lead_in_s=1.5", "protocol.rest_s=1.5", "defaults={}")
    pokes = {
        "phantom": [
            ("demo", "force_scale", "static", "normal",
             ("trials=[{point_mm = [0.0, 0.0], force_n = 3.0, lock_s = 1.0}, {point_mm = [0.0, 0.0], force_n = 6.0, lock_s = 1.0}]",)),
            ("phantom_breathing", "breathing_noise", "pumping", "normal",
             ("trials=[{point_mm = [0.0, 0.0], depth_mm = 2.0, lock_s = 1.5}, {point_mm = [0.0, 0.0], depth_mm = 3.0, lock_s = 1.5}]",)),
            ("phantom_shear", "shear", "static", "shear",
             ("trials=[{point_mm = [-8.0, 0.0], force_n = 1.5, lock_s = 1.0, shear = {direction_deg = 0.0, length_mm = 16.0}}]",)),
        ],
        "exvivo": [
            ("exvivo_force_scale", "force_scale", "static", "normal",
             ("trials=[{point_mm = [0.0, 0.0], force_n = 3.0, lock_s = 1.0}, {point_mm = [0.0, 0.0], force_n = 6.0, lock_s = 1.0}]",)),
            ("exvivo_breathing", "breathing_noise", "pumping", "normal",
             ("trials=[{point_mm = [0.0, 0.0], depth_mm = 0.8, lock_s = 1.5}, {point_mm = [0.0, 0.0], depth_mm = 1.2, lock_s = 1.5}]",)),
        ],
    }  # fmt: skip
    specs: list[SessionSpec] = []
    for env, rows in pokes.items():
        specs.append(SessionSpec(name=f"{env}_natural", environment=env, role="modes", protocol="natural_motion",
                                 experiment="natural_motion", variant="pumping",
                                 overrides=(f"protocol.lead_in_s={seconds:g}",), seed=seed * 1000 + len(specs)))  # fmt: skip
        for name, proto, variant, force, trials in rows:
            specs.append(SessionSpec(name=name, environment=env, role="poke", protocol=proto, experiment=proto,
                                     variant=variant, force_type=force, overrides=short + trials,
                                     seed=seed * 1000 + len(specs)))  # fmt: skip
    specs.append(SessionSpec(name="phantom_control", environment="phantom", role="control", protocol="natural_motion",
                             experiment="control", variant="static",
                             overrides=("pumping.enabled=false", "protocol.lead_in_s=3"), seed=seed * 1000 + len(specs)))  # fmt: skip
    return specs


def run_demo(out_dir: Path, *, seconds: float = 6.0, quiet: bool = False, workers: int | None = None) -> int:
    """Record the demo set into ``out_dir`` (first poke: ``demo.mcap``), evaluate it, print the scores.

    :param seconds: length of each natural-motion baseline (the modal clip), sim seconds (>= 2).
    :param workers: local worker processes for recording and scoring (None: one per core; 1: this process).
    """
    from rig.execution import ExecutionConfig
    from surgemod.evaluation.evaluate import evaluate_dataset
    from surgemod.evaluation.report import overall_table, paper_comparison, render_markdown

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    say = (lambda line: None) if quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    specs = demo_plan(seconds=max(2.0, seconds))
    print(f"recording {len(specs)} simulated sessions (natural motion {max(2.0, seconds):g} s per environment, "
          f"then pokes) → {out_dir}", file=sys.stderr)  # fmt: skip
    execution = ExecutionConfig(workers=workers, progress=False)
    # colour only: the demo scores the RGB-only estimator (the paper's); depth cost its recording 8 % more time
    cfg = DatasetConfig(size="small", natural_s=max(2.0, seconds), depth=False)
    data = generate_dataset(out_dir, cfg, specs=specs, flat=True, overwrite=True, log=say, execution=execution)
    print(inspect_session(out_dir / "demo.mcap").to_text())
    sim = sum(s["session_s"] for s in data.sessions)
    print(f"recorded {len(data.sessions)} sessions: {sim:.0f} s simulated in {data.wall_s:.0f} s wall")
    print(
        "estimating: modes from each natural-motion session, contact force near each poke, scores ...",
        file=sys.stderr,
    )
    ev = evaluate_dataset(out_dir, out_dir / "report", log=say, execution=execution)
    overall = overall_table(ev.scores)
    print()
    print(render_markdown(overall, "Scores (paper layout: Complete / Phantom / Ex-Vivo)"))
    print("CC beside the paper:\n" + paper_comparison(overall))
    for s in ev.scores:
        m = s.metrics
        print(f"  {s.clip_id:<22} {s.environment:<8} {s.variant} {s.force_type:<7} CC norm {m['norm']['ncc']:.3f} "
              f"(lag {m['norm']['lag_s']:+.2f} s)  u {m['u']['ncc']:.3f}  v {m['v']['ncc']:.3f}")  # fmt: skip
    for c in ev.controls:
        print(f"  control {c.session}: predicted |F| std {c.pred_norm_std:.3g} "
              f"(= {c.std_ratio or 0:.3f} × the pokes'), no contact")  # fmt: skip
    print(
        f"\nreport: {ev.out_dir / 'tables.md'} and {ev.out_dir / 'figures'}/ (evaluation {ev.wall_s:.0f} s)"
    )
    return 0 if data.ok else 1
