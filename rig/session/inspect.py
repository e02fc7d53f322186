"""Summarise a session file: topics, types, message counts, rates, duration, metadata, and damage.

Reads through the tolerant path (:func:`rig.record.tolerant.scan`), so a torn or damaged file is
summarised from its intact records and every skipped record is named. Chunk CRCs are checked by
default; ``fast=True`` skips that check (a damaged chunk that still decompresses then goes unseen).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.errors import UserError
from rig.record.damage import DamagedRecord
from rig.record.tolerant import scan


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
    """What ``rig inspect`` reports.

    :param partial: the file was never closed (no intact footer).
    :param damaged: each torn or damaged record skipped (byte range, time span, topics, cause).
    :param crcs_checked: chunk CRCs were verified (not with ``--fast``).
    """

    path: Path
    size_bytes: int
    start_ns: int
    end_ns: int
    topics: list[TopicSummary]
    metadata: dict[str, dict[str, str]]
    attachments: list[str]
    partial: bool = False
    damaged: tuple[DamagedRecord, ...] = field(default=())
    crcs_checked: bool = True

    @property
    def duration_s(self) -> float:
        return max(0, self.end_ns - self.start_ns) / 1e9

    @property
    def loses_messages(self) -> bool:
        """Some recorded messages could not be read (a damaged or torn data record)."""
        return any(d.loses_messages for d in self.damaged)

    @property
    def damaged_or_torn(self) -> bool:
        """Never closed, or some recorded messages could not be read: ``rig inspect`` exits 4."""
        return self.partial or self.loses_messages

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
            "crcs_checked": self.crcs_checked,
            "damaged": [d.to_json() for d in self.damaged],
        }

    def to_text(self) -> str:
        lines = [f"{self.path}  {self.size_bytes / 1e6:.1f} MB  duration {self.duration_s:.2f} s"]
        if self.partial:
            lines.append(f"  UNCLOSED FILE: showing its intact chunks; rebuild it with `rig recover {self.path}`")
        lines += [f"  damaged: {d.describe()}" for d in self.damaged]
        width = max([len(t.topic) for t in self.topics] + [5])
        lines.append(f"  {'topic':<{width}}  {'messages':>8}  {'rate Hz':>8}  type")
        for t in self.topics:
            lines.append(f"  {t.topic:<{width}}  {t.count:>8}  {t.rate_hz:>8.1f}  {t.schema}")
        if self.attachments:
            lines.append("  attachments: " + ", ".join(self.attachments))
        if self.metadata:
            lines.append("  metadata: " + ", ".join(sorted(self.metadata)))
        return "\n".join(lines)


def inspect_session(path: str | Path, *, fast: bool = False) -> SessionInfo:
    """Summarise ``path``; a missing file, a non-MCAP file or one with nothing intact raises :class:`UserError`."""
    p = Path(path)
    found = scan(p, check_crcs=not fast)
    if found.header is None and not found.channels and not found.stats and not found.metadata:
        why = found.damaged[0].describe() if found.damaged else "no records after the magic"
        raise UserError(f"{p}: not a readable MCAP file (nothing intact: {why}); if a recording was "
                        f"interrupted, try `rig recover {p}`")
    cids = sorted(set(found.channels) | set(found.stats), key=found.topic)
    topics = []
    for cid in cids:
        schema = found.schema_of(cid)
        st = found.stats.get(cid)
        topics.append(TopicSummary(topic=found.topic(cid), schema=schema.name if schema is not None else "?",
                                   count=st.count if st else 0, first_ns=st.first_ns if st else 0,
                                   last_ns=st.last_ns if st else 0))
    firsts = [s.first_ns for s in found.stats.values()]
    return SessionInfo(path=p, size_bytes=found.size_bytes, start_ns=min(firsts, default=0),
                       end_ns=found.last_intact_ns, topics=topics,
                       metadata={m.name: dict(m.metadata) for m in found.metadata},
                       attachments=[a.name for a in found.attachments], partial=not found.closed,
                       damaged=found.damaged, crcs_checked=found.crcs_checked)
