"""``rig demo``: one simulated session end to end, with a summary a person can read."""

from __future__ import annotations

import sys
from pathlib import Path

from rig.inspect import inspect_session
from rig.sim_session import PokeSessionConfig, run_poke_session


def run_demo(out_dir: Path, *, seconds: float = 10.0, quiet: bool = False) -> int:
    """Record a sim poking session into ``out_dir`` and print what was recorded."""
    from rig.cli import _progress_printer

    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "demo.mcap"
    print(f"recording a {seconds:.0f} s simulated poking session (2 Hz, 0.15 bar pumping; one 4 mm poke) "
          f"→ {path}", file=sys.stderr)
    summary = run_poke_session(path, PokeSessionConfig(seconds=seconds), progress=_progress_printer(not quiet))
    print(inspect_session(path).to_text())
    print("phases: " + ", ".join(f"{name}@{t:.2f}s" for t, name in summary.phases))
    print(f"simulated {summary.sim_seconds:.1f} s in {summary.wall_seconds:.1f} s wall "
          f"({summary.sim_seconds / summary.wall_seconds:.2f} sim s per wall s)")
    return 0
