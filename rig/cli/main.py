"""``rig``: the bench command line.

Run a simulated session and look at it::

    rig demo                                  # small sim session set → demo_out/, estimates, prints the scores
    rig record --sim --seconds 10 --out s.mcap
    rig inspect s.mcap [--json]
    rig doctor s.mcap [--json]                # quality report with a pass/fail verdict
    rig recover crashed.mcap                  # rebuild a file a crash left unclosed

Every subcommand has ``--help``. User errors print one line ``error: ...`` and exit with code 2.
A damaged or torn session file is not a user error: ``rig inspect`` and ``rig doctor`` name each
damaged record and exit with code 4 when the file was never closed or some recorded messages could
not be read; ``rig recover`` keeps every intact chunk and exits 0 once the rebuilt file is verified.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from rig import __version__
from rig.outputs import out_dir, out_file

os.environ.setdefault("MUJOCO_GL", "egl")

#: modules that add a subcommand group through ``add_parser(subparsers)``
SUBCOMMAND_MODULES: list[str] = ["rig.cli.calibrate", "rig.cli.camera", "rig.cli.arm", "rig.cli.run", "rig.cli.ft", "rig.cli.regulator", "rig.cli.dataset", "rig.cli.live"]


def _user_errors() -> tuple[type[BaseException], ...]:
    from drivers.base import DriverError
    from rig.errors import RecorderError, UserError

    errors: list[type[BaseException]] = [UserError, DriverError, RecorderError]
    from calibration.errors import CalibrationError
    from rig.execution.errors import ExecutionError
    from surgemod.errors import EstimatorError

    errors += [CalibrationError, EstimatorError, ExecutionError]
    return tuple(errors)


def _progress_printer(enabled: bool) -> Callable[[float, float, str], None] | None:
    if not enabled:
        return None
    from tqdm import tqdm

    bar = tqdm(total=100, unit="%", desc="session", leave=False, file=sys.stderr,
               bar_format="{desc}: {bar} {n:.0f}% [{elapsed}]")

    def update(t: float, total: float, phase: str) -> None:
        bar.set_description(f"session {t:5.1f}/{total:.0f} s  {phase}")
        bar.n = min(100.0, 100.0 * t / total)
        bar.refresh()
        if phase == "done":
            bar.close()

    return update


def cmd_record(args: argparse.Namespace) -> int:
    from rig.cli.live import live_sink, start_live
    from rig.errors import UserError
    from rig.record.sim_session import PokeSessionConfig, run_poke_session
    from rig.session.inspect import inspect_session

    if not args.sim:
        raise UserError("only --sim is available for `rig record`; real benches run `rig run PROTOCOL`")
    out = Path(args.out)
    cfg = PokeSessionConfig(seconds=args.seconds, depth_mm=args.depth, poke=not args.no_poke,
                            pump=not args.no_pump, camera_depth=not args.no_depth)
    live = start_live(args)  # first: a port in use stops here, before any file or device
    warn_unclosed(out.parent)
    try:
        sink = live_sink(args, live, sim=True)
        summary = run_poke_session(out, cfg, progress=_progress_printer(not args.quiet), live=sink)
    finally:
        if live is not None:
            live.close()
    info = inspect_session(out)
    print(info.to_text())
    print(f"simulated {summary.sim_seconds:.1f} s in {summary.wall_seconds:.1f} s wall "
          f"({summary.sim_seconds / summary.wall_seconds:.2f} sim s per wall s)")
    return 0


def warn_unclosed(directory: Path) -> None:
    """Tell the operator about session files a previous run left unclosed, and how to recover them."""
    from rig.record.recover import find_unclosed

    for path in find_unclosed(directory):
        print(f"warning: {path} was left unclosed by a previous run; recover it with `rig recover {path}`",
              file=sys.stderr)


def cmd_doctor(args: argparse.Namespace) -> int:
    from rig.record.damage import DAMAGED_EXIT_CODE
    from rig.session.doctor import Thresholds, diagnose, save_sidecar

    thresholds = Thresholds.from_toml(args.thresholds) if args.thresholds else None
    report = diagnose(args.file, thresholds)
    print(json.dumps(report.to_json(), indent=2) if args.json else report.to_text())
    if args.save:
        save_sidecar(report)
    if report.partial:
        return DAMAGED_EXIT_CODE
    return 0 if report.verdict == "pass" else 1


def cmd_recover(args: argparse.Namespace) -> int:
    from rig.record.recover import recover

    report = recover(args.file, args.out)
    print(report.to_text())
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    from rig.record.damage import DAMAGED_EXIT_CODE
    from rig.session.inspect import inspect_session

    info = inspect_session(args.file, fast=args.fast)
    print(json.dumps(info.to_json(), indent=2) if args.json else info.to_text())
    return DAMAGED_EXIT_CODE if info.damaged_or_torn else 0


def cmd_demo(args: argparse.Namespace) -> int:
    from rig.cli.demo import run_demo

    return run_demo(Path(args.out), seconds=args.seconds, quiet=args.quiet, workers=args.workers)


def build_parser() -> argparse.ArgumentParser:
    from rig.cli.live import add_estimate_arguments, add_live_arguments

    parser = argparse.ArgumentParser(
        prog="rig", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"rig {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("demo", help="record a small simulated session set, estimate the forces, print the scores",
                       description="End to end on the simulated bench: record natural-motion baselines and a few "
                                   "pokes on two phantoms (silicone-like, ex-vivo-like) plus a no-contact control, "
                                   "compute the mode shapes, estimate the contact forces, score them against the "
                                   "simulated F/T sensor like the paper, and print what was recorded and the score "
                                   "table. A few minutes on two cores.")
    p.add_argument("--out", default="demo_out", type=out_dir, help="output directory (default: %(default)s)")
    p.add_argument("--seconds", type=float, default=6.0,
                   help="natural-motion baseline length per environment, sim seconds (default: %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no per-session progress lines")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local worker processes recording and scoring the sessions; 1 runs in this process "
                        "(default: one per core)")  # fmt: skip
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("record", help="record a session to an MCAP file",
                       description="Record a session. With --sim, the in-process simulated bench runs a "
                                   "pumped phantom with one poke (rest → push → lock → release).")
    p.add_argument("--sim", action="store_true", help="use the simulated bench")
    p.add_argument("--seconds", type=float, default=10.0, help="session length in seconds")
    p.add_argument("--depth", type=float, default=4.0, help="poke depth below the rest surface, mm")
    p.add_argument("--no-poke", action="store_true", help="natural motion only (pumping, no contact)")
    p.add_argument("--no-pump", action="store_true", help="no pumping")
    p.add_argument("--no-depth", action="store_true",
                   help="no depth: by default the camera records depth aligned to colour on /camera/depth (16UC1 mm)")
    p.add_argument("--out", required=True, type=out_file, help="output .mcap path")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_live_arguments(p)
    add_estimate_arguments(p)
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("inspect", help="list topics, message counts, rates and duration of a session",
                       description="Summarise a session file: topics, types, message counts, rates, "
                                   "duration, metadata records and attachments. Chunk CRCs are checked, and "
                                   "each damaged or torn record is named on a `damaged:` line (byte range, "
                                   "time span, topics). Exit code 0; 4 when the file was never closed or some "
                                   "recorded messages could not be read (torn or damaged); 2 for a file that "
                                   "is not MCAP.")
    p.add_argument("file", help="an .mcap session file")
    p.add_argument("--json", action="store_true", help="machine-readable output (with a `damaged` list)")
    p.add_argument("--fast", action="store_true",
                   help="skip the chunk CRC check (a damaged chunk that still decompresses goes unseen)")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("doctor", help="quality report of a session with a pass/fail verdict",
                       description="Per stream: effective rate, capture-time jitter, sequence gaps and lost "
                                   "samples, clock-fit residuals, drift and resets; F/T bias drift between "
                                   "rest phases; pressure tracking error; colour frames without depth and the share of pixels with no depth "
                                   "return (RGB-D cameras); damaged or torn records. Exit code 0 "
                                   "on pass, 1 on fail, 4 on fail because the file was never closed or some "
                                   "recorded messages could not be read (torn or damaged); 2 for a file that "
                                   "is not MCAP.")
    p.add_argument("file", help="an .mcap session file")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--thresholds", help="TOML file overriding the pass/fail thresholds")
    p.add_argument("--save", action="store_true", help="also write FILE.quality.json (read by `rig sessions`)")
    p.set_defaults(func=cmd_doctor)

    p = sub.add_parser("recover", help="rebuild a session file that a crash left unclosed or a copy damaged",
                       description="Copy every intact (CRC-checked) chunk of a torn or damaged file into a new "
                                   "indexed file, verify it, and label it partial with the loss window. Each "
                                   "damaged or torn record is reported with its byte range and, where the file "
                                   "says, its time span and topics. Exit code 0 once the rebuilt file is "
                                   "verified; 2 for a file that is not MCAP or holds nothing intact.")
    p.add_argument("file", help="the unclosed or damaged .mcap file")
    p.add_argument("--out", type=out_file, help="output path (default: FILE.recovered.mcap)")
    p.set_defaults(func=cmd_recover)

    for module_name in SUBCOMMAND_MODULES:
        importlib.import_module(module_name).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``rig``; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)  # --out paths are checked (and made) here
        return int(args.func(args) or 0)
    except _user_errors() as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
