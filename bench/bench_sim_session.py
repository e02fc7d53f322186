"""Sim speed: a 10 s simulated session with rendering, as sim seconds per wall second.

Prints, side by side in one run: physics only, physics + rendering, and the full recorded session
(physics, rendering, four device twins and the MCAP writer).

    python bench/bench_sim_session.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from rig.record.sim_session import PokeSessionConfig, run_poke_session  # noqa: E402
from sim.phantom import Phantom  # noqa: E402


def physics_only(seconds: float, render: bool) -> float:
    p = Phantom(render=render)
    steps = int(round(seconds / p.config.timestep_s))
    per_frame = int(round(1 / 30 / p.config.timestep_s))
    t0 = time.perf_counter()
    for k in range(steps):
        p.set_pressure_pa(15000.0 if (k * p.config.timestep_s * 2) % 1 < 0.5 else 0.0)
        p.step()
        p.ft_wrench()
        if render and k % per_frame == 0:
            p.render()
    wall = time.perf_counter() - t0
    p.close()
    return wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    s = args.seconds
    rows = [
        ("physics + wrench", physics_only(s, render=False)),
        ("physics + wrench + 640×480 render @30 fps", physics_only(s, render=True)),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        summary = run_poke_session(Path(tmp) / "b.mcap", PokeSessionConfig(seconds=s))
        size = (Path(tmp) / "b.mcap").stat().st_size
    rows.append(("full recorded session (4 twins + MCAP)", summary.wall_seconds))
    print(f"{s:.0f} s simulated session, {os.cpu_count()} CPU cores")
    print(f"{'what':<44} {'wall s':>7} {'sim s / wall s':>15}")
    for name, wall in rows:
        print(f"{name:<44} {wall:>7.2f} {s / wall:>15.2f}")
    print(
        f"session file: {size / 1e6:.1f} MB, {sum(summary.counts.values())} messages, "
        f"{sum(summary.dropped.values())} dropped"
    )


if __name__ == "__main__":
    main()
