"""``rig run`` and ``rig sessions``: run a protocol on the bench, and find recorded sessions again.

Run the paper's force-scale experiment on the simulated bench, then list what was recorded::

    rig run force_scale --sim --out runs/
    rig run my_protocol.toml --config bench.toml --out runs/ --set trials.0.force_n=3
    rig sessions runs/ --protocol force_scale --where force_n=4

While a session runs, Ctrl-Z pauses (and resumes) at the next phase boundary and Ctrl-C aborts
cleanly: the regulator vents, the tool lifts to its hover height and goes home, the file is closed.
A second Ctrl-C stops everything where it is. Exit codes: 0 completed, 2 bad input, 3 safety trip,
130 aborted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from rig.outputs import out_dir

os.environ.setdefault("MUJOCO_GL", "egl")

EXIT_TRIPPED = 3
EXIT_ABORTED = 130


class ProgressPrinter:
    """Phase, time, force and pressure on stderr.

    On a terminal one line is refreshed in place and a new one starts at each phase; otherwise
    (a log, a pipe) a line is written at each phase change and every ``every_s`` of session time.
    """

    def __init__(self, stream: TextIO | None = None, *, refresh_s: float = 0.2, every_s: float = 1.0):
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.refresh_s, self.every_s = refresh_s, every_s
        self._phase: tuple[str, int | None, bool] | None = None
        self._last_wall = 0.0
        self._last_t = -1e9

    def __call__(self, p: Any) -> None:
        trial = f"trial {p.trial + 1}/{p.n_trials}" if p.trial is not None else "session"
        state = "  PAUSED" if p.holding else "  pausing at the next phase" if p.paused else ""
        line = (f"[{p.t_s:6.1f}/{p.total_s:.0f} s] {trial:<11} {p.phase:<8} Fz {p.fz_n:6.2f} N  "
                f"p {p.pressure_bar:5.3f} bar{state}")  # fmt: skip
        key = (p.phase, p.trial, p.holding)
        now = time.monotonic()
        if key != self._phase or (not self.tty and p.t_s - self._last_t >= self.every_s):
            self._phase, self._last_t = key, p.t_s
            self.stream.write(("\r\x1b[K" if self.tty else "") + line + "\n")
        elif self.tty and now - self._last_wall >= self.refresh_s:
            self.stream.write("\r\x1b[K" + line)
        else:
            return
        self._last_wall = now
        self.stream.flush()


def cmd_run(args: argparse.Namespace) -> int:
    from rig.bench_config import load_bench_config
    from rig.cli.live import live_sink, start_live
    from rig.errors import UserError
    from rig.protocol.files import load_protocol, shipped_protocols
    from rig.protocol.run import run_protocol

    if args.list:
        for name in shipped_protocols():
            print(f"{name:<20} {load_protocol(name).summary()}")
        return 0
    if args.protocol is None:
        raise UserError("rig run: name a protocol file or a shipped protocol (rig run --list shows them)")
    protocol = load_protocol(args.protocol, overrides=args.set)
    if args.quick:
        protocol = protocol.quick()
    bench = load_bench_config(args.config)
    out = Path(args.out)
    sim = args.sim or bench.all_sim
    live = start_live(args)  # a port in use stops here, before any device or file
    if not args.quiet:
        where = "sim" if sim else f"bench {bench.name!r}"
        print(
            f"{protocol.name}: {protocol.summary()} on {where}; Ctrl-Z pauses, Ctrl-C aborts", file=sys.stderr
        )
    try:
        result = run_protocol(
            protocol,
            bench,
            out,
            sim=sim,
            seed=args.seed,
            camera=not args.no_camera,
            progress=None if args.quiet else ProgressPrinter(),
            name=args.name,
            handle_signals=True,
            live=live_sink(args, live, sim=sim),
        )
    finally:
        if live is not None:
            live.close()
    pushes = ", ".join(
        f"{pu.target:g}{'N' if pu.mode.value == 'force' else 'mm'}→{pu.force_n:.2f}N" for pu in result.pushes
    )
    print(
        f"{result.path}  {result.status}  {result.session_s:.1f} s session in {result.wall_s:.1f} s wall"
        + (f"  pushes: {pushes}" if pushes else "")
    )
    for pu in result.unsettled:
        print(f"warning: trial {pu.trial}: the force never settled at {pu.target:g} N (it reached {pu.force_n:.2f} N "
              "before the push timed out); the trial is in the file, but not at the force asked for", file=sys.stderr)  # fmt: skip
    if result.status == "tripped":
        print(f"safety trip: {result.trip}", file=sys.stderr)
        return EXIT_TRIPPED
    return EXIT_ABORTED if result.status == "aborted" else 0


def cmd_sessions(args: argparse.Namespace) -> int:
    from rig.session.catalogue import filter_sessions, format_table, parse_where, scan_sessions

    root = Path(args.dir)
    entries = filter_sessions(scan_sessions(root), protocol=args.protocol, where=parse_where(args.where))
    if args.json:
        print(json.dumps([e.to_json() for e in entries], indent=2, default=str))
    else:
        print(format_table(entries, root=root if root.is_dir() else None))
    return 0


def add_parser(subparsers: Any) -> None:
    """Add ``rig run`` and ``rig sessions`` to the ``rig`` command line."""
    from rig.cli.live import add_estimate_arguments, add_live_arguments

    p = subparsers.add_parser(
        "run",
        help="run a poking protocol and record the session",
        description="Run a protocol (a TOML file or a shipped name: natural_motion, force_scale, shear, "
        "force_positioning, breathing_noise) on the bench from --config (default: all sim) and record "
        "one MCAP session. Ctrl-Z pauses at the next phase, Ctrl-C aborts cleanly.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("protocol", nargs="?", help="protocol .toml file or shipped protocol name")
    p.add_argument("--config", help="bench config .toml (default: the shipped all-sim bench)")
    p.add_argument(
        "--sim", action="store_true", help="run every role on its sim twin, whatever the config says"
    )
    p.add_argument("--out", default=".", type=out_dir, help="output folder, created if missing (default: current folder)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sim noise (default: 0)")
    p.add_argument("--name", help="session file stem (default: <protocol>_s<seed>_<n>)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a protocol value, e.g. --set trials.0.force_n=3 --set pumping.enabled=true",
    )
    p.add_argument("--quick", action="store_true", help="short version: two trials, short rests and holds")
    p.add_argument("--no-camera", action="store_true", help="do not record the camera")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--list", action="store_true", help="list the shipped protocols and exit")
    add_live_arguments(p)
    add_estimate_arguments(p)
    p.set_defaults(func=cmd_run)

    p = subparsers.add_parser(
        "sessions",
        help="list recorded sessions with protocol, parameters, duration and quality",
        description="List the sessions under DIR: protocol, status, duration, quality verdict (from rig doctor), "
        "whether it carries depth, and parameters. Filter with --protocol and --where KEY=VALUE (KEY is a "
        "parameter such as pumping.enabled, trials.0.force_n, seed or tag.environment, or depth; a bare last "
        "part like force_n matches any trial): --where depth=true lists the sessions an RGB-D estimate can use.",
    )
    p.add_argument("dir", nargs="?", default=".", help="directory to scan recursively (default: .)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--protocol", help="only sessions of this protocol (name or experiment)")
    p.add_argument(
        "--where", action="append", default=[], metavar="KEY=VALUE", help="parameter filter (repeatable)"
    )
    p.set_defaults(func=cmd_sessions)


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``python -m rig.cli.run run ...``) with the ``rig`` error handling."""
    from drivers.base import DriverError
    from rig.errors import RecorderError, UserError

    parser = argparse.ArgumentParser(
        prog="rig", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    add_parser(sub)
    try:
        args = parser.parse_args(argv)  # --out paths are checked (and made) here
        return int(args.func(args) or 0)
    except (UserError, DriverError, RecorderError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_ABORTED


if __name__ == "__main__":
    sys.exit(main())
