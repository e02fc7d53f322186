"""``--live [HOST:]PORT`` for the recording commands, and ``rig live``.

Watch a simulated session in Foxglove while it records (Open connection → Foxglove WebSocket →
the URL printed on stderr)::

    rig record --sim --seconds 30 --out s.mcap --live 8765
    rig camera record --backend sim --seconds 10 --out cam.mcap --live 0.0.0.0:8765 --live-width 480

The server binds 127.0.0.1 unless a host is given and serves the file's topics, schemas and CDR
bytes; the camera goes out as a downscaled JPEG on ``/camera/color/compressed``. A port in use is
one ``error:`` line and exit code 2, before anything else has started.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

__all__ = [
    "add_estimate_arguments",
    "add_live_arguments",
    "add_parser",
    "layout_path",
    "live_sink",
    "start_live",
]


def add_live_arguments(p: argparse.ArgumentParser) -> None:
    """Add ``--live`` and its image/backlog knobs to a recording subcommand."""
    g = p.add_argument_group("live view (Foxglove WebSocket)")
    g.add_argument("--live", metavar="[HOST:]PORT",
                   help="serve the session live to Foxglove while it records (host default 127.0.0.1)")  # fmt: skip
    g.add_argument("--live-width", type=int, default=320, metavar="PX",
                   help="width of the live JPEG camera frames, px (default: %(default)s)")  # fmt: skip
    g.add_argument("--live-jpeg-quality", type=int, default=70, metavar="Q",
                   help="quality of the live JPEG frames, 1-100 (default: %(default)s)")  # fmt: skip
    g.add_argument("--live-backlog", type=int, default=1024, metavar="N",
                   help="messages buffered per client before a slow client loses its oldest (default: %(default)s)")  # fmt: skip


def add_estimate_arguments(p: argparse.ArgumentParser) -> None:
    """Add ``--modes`` and ``--roi``: the live force estimate on ``/surgemod/force``."""
    g = p.add_argument_group("live force estimate (/surgemod/force, recorded and live)")
    g.add_argument(
        "--modes", metavar="MODES.npz", help="modes file from `surgemod modes`: estimate the force live"
    )
    g.add_argument("--roi", metavar="x,y,w,h", help="contact region in pixels, as `surgemod estimate --roi`")


def live_sink(args: argparse.Namespace, server: Any, *, sim: bool) -> Any:
    """What the recorder feeds: the server, the live estimate (``--modes``/``--roi``), both, or None.

    ``sim``: the estimate may make the (free-running) session wait, so it sees every frame.
    """
    modes, roi = getattr(args, "modes", None), getattr(args, "roi", None)
    if (modes is None) != (roi is None):
        from rig.errors import UserError

        raise UserError("the live estimate needs both --modes and --roi")
    if modes is None:
        return server
    from rig.live.estimate import LiveEstimate, LiveTee

    estimate = LiveEstimate(modes, roi, block_when_full=sim)
    return estimate if server is None else LiveTee(server, estimate)


def start_live(args: argparse.Namespace, *, replay: bool = False) -> Any:
    """Start the live server ``args.live`` asks for (None without ``--live``); prints its URL.

    Call it before opening devices or files: a port in use raises a one-line user error and
    nothing has started. ``replay``: the server may make its feeder wait (no acquisition to protect).
    """
    if getattr(args, "live", None) is None:
        return None
    from rig.live.config import LiveConfig, parse_live_address
    from rig.live.server import LiveServer

    host, port = parse_live_address(args.live)
    config = LiveConfig(host=host, port=port, image_width_px=args.live_width,
                        jpeg_quality=args.live_jpeg_quality, backlog_messages=args.live_backlog)  # fmt: skip
    server = LiveServer(config, block_when_full=replay).start()
    print(f"live: {server.url} (Foxglove: Open connection → Foxglove WebSocket)", file=sys.stderr, flush=True)
    return server


def layout_path() -> Path:
    """The shipped Foxglove layout (Layouts → Import from file…)."""
    return Path(__file__).resolve().parent.parent / "live" / "foxglove_layout.json"


def add_parser(subparsers: Any) -> None:
    """Add ``rig live`` (replay a session to Foxglove, or print the layout's path)."""
    p = subparsers.add_parser(
        "live", help="replay a recorded session to Foxglove live; --layout prints the shipped layout's path",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    p.add_argument("session", nargs="?", help="an .mcap session file to replay")
    p.add_argument(
        "--layout", action="store_true", help="print the path of the shipped Foxglove layout and exit"
    )
    p.add_argument(
        "--speed", type=float, default=1.0, help="replay speed, 1.0 = as recorded (default: %(default)s)"
    )
    p.add_argument("--loop", action="store_true", help="start over at the end until Ctrl-C")
    p.add_argument("--no-wait", action="store_true",
                   help="start playing at once instead of when the first viewer subscribes")  # fmt: skip
    add_live_arguments(p)
    p.set_defaults(func=cmd_live, live="8765")


def cmd_live(args: argparse.Namespace) -> int:
    from rig.errors import UserError

    if args.layout:
        print(layout_path())
        return 0
    if args.session is None:
        raise UserError("rig live: name a session file to replay (or --layout for the layout's path)")
    from rig.live.replay import replay_session

    path = Path(args.session)
    if not path.is_file():
        raise UserError(f"{path}: no such session file")
    if not args.speed > 0:
        raise UserError(f"--speed must be > 0, got {args.speed}")
    server = start_live(args, replay=True)
    try:
        if not args.no_wait:
            print("live: waiting for a viewer to subscribe (Ctrl-C stops)", file=sys.stderr, flush=True)
        report = replay_session(
            path, server, speed=args.speed, loop=args.loop, wait_for_viewer=not args.no_wait
        )
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    finally:
        server.close()
    print(report.to_text())
    return 0
