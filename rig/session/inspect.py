"""Summarise a session file: topics, types, message counts, rates, duration, metadata."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader

from rig.errors import UserError
from rig.record.recover import is_closed


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a session file."""

    topic: str
    schema: str
    count: int
    first_ns: int
    last_ns: int

    @property
    def rate_hz(self) -> float:
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


@dataclass(frozen=True)
class SessionInfo:
    """What ``rig inspect`` reports."""

    path: Path
    size_bytes: int
    start_ns: int
    end_ns: int
    topics: list[TopicSummary]
    metadata: dict[str, dict[str, str]]
    attachments: list[str]
    partial: bool = False

    @property
    def duration_s(self) -> float:
        return max(0, self.end_ns - self.start_ns) / 1e9

    def to_json(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "size_bytes": self.size_bytes,
            "duration_s": round(self.duration_s, 6),
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "topics": [
                {"topic": t.topic, "schema": t.schema, "count": t.count, "rate_hz": round(t.rate_hz, 3)}
                for t in self.topics
            ],
            "metadata": self.metadata,
            "attachments": self.attachments,
            "partial": self.partial,
        }

    def to_text(self) -> str:
        lines = [f"{self.path}  {self.size_bytes / 1e6:.1f} MB  duration {self.duration_s:.2f} s"]
        if self.partial:
            lines.append(f"  UNCLOSED FILE: showing its intact chunks; rebuild it with `rig recover {self.path}`")
        width = max([len(t.topic) for t in self.topics] + [5])
        lines.append(f"  {'topic':<{width}}  {'messages':>8}  {'rate Hz':>8}  type")
        for t in self.topics:
            lines.append(f"  {t.topic:<{width}}  {t.count:>8}  {t.rate_hz:>8.1f}  {t.schema}")
        if self.attachments:
            lines.append("  attachments: " + ", ".join(self.attachments))
        if self.metadata:
            lines.append("  metadata: " + ", ".join(sorted(self.metadata)))
        return "\n".join(lines)


def inspect_session(path: str | Path) -> SessionInfo:
    """Read ``path`` and summarise it; a missing or corrupt file raises :class:`UserError`."""
    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: no such file")
    if p.is_dir():
        raise UserError(f"{p}: is a directory, expected an .mcap file")
    try:
        if not is_closed(p):
            return _read_unclosed(p)
        with open(p, "rb") as f:
            return _read(p, f)
    except (McapError, struct.error, ValueError, EOFError, OSError, KeyError, AssertionError) as exc:
        raise UserError(f"{p}: not a readable MCAP file ({_reason(exc)}); if a recording was "
                        f"interrupted, try `rig recover {p}`") from None


def _read(p: Path, f: Any) -> SessionInfo:
    reader = make_reader(f)
    summary = reader.get_summary()
    counts: dict[int, int] = {}
    first: dict[int, int] = {}
    last: dict[int, int] = {}
    channels: dict[int, Any] = {}
    schemas: dict[int, Any] = {}
    for schema, channel, message in reader.iter_messages(log_time_order=False):
        cid = channel.id
        channels[cid] = channel
        if schema is not None:
            schemas[cid] = schema
        counts[cid] = counts.get(cid, 0) + 1
        t = message.log_time
        first[cid] = min(first.get(cid, t), t)
        last[cid] = max(last.get(cid, t), t)
    if summary is not None:
        for cid, channel in summary.channels.items():
            channels.setdefault(cid, channel)
            if channel.schema_id in summary.schemas:
                schemas.setdefault(cid, summary.schemas[channel.schema_id])
    topics = [
        TopicSummary(topic=ch.topic, schema=schemas[cid].name if cid in schemas else "?",
                     count=counts.get(cid, 0), first_ns=first.get(cid, 0), last_ns=last.get(cid, 0))
        for cid, ch in sorted(channels.items(), key=lambda kv: kv[1].topic)
    ]
    metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    attachments = [a.name for a in reader.iter_attachments()]
    start = min(first.values()) if first else 0
    end = max(last.values()) if last else 0
    return SessionInfo(path=p, size_bytes=p.stat().st_size, start_ns=start, end_ns=end, topics=topics,
                       metadata=metadata, attachments=attachments)


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _read_unclosed(p: Path) -> SessionInfo:
    """Summarise the intact records of a file that was never finished."""
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, str] = {}
    channels: dict[int, Channel] = {}
    counts: dict[int, int] = {}
    first: dict[int, int] = {}
    last: dict[int, int] = {}
    metadata: dict[str, dict[str, str]] = {}
    with open(p, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Message):
                    cid, t = record.channel_id, record.log_time
                    counts[cid] = counts.get(cid, 0) + 1
                    first[cid] = min(first.get(cid, t), t)
                    last[cid] = max(last.get(cid, t), t)
        except (McapError, struct.error, ValueError, EOFError, AssertionError):
            pass  # the torn tail of a crashed recording
    if not channels and not metadata:
        raise UserError(f"{p}: not a readable MCAP file (no intact records)")
    topics = [TopicSummary(topic=ch.topic, schema=schemas.get(ch.schema_id, "?"), count=counts.get(cid, 0),
                           first_ns=first.get(cid, 0), last_ns=last.get(cid, 0))
              for cid, ch in sorted(channels.items(), key=lambda kv: kv[1].topic)]
    return SessionInfo(path=p, size_bytes=p.stat().st_size, start_ns=min(first.values(), default=0),
                       end_ns=max(last.values(), default=0), topics=topics, metadata=metadata, attachments=[],
                       partial=True)
