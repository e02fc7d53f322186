"""Replay a recorded session to the live server at its own pace (or faster, or looped).

Messages go out with their recorded CDR bytes and schemas, spaced by their log times divided by
``speed``; raw camera frames are sent like live ones, as downscaled JPEG on ``<topic>/compressed``.
Every channel is announced first and, unless told not to wait, playing starts when a viewer
subscribes, so it sees the session from its first message. A torn or damaged file plays up to its
last intact record and says so.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.errors import UserError
from rig.live.server import LiveServer
from rig.record.messages import is_depth_topic

__all__ = ["ReplayReport", "replay_session"]

IMAGE = "sensor_msgs/msg/Image"
#: after the first subscription, how long to wait for the viewer's other ones (a panel layout
#: subscribes to only some channels, so "all of them" may never come)
SUBSCRIBE_GRACE_S = 1.0


@dataclass(frozen=True, kw_only=True)
class ReplayReport:
    """What one replay sent."""

    messages: int
    loops: int
    session_s: float
    damaged: str = ""  # why the file stopped early; empty when it played to its end

    def to_text(self) -> str:
        tail = f"; stopped early: {self.damaged}" if self.damaged else ""
        return f"replayed {self.messages} messages ({self.loops} pass(es) of {self.session_s:.1f} s){tail}"


def _records(path: Path, problems: list[str]) -> Iterator[tuple[Any, Any, Any]]:
    """(schema, channel, message) in file order; a torn tail or a bad chunk ends it with a note."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    with open(path, "rb") as f:
        try:
            yield from NonSeekingReader(f, validate_crcs=True).iter_messages()
        except (McapError, ValueError, EOFError, OSError) as exc:
            problems.append(f"{type(exc).__name__}: {exc}")


def _advertise(path: Path, server: LiveServer) -> None:
    """Announce every channel the summary lists (a file without one is announced as it plays)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except (McapError, ValueError, EOFError, OSError):
        return
    if summary is None:
        return
    for channel in summary.channels.values():
        schema = summary.schemas.get(channel.schema_id)
        if schema is None or is_depth_topic(channel.topic):  # depth stays in the file, as live (600 kB a frame)
            continue
        if schema.name == IMAGE:
            server.advertise_image(f"{channel.topic}/compressed")
        else:
            server.advertise(channel.topic, schema.name, schema.data)


def replay_session(
    path: str | Path,
    server: LiveServer,
    *,
    speed: float = 1.0,
    loop: bool = False,
    wait_for_viewer: bool = True,
    stop: threading.Event | None = None,
) -> ReplayReport:
    """Send the session at ``path`` to ``server``; ``loop`` repeats it until ``stop`` is set."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such session file")
    if not speed > 0:
        raise UserError(f"--speed must be > 0, got {speed}")
    stop = stop or threading.Event()
    _advertise(path, server)
    if wait_for_viewer:
        while not server.wait_for_subscriber(0.2):
            if stop.is_set():
                return ReplayReport(messages=0, loops=0, session_s=0.0)
        settle = time.monotonic() + SUBSCRIBE_GRACE_S  # a viewer subscribes channel by channel
        while not server.watching_all() and time.monotonic() < settle and not stop.wait(0.01):
            pass
    sender = _Sender(server)
    sent = loops = 0
    first = last = None
    problems: list[str] = []
    while not stop.is_set():
        if loops:
            server.restart_view()
        t_wall0 = time.monotonic()
        t_log0: int | None = None
        for schema, channel, message in _records(path, problems):
            if stop.is_set():
                break
            t_log0 = message.log_time if t_log0 is None else t_log0
            first = message.log_time if first is None else min(first, message.log_time)
            last = message.log_time if last is None else max(last, message.log_time)
            wait = t_wall0 + (message.log_time - t_log0) / 1e9 / speed - time.monotonic()
            if wait > 0 and stop.wait(wait):
                break
            sent += sender.send(schema, channel, message)
        loops += 1
        if not loop or problems or t_log0 is None:
            break
    span = 0.0 if first is None or last is None else (last - first) / 1e9
    return ReplayReport(messages=sent, loops=loops, session_s=span, damaged="; ".join(problems))


class _Sender:
    """Hands one recorded message to the server: CDR bytes as they are, raw frames as images."""

    def __init__(self, server: LiveServer):
        self.server = server
        self._decoders: dict[int, Any] = {}

    def send(self, schema: Any, channel: Any, message: Any) -> int:
        if schema is None or is_depth_topic(channel.topic):
            return 0
        if schema.name != IMAGE:
            self.server.offer(channel.topic, schema.name, schema.data, message.data, message.log_time)
            return 1
        from mcap_ros2.decoder import DecoderFactory

        from surgemod.session import decode_image

        decoder = self._decoders.get(schema.id)
        if decoder is None:
            decoder = self._decoders[schema.id] = DecoderFactory().decoder_for("cdr", schema)
        msg = decoder(message.data)
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        self.server.offer_image(f"{channel.topic}/compressed", decode_image(msg, IMAGE), stamp_ns=stamp,
                                log_time=message.log_time, frame_id=msg.header.frame_id)  # fmt: skip
        return 1


