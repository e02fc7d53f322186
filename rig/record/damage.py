"""What the tolerant reader found in a session file: the intact parts and each damaged or torn record.

See :mod:`rig.record.tolerant` for how a file is walked. These are plain frozen dataclasses so
``rig recover``, ``rig inspect``, ``rig doctor`` and the estimator report damage the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from mcap.records import Attachment, Channel, Header, Metadata, Schema

from rig.errors import UserError

__all__ = [
    "DAMAGED_EXIT_CODE",
    "ChannelStats",
    "ChunkInfo",
    "DamagedRecord",
    "FileScan",
    "NotMcapError",
]

#: exit code of ``rig`` and ``surgemod`` commands that met a file with messages they could not read
DAMAGED_EXIT_CODE = 4
#: records whose loss loses recorded data (everything else is an index, rebuilt from the data)
HOLDS_DATA = frozenset({"chunk", "message", "metadata", "attachment", "schema", "channel", "record"})


def _utc(t_ns: int) -> str:
    """A UTC-timeline time in ns as ISO 8601 to the millisecond, for people reading a damage line."""
    return (
        datetime.fromtimestamp(t_ns / 1e9, tz=UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")
    )


class NotMcapError(UserError, ValueError):
    """A file that is not an MCAP file at all (no magic, no header): a user error, not damage."""

    def __init__(self, path: Path, why: str) -> None:
        self.path, self.why = path, why
        super().__init__(f"{path}: not an MCAP file ({why})")


@dataclass(frozen=True, kw_only=True)
class DamagedRecord:
    """One stretch of a session file that could not be read, and what the file says it held.

    :param start_byte: offset of its first byte; ``end_byte`` is one past its last.
    :param what: ``chunk``, ``message index``, ``summary``, ``footer``, ``magic``, ``record`` (unknown)...
    :param cause: why it was skipped (``chunk CRC mismatch``, ``file ends inside it``, the library's error).
    :param torn: the file ends inside it (a crash), rather than bytes being damaged.
    :param start_ns: log time of its first message (UTC ns), where known; likewise ``end_ns``.
    :param span_from: where the span comes from (``summary``, ``message index``, ``chunk header``,
        ``neighbours`` when only the intact chunks around it bound it), empty when unknown.
    :param topics: topics it held, where known. :param messages: messages it held, where known.
    """

    start_byte: int
    end_byte: int
    what: str
    cause: str
    torn: bool = False
    start_ns: int | None = None
    end_ns: int | None = None
    span_from: str = ""
    topics: tuple[str, ...] = ()
    messages: int | None = None

    @property
    def loses_messages(self) -> bool:
        """True when recorded data was in it; an index, summary or footer is rebuilt from the data."""
        return self.what in HOLDS_DATA

    def describe(self) -> str:
        """One line: what, where, when, which topics, why."""
        parts = [f"{'torn ' if self.torn else ''}{self.what} at bytes {self.start_byte}–{self.end_byte}"]
        if self.start_ns is not None and self.end_ns is not None:
            bound = "between" if self.span_from == "neighbours" else "log time"
            parts.append(
                f"{bound} {self.start_ns}–{self.end_ns} ns (from {_utc(self.start_ns)}, "
                f"{(self.end_ns - self.start_ns) / 1e9:.3f} s)"
            )
        elif self.start_ns is not None:
            parts.append(f"from log time {self.start_ns} ns ({_utc(self.start_ns)})")
        held = f"{self.messages} messages" if self.messages is not None else ""
        if self.topics:
            held = f"{held} on {', '.join(self.topics)}".strip()
        if held:
            parts.append(held)
        if not self.loses_messages:
            parts.append("no messages lost")
        return ", ".join(parts) + f" ({self.cause})"

    def to_json(self) -> dict[str, object]:
        return {
            "start_byte": self.start_byte,
            "end_byte": self.end_byte,
            "what": self.what,
            "cause": self.cause,
            "torn": self.torn,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "span_from": self.span_from,
            "topics": list(self.topics),
            "messages": self.messages,
            "loses_messages": self.loses_messages,
        }


@dataclass(frozen=True, kw_only=True)
class ChunkInfo:
    """An intact chunk: where it is, its log time span and its message count per channel id."""

    offset: int
    length: int
    start_ns: int
    end_ns: int
    counts: dict[int, int]


@dataclass(frozen=True, kw_only=True)
class ChannelStats:
    """Intact messages of one channel: how many, first and last log time (UTC ns)."""

    count: int
    first_ns: int
    last_ns: int


@dataclass(frozen=True, kw_only=True)
class FileScan:
    """What :func:`scan` found in one file.

    :param closed: the footer and the closing magic are intact (the recorder finished the file).
    :param summary_ok: the summary section is intact (its CRC in the footer checks).
    :param crcs_checked: chunk CRCs were verified (False with ``check_crcs=False``).
    :param expected: message count per channel id from the file's statistics, when the summary is intact.
    """

    path: Path
    size_bytes: int
    closed: bool
    summary_ok: bool
    crcs_checked: bool
    header: Header | None
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    chunks: tuple[ChunkInfo, ...]
    stats: dict[int, ChannelStats]
    metadata: tuple[Metadata, ...]
    attachments: tuple[Attachment, ...]
    damaged: tuple[DamagedRecord, ...]
    expected: dict[int, int] | None = None

    @property
    def message_count(self) -> int:
        return sum(s.count for s in self.stats.values())

    @property
    def loses_messages(self) -> bool:
        """True when some recorded data could not be read (see :attr:`damaged`)."""
        return any(d.loses_messages for d in self.damaged)

    @property
    def last_intact_ns(self) -> int:
        return max((s.last_ns for s in self.stats.values()), default=0)

    def topic(self, channel_id: int) -> str:
        ch = self.channels.get(channel_id)
        return ch.topic if ch is not None else f"?channel {channel_id}"

    def schema_of(self, channel_id: int) -> Schema | None:
        ch = self.channels.get(channel_id)
        return self.schemas.get(ch.schema_id) if ch is not None else None

    def missing_per_topic(self) -> dict[str, int]:
        """Messages the statistics record announces but no intact chunk holds (closed files only)."""
        if self.expected is None:
            return {}
        out = {}
        for cid, n in self.expected.items():
            got = self.stats[cid].count if cid in self.stats else 0
            if n > got:
                out[self.topic(cid)] = n - got
        return out
