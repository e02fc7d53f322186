"""Rebuild a session file that was never closed (kill -9, power loss, disk full) from its intact chunks.

The recorder flushes a whole chunk at least once a second, so everything logged before the last
flush is on disk, CRC-checked. ``recover`` copies every intact record into a new, indexed file,
verifies it with the seeking reader, and labels it partial with the loss window: from the last
intact message to at most one flush interval after the file was last written.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from rig.errors import UserError

MARKER_SUFFIX = ".recording"
MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class RecoveryReport:
    """What ``rig recover`` saved."""

    source: Path
    output: Path
    messages: int
    per_topic: dict[str, int]
    last_intact_ns: int
    loss_window_ns: tuple[int, int]
    stopped_because: str

    def to_text(self) -> str:
        lo, hi = self.loss_window_ns
        return (f"recovered {self.messages} messages on {len(self.per_topic)} topics → {self.output}\n"
                f"  source ended: {self.stopped_because}\n"
                f"  loss window: messages logged after {lo} ns (UTC) up to at most {hi} ns "
                f"({(hi - lo) / 1e9:.2f} s) may be missing")


def is_closed(path: str | Path) -> bool:
    """True if the file ends with the MCAP footer magic (it was finished)."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size < 2 * len(MAGIC):
            return False
        with open(p, "rb") as f:
            f.seek(size - len(MAGIC))
            return f.read() == MAGIC
    except OSError:
        return False


def marker_path(path: str | Path) -> Path:
    """The ``<file>.recording`` marker a recorder keeps while a file is open."""
    p = Path(path)
    return p.with_name(p.name + MARKER_SUFFIX)


def find_unclosed(directory: str | Path) -> list[Path]:
    """Session files in ``directory`` left open by a previous run (marker present, or no footer)."""
    d = Path(directory)
    if not d.is_dir():
        return []
    found = set()
    for marker in d.glob(f"*.mcap{MARKER_SUFFIX}"):
        pid = _marker_pid(marker)
        if pid is not None and _alive(pid):
            continue  # still being written by a live process
        found.add(marker.with_name(marker.name[: -len(MARKER_SUFFIX)]))
    return sorted(p for p in found if p.exists())


def _marker_pid(marker: Path) -> int | None:
    try:
        return int(json.loads(marker.read_text()).get("pid"))
    except (OSError, ValueError, TypeError, AttributeError):
        return None


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def recover(source: str | Path, output: str | Path | None = None) -> RecoveryReport:
    """Copy every intact record of ``source`` into ``output`` (default ``<name>.recovered.mcap``)."""
    src = Path(source)
    if not src.exists():
        raise UserError(f"{src}: no such file")
    out = Path(output) if output is not None else src.with_name(src.stem + ".recovered.mcap")
    if out.resolve() == src.resolve():
        raise UserError(f"{out}: the output must differ from the source")
    with open(src, "rb") as f:
        head = f.read(len(MAGIC))
    if head != MAGIC:
        raise UserError(f"{src}: not an MCAP file (no magic bytes); nothing to recover")
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    metadata: list[Metadata] = []
    attachments: list[Attachment] = []
    stopped = "clean end of file"
    with open(src, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append(record)
                elif isinstance(record, Metadata):
                    metadata.append(record)
                elif isinstance(record, Attachment):
                    attachments.append(record)
        except (McapError, EOFError, ValueError, AssertionError, OSError) as exc:
            stopped = f"torn record after the last intact chunk ({type(exc).__name__})"
    if not messages and not metadata:
        raise UserError(f"{src}: no intact chunk found; nothing could be recovered")
    per_topic: dict[str, int] = {}
    for m in messages:
        topic = channels[m.channel_id].topic if m.channel_id in channels else "?"
        per_topic[topic] = per_topic.get(topic, 0) + 1
    last = max((m.log_time for m in messages), default=0)
    flush_s = 1.0
    for rec in metadata:
        if rec.name == "time_anchor":
            flush_s = float(rec.metadata.get("flush_interval_s", flush_s))
    loss_end = max(last, int(src.stat().st_mtime_ns + flush_s * 1e9))
    _write(out, schemas, channels, messages, metadata, attachments, {
        "partial": "true",
        "source": src.name,
        "stopped_because": stopped,
        "messages_recovered": str(len(messages)),
        "last_intact_log_ns": str(last),
        "loss_window_start_ns": str(last),
        "loss_window_end_ns": str(loss_end),
        "per_topic": json.dumps(per_topic, sort_keys=True),
    })
    _verify(out, len(messages))
    return RecoveryReport(source=src, output=out, messages=len(messages), per_topic=per_topic, last_intact_ns=last,
                          loss_window_ns=(last, loss_end), stopped_because=stopped)


def _write(out: Path, schemas: dict[int, Schema], channels: dict[int, Channel], messages: list[Message],
           metadata: list[Metadata], attachments: list[Attachment], recovery: dict[str, str]) -> None:
    with open(out, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="surgebench rig recover")
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in schemas.items()}
        channel_ids = {
            cid: writer.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), c.metadata)
            for cid, c in channels.items()
        }
        for m in messages:
            if m.channel_id in channel_ids:
                writer.add_message(channel_ids[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
        for rec in metadata:
            writer.add_metadata(rec.name, dict(rec.metadata))
        writer.add_metadata("recovery", recovery)
        for a in attachments:
            writer.add_attachment(a.log_time, a.create_time, a.name, a.media_type, a.data)
        writer.finish()


def _verify(out: Path, expected: int) -> None:
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    got = sum(summary.statistics.message_count for _ in [0]) if summary and summary.statistics else -1
    if got != expected:
        raise UserError(f"{out}: verification failed: wrote {expected} messages, index reports {got}")
