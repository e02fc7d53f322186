"""Run one protocol session from a script or the CLI: build the runner, handle Ctrl-C and Ctrl-Z, close.

>>> import tempfile
>>> from rig.protocol.files import load_protocol
>>> out = tempfile.mkdtemp()
>>> result = run_protocol(load_protocol("natural_motion").quick(), None, out, seed=1, camera=False,
...                       phantom_overrides={"cellcount": (4, 4, 1)})
>>> result.status, [p.name for p in result.phases], result.path.name
('completed', ['rest'], 'natural_motion_s1_001.mcap')
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from rig.bench_config import BenchConfig, load_bench_config
from rig.protocol.files import load_protocol
from rig.protocol.results import Progress, SessionResult
from rig.protocol.runner import SessionRunner
from rig.protocol.spec import Protocol

__all__ = ["run_protocol"]


def run_protocol(
    protocol: Protocol | str | Path,
    bench_config: BenchConfig | str | Path | None,
    out_dir: str | Path,
    *,
    sim: bool = True,
    seed: int = 0,
    phantom_overrides: Mapping[str, Any] | None = None,
    camera: bool = True,
    faults: Sequence[Any] = (),
    progress: Callable[[Progress], None] | None = None,
    tags: Mapping[str, Any] | None = None,
    name: str | None = None,
    handle_signals: bool = False,
    live: Any = None,
    anchor_utc_ns: int | None = None,
) -> SessionResult:
    """Run one session and close it; the Python entry point for scripts and dataset generators.

    ``protocol`` and ``bench_config`` may be objects, shipped names / paths, or None for the default
    bench. With ``handle_signals`` (main thread only) the first Ctrl-C aborts cleanly, a second one
    stops at once, and Ctrl-Z (SIGTSTP) toggles pause instead of suspending the process.
    ``anchor_utc_ns`` (sim only) fixes the UTC time of simulated time 0 (default: now).
    """
    proto = protocol if isinstance(protocol, Protocol) else load_protocol(protocol)
    bench = bench_config if isinstance(bench_config, BenchConfig) else load_bench_config(bench_config)
    runner = SessionRunner(
        proto,
        bench,
        out_dir,
        sim=sim,
        seed=seed,
        phantom_overrides=phantom_overrides,
        camera=camera,
        faults=faults,
        progress=progress,
        tags=tags,
        name=name,
        live=live,
        anchor_utc_ns=anchor_utc_ns,
    )
    previous: dict[int, Any] = {}
    if handle_signals and threading.current_thread() is threading.main_thread():

        def on_sigint(_sig: int, _frame: Any) -> None:
            if runner.finishing:
                return  # already venting and closing: let it finish
            if runner.abort_requested:
                raise KeyboardInterrupt
            runner.request_abort("keyboard interrupt (Ctrl-C)")

        def on_sigtstp(_sig: int, _frame: Any) -> None:
            runner.resume() if runner.paused else runner.pause()

        previous[signal.SIGINT] = signal.signal(signal.SIGINT, on_sigint)
        if hasattr(signal, "SIGTSTP"):
            previous[signal.SIGTSTP] = signal.signal(signal.SIGTSTP, on_sigtstp)
    try:
        with runner:
            runner.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return runner.result
