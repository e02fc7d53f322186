"""Rebuild a session file that was never closed (kill -9, power loss, disk full) from its intact chunks.

The recorder flushes a whole chunk at least once a second, so everything logged before the last
flush is on disk, CRC-checked. ``recover`` copies every intact record into a new, indexed file,
verifies it with the seeking reader, and labels it partial with the loss window: from the last
intact message to at most one flush interval after the file was last written.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from rig.errors import UserError
from rig.record.damage import DamagedRecord, FileScan
from rig.record.mcap_records import MAGIC
from rig.record.tolerant import scan

MARKER_SUFFIX = ".recording"


@dataclass(frozen=True)
class RecoveryReport:
    """What ``rig recover`` saved, and what it could not.

    :param loss_window_ns: (start, end) log times (UTC ns) between which messages may be missing.
    :param loss_bound: ``file`` when the file itself bounds that window, ``mtime`` when only the
        file's modification time (plus one flush interval) bounds its end.
    :param damaged: every torn or damaged record skipped, with its byte range, span and topics.
    :param missing_per_topic: messages the file's statistics announce that no intact chunk holds.
    """

    source: Path
    output: Path
    messages: int
    per_topic: dict[str, int]
    last_intact_ns: int
    loss_window_ns: tuple[int, int]
    stopped_because: str
    damaged: tuple[DamagedRecord, ...] = ()
    loss_bound: str = "file"
    missing_per_topic: dict[str, int] = field(default_factory=dict)
    lost_records: int = 0

    def to_text(self) -> str:
        lo, hi = self.loss_window_ns
        lines = [f"recovered {self.messages} messages on {len(self.per_topic)} topics → {self.output}",
                 f"  source ended: {self.stopped_because}"]
        lines += [f"  damaged: {d.describe()}" for d in self.damaged]
        if self.missing_per_topic:
            lines.append("  the file's statistics count messages no intact chunk holds: "
                         + ", ".join(f"{t} {n}" for t, n in sorted(self.missing_per_topic.items())))
        if self.lost_records == 0 and lo == hi:
            lines.append("  nothing lost: every recorded message was intact")
        else:
            bound = ("bounded by what the file holds" if self.loss_bound == "file"
                     else "the file's mtime is the only bound of its end")
            lines.append(f"  loss window: messages logged between {lo} ns and {hi} ns (UTC) "
                         f"({(hi - lo) / 1e9:.2f} s) may be missing; {bound}")
        return "\n".join(lines)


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
    """Copy every intact record of ``source`` into ``output`` (default ``<name>.recovered.mcap``).

    Reads through the tolerant path (:func:`rig.record.tolerant.scan`): a torn or damaged record
    never stops it; each one is reported. Raises :class:`UserError` only for a missing path, a file
    that is not MCAP, or one with nothing intact in it.
    """
    src = Path(source)
    if not src.exists():
        raise UserError(f"{src}: no such file")
    out = Path(output) if output is not None else src.with_name(src.stem + ".recovered.mcap")
    if out.resolve() == src.resolve():
        raise UserError(f"{out}: the output must differ from the source")
    messages: list[Message] = []
    found = scan(src, on_message=lambda m, _: messages.append(m))
    if not messages and not found.metadata:
        what = "; ".join(d.describe() for d in found.damaged[:2]) or "no records after the header"
        raise UserError(f"{src}: nothing intact to recover ({what})")
    channels = dict(found.channels)
    for cid in {m.channel_id for m in messages} - channels.keys():  # its definition was in a lost record
        channels[cid] = Channel(id=cid, topic=f"/unknown/channel_{cid}", message_encoding="", schema_id=0,
                                metadata={"recovered": "channel definition lost"})
    per_topic: dict[str, int] = {}
    for m in messages:
        topic = channels[m.channel_id].topic
        per_topic[topic] = per_topic.get(topic, 0) + 1
    last = found.last_intact_ns
    lo, hi, bound = _loss_window(src, found, last)
    stopped = _how_it_ended(found)
    lost = [d for d in found.damaged if d.loses_messages]
    _write(out, found.schemas, channels, messages, list(found.metadata), list(found.attachments), {
        "partial": "true",
        "source": src.name,
        "stopped_because": stopped,
        "messages_recovered": str(len(messages)),
        "last_intact_log_ns": str(last),
        "loss_window_start_ns": str(lo),
        "loss_window_end_ns": str(hi),
        "loss_window_bound": bound,
        "per_topic": json.dumps(per_topic, sort_keys=True),
        "damaged": json.dumps([d.to_json() for d in found.damaged]),
        "missing_per_topic": json.dumps(found.missing_per_topic(), sort_keys=True),
    })
    _verify(out, len(messages))
    return RecoveryReport(source=src, output=out, messages=len(messages), per_topic=per_topic, last_intact_ns=last,
                          loss_window_ns=(lo, hi), stopped_because=stopped, damaged=found.damaged,
                          loss_bound=bound, missing_per_topic=found.missing_per_topic(), lost_records=len(lost))


def _how_it_ended(found: FileScan) -> str:
    if found.closed:
        return "closed cleanly (footer intact)"
    torn = [d for d in found.damaged if d.torn]
    if torn:
        return f"torn {torn[-1].what} at bytes {torn[-1].start_byte}–{torn[-1].end_byte} (the file ends inside it)"
    return f"never closed: the file ends after a whole record, at byte {found.size_bytes}"


def _loss_window(src: Path, found: FileScan, last: int) -> tuple[int, int, str]:
    """(start, end, bound) of the log times (UTC ns) whose messages may be missing.

    A closed file is bounded by what it holds: the damaged records' own spans (from the summary,
    their message indexes or their headers) or else the intact chunks around them. An unclosed
    file may have lost anything logged after its last intact message, up to when it was last
    written: there only the file's mtime (plus one flush interval) bounds the end.
    """
    lost = [d for d in found.damaged if d.loses_messages]
    if found.closed:
        if not lost:
            return last, last, "file"
        first = min((s.first_ns for s in found.stats.values()), default=last)
        lo = min(d.start_ns if d.start_ns is not None else first for d in lost)
        hi = max(d.end_ns if d.end_ns is not None else last for d in lost)
        return lo, max(lo, hi), "file"
    flush_s = 1.0
    for rec in found.metadata:
        if rec.name == "time_anchor":
            try:
                flush_s = float(rec.metadata.get("flush_interval_s", flush_s))
            except ValueError:
                pass
    return last, max(last, int(src.stat().st_mtime_ns + flush_s * 1e9)), "mtime"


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
