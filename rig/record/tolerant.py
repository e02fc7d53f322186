"""The one tolerant reading path for session files that may be torn (a crash) or damaged (a bad copy).

A power cut can tear a file at any byte and a bad disk can flip bytes anywhere, so every reader of
a session (``rig recover``, ``rig inspect``, ``rig doctor``, :class:`rig.session.SessionReader`, the
estimator's loader) goes through :func:`scan`. It walks the MCAP records one by one, lets the mcap
library parse each record and decompress and CRC-check each chunk, and treats *any* exception inside
one record as damage of that record only. It then resynchronises at the next valid record: at the
next offset the summary indexes name when the footer and summary are intact (their CRC checks), or
else at the next offset where a record header, its body and the record after it all parse. What it
skipped comes back as :class:`DamagedRecord` entries with byte ranges and, where the file says,
time spans, topics and message counts.

Example (a file cut inside its summary loses no message)::

    >>> import io, tempfile
    >>> from mcap.writer import Writer
    >>> buf = io.BytesIO(); w = Writer(buf); w.start()
    >>> cid = w.register_channel("/t", "json", w.register_schema("s", "jsonschema", b"{}"))
    >>> for i in range(3): w.add_message(cid, i, b"{}", i)
    >>> w.finish()
    >>> with tempfile.NamedTemporaryFile(suffix=".mcap") as f:
    ...     _ = f.write(buf.getvalue()[:-40]); f.flush()
    ...     s = scan(f.name)
    >>> s.message_count, s.closed, [d.what for d in s.damaged], s.loses_messages
    (3, False, ['summary'], False)
"""

from __future__ import annotations

import io
import mmap
import re
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    Schema,
)

from rig.errors import UserError
from rig.record.damage import ChannelStats, ChunkInfo, DamagedRecord, FileScan, NotMcapError
from rig.record.mcap_records import HEAD, MAGIC, BadRecord, chunk_records, parse_record, trusted_summary

__all__ = ["OnMessage", "iter_messages", "scan"]

#: callback of :func:`scan` for each intact message
OnMessage = Callable[[Message, Channel | None], None]
_HOUR_NS = 3600 * 10**9
#: records that live inside chunks in our files, so inside the data section they are no resync point
_IN_CHUNK = {Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE}
#: a plausible record header: an opcode 0x01-0x0f and a length below 2**40
_CANDIDATE = re.compile(rb"(?=[\x01-\x0f][\x00-\xff]{5}\x00\x00\x00)", re.DOTALL)


def scan(path: str | Path, *, check_crcs: bool = True, on_message: OnMessage | None = None) -> FileScan:
    """Walk every record of ``path``; never raises on torn or damaged content.

    :param check_crcs: verify each chunk's CRC (``False``: still decompress and split, skip the CRC).
    :param on_message: called with (message, its channel or None) for every intact message, in file
        order, so one pass both checks the file and reads it.

    Raises :class:`NotMcapError` for a file that is no MCAP file at all, and ``UserError`` for a
    missing path or a directory.
    """
    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: no such file")
    if p.is_dir():
        raise UserError(f"{p}: is a directory, expected an .mcap file")
    with open(p, "rb") as f:
        size = f.seek(0, io.SEEK_END)
        if size == 0:
            raise NotMcapError(p, "the file is empty")
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            return _Walk(p, buf, check_crcs, on_message).run()


def iter_messages(
    path: str | Path,
    found: FileScan,
    *,
    topics: list[str] | None = None,
    starting_at: int | None = None,
    ending_before: int | None = None,
) -> Iterator[tuple[Schema | None, Channel | None, Message]]:
    """(schema, channel, message) of every intact message, in file order, read again chunk by chunk.

    Only the chunks :func:`scan` found intact are read; those outside the time range or without a
    wanted topic are not even decompressed. A message whose channel definition was lost comes with
    ``channel`` None (and is skipped when ``topics`` is given). Messages outside chunks (files
    written unchunked, never by the recorder) reach only :func:`scan`'s ``on_message``.
    """
    wanted = None if topics is None else {cid for cid, ch in found.channels.items() if ch.topic in topics}
    with open(path, "rb") as f:
        for info in found.chunks:
            if starting_at is not None and info.end_ns < starting_at:
                continue
            if ending_before is not None and info.start_ns >= ending_before:
                continue
            if wanted is not None and not wanted & info.counts.keys():
                continue
            f.seek(info.offset + 9)
            chunk = Chunk.read(ReadDataStream(io.BytesIO(f.read(info.length - 9))))
            for record in chunk_records(chunk, check_crc=False):
                if not isinstance(record, Message):
                    continue
                if wanted is not None and record.channel_id not in wanted:
                    continue
                if starting_at is not None and record.log_time < starting_at:
                    continue
                if ending_before is not None and record.log_time >= ending_before:
                    continue
                cid = record.channel_id
                yield found.schema_of(cid), found.channels.get(cid), record


@dataclass
class _Open:
    """The damaged chunk (or region) the message indexes that follow it describe."""

    damage: DamagedRecord
    index_channels: set[int] = field(default_factory=set)
    index_times: list[int] = field(default_factory=list)


class _Walk:
    """One pass over the records of a mapped file (see :func:`scan`)."""

    def __init__(self, path: Path, buf: mmap.mmap, check_crcs: bool, on_message: OnMessage | None) -> None:
        self.path, self.buf, self.size, self.check = path, buf, len(buf), check_crcs
        self.on_message = on_message
        self.header: Header | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.chunks: list[ChunkInfo] = []
        self.stats: dict[int, list[int]] = {}
        self.metadata: list[Metadata] = []
        self.attachments: list[Attachment] = []
        self.damaged: list[DamagedRecord] = []
        self.open: _Open | None = None
        self.in_summary = False
        self.closed = False
        self.summary: dict[int, ChunkIndex] = {}
        self.known: list[int] = []
        self.expected: dict[int, int] | None = None
        self.summary_start: int | None = None
        self.prev: int | None = None

    # ----------------------------------------------------------------------------- the walk
    def run(self) -> FileScan:
        pos = self._magic()
        self._read_summary()
        while pos < self.size:
            try:
                opcode, record, end = self._record(pos)
            except BadRecord as bad:
                nxt = self._next_after(pos, bad)
                torn = nxt is None and bad.torn
                what = self._what(pos, bad)
                self.prev = Opcode.CHUNK if what == "chunk" else None
                self._damage(
                    pos,
                    nxt if nxt is not None else self.size,
                    what,
                    "file ends inside it" if torn else bad.cause,
                    torn=torn,
                )
                if nxt is None:
                    break
                pos = nxt
                continue
            if opcode == Opcode.FOOTER:
                self._footer(pos, end)
                break
            self._take(opcode, record, pos, end)
            self.prev = opcode
            pos = end
        self._close_open()
        return FileScan(
            path=self.path,
            size_bytes=self.size,
            closed=self.closed,
            summary_ok=bool(self.known),
            crcs_checked=self.check,
            header=self.header,
            schemas=self.schemas,
            channels=self.channels,
            chunks=tuple(self.chunks),
            stats={
                c: ChannelStats(count=v[0], first_ns=v[1], last_ns=v[2])
                for c, v in sorted(self.stats.items())
            },
            metadata=tuple(self.metadata),
            attachments=tuple(self.attachments),
            damaged=tuple(self._spans(d) for d in self.damaged),
            expected=self.expected,
        )

    def _magic(self) -> int:
        head = bytes(self.buf[:8])
        if head == MAGIC:
            return 8
        if MAGIC.startswith(head):
            self._damage(0, self.size, "magic", "file ends inside the MCAP magic", torn=True)
            return self.size
        try:
            opcode, _, _ = self._record(8)
        except BadRecord:
            opcode = None
        if opcode != Opcode.HEADER:
            raise NotMcapError(self.path, "no magic bytes")
        self._damage(0, 8, "magic", "the MCAP magic bytes are damaged")
        return 8

    def _record(self, pos: int) -> tuple[int, McapRecord | list[McapRecord], int]:
        """Parse the record at ``pos``: (opcode, record or a chunk's records, end offset), or raise BadRecord."""
        r = parse_record(self.buf, pos, check_crc=self.check)
        return r.opcode, r.record, r.end

    def _take(self, opcode: int, record: McapRecord | list[McapRecord], pos: int, end: int) -> None:
        if opcode == Opcode.MESSAGE_INDEX and self.open is not None:
            assert isinstance(record, MessageIndex)
            self.open.index_channels.add(record.channel_id)
            self.open.index_times.extend(t for t, _ in record.records)
            return
        if opcode != Opcode.MESSAGE_INDEX:
            self._close_open()
        if opcode == Opcode.CHUNK:
            assert isinstance(record, list)
            self._chunk(record, pos, end)
        elif isinstance(record, Header):
            self.header = record
        elif isinstance(record, Schema):
            self.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            self.channels.setdefault(record.id, record)
        elif isinstance(record, Message):
            self._count(record)
        elif isinstance(record, Metadata):
            self.metadata.append(record)
        elif isinstance(record, Attachment):
            self.attachments.append(record)
        elif isinstance(record, DataEnd):
            self.in_summary = True
            self._data_crc(record, pos)

    def _chunk(self, records: list[McapRecord], pos: int, end: int) -> None:
        counts: dict[int, int] = {}
        times = []
        for r in records:
            if isinstance(r, Schema):
                self.schemas.setdefault(r.id, r)
            elif isinstance(r, Channel):
                self.channels.setdefault(r.id, r)
            elif isinstance(r, Message):
                counts[r.channel_id] = counts.get(r.channel_id, 0) + 1
                times.append(r.log_time)
                self._count(r)
        self.chunks.append(
            ChunkInfo(
                offset=pos,
                length=end - pos,
                start_ns=min(times, default=0),
                end_ns=max(times, default=0),
                counts=counts,
            )
        )

    def _count(self, m: Message) -> None:
        if self.on_message is not None:
            self.on_message(m, self.channels.get(m.channel_id))
        s = self.stats.get(m.channel_id)
        if s is None:
            self.stats[m.channel_id] = [1, m.log_time, m.log_time]
        else:
            s[0] += 1
            s[1] = min(s[1], m.log_time)
            s[2] = max(s[2], m.log_time)

    def _data_crc(self, record: DataEnd, pos: int) -> None:
        """Message indexes and metadata carry no CRC of their own; the data section's CRC covers them."""
        if not self.check or record.data_section_crc == 0 or self.damaged or self.open is not None:
            return
        if zlib.crc32(self.buf[:pos]) != record.data_section_crc:
            self._damage(
                8,
                pos,
                "data section",
                "data section CRC mismatch: a message index or metadata "
                "record (they have no CRC of their own) is damaged; every chunk checked",
            )

    def _footer(self, pos: int, end: int) -> None:
        tail = bytes(self.buf[end : end + 8])
        if tail == MAGIC:
            self.closed = True
        elif MAGIC.startswith(tail):
            self._damage(end, self.size, "footer", "file ends inside the closing magic", torn=True)
        else:
            self._damage(end, self.size, "footer", "the closing magic bytes are damaged")

    # ----------------------------------------------------------------------------- damage
    def _damage(self, start: int, end: int, what: str, cause: str, *, torn: bool = False) -> None:
        self._close_open()
        d = DamagedRecord(start_byte=start, end_byte=end, what=what, cause=cause, torn=torn)
        if what in ("chunk", "record"):
            self.open = _Open(d)
        else:
            self.damaged.append(d)

    def _close_open(self) -> None:
        if self.open is None:
            return
        o, self.open = self.open, None
        d = o.damage
        if o.index_times:
            d = replace(
                d,
                start_ns=min(o.index_times),
                end_ns=max(o.index_times),
                span_from="message index",
                messages=len(o.index_times),
                topics=tuple(sorted(self._topic(c) for c in o.index_channels)),
                what="chunk",
            )
        self.damaged.append(d)

    def _what(self, pos: int, bad: BadRecord) -> str:
        """Name a damaged stretch: its record kind when the header reads and fits where it lies, else by place."""
        if bad.opcode == Opcode.FOOTER:
            return "footer"
        if self.in_summary or (self.summary_start is not None and pos >= self.summary_start):
            return "summary"
        if bad.opcode is None or bad.what == "summary":
            return "record"  # a summary-only opcode inside the data section is a damaged data record
        if bad.what == "message index" and self.prev not in (Opcode.CHUNK, Opcode.MESSAGE_INDEX):
            return "record"
        return bad.what

    def _topic(self, cid: int) -> str:
        ch = self.channels.get(cid)
        return ch.topic if ch is not None else f"?channel {cid}"

    def _spans(self, d: DamagedRecord) -> DamagedRecord:
        """Fill in what the summary (or the chunk header, or the neighbouring chunks) says a stretch held."""
        if d.what == "data section":
            return d
        inside = [ci for off, ci in self.summary.items() if d.start_byte <= off < d.end_byte]
        if inside:
            cids = {c for ci in inside for c in ci.message_index_offsets}
            return replace(
                d,
                what="chunk" if d.what in ("record", "message index") else d.what,
                start_ns=min(ci.message_start_time for ci in inside),
                end_ns=max(ci.message_end_time for ci in inside),
                span_from="summary",
                topics=tuple(sorted({self._topic(c) for c in cids} | set(d.topics))),
            )
        if not d.loses_messages or d.start_ns is not None:
            return d
        if d.what == "chunk" and d.start_byte + 25 <= self.size:
            t0, t1 = struct.unpack_from("<QQ", self.buf, d.start_byte + 9)
            first = min((c.start_ns for c in self.chunks), default=t0)
            last = max((c.end_ns for c in self.chunks), default=t1)
            if first - _HOUR_NS <= t0 <= t1 <= last + 24 * _HOUR_NS:
                return replace(d, start_ns=t0, end_ns=t1, span_from="chunk header")
        before = [c.end_ns for c in self.chunks if c.offset < d.start_byte]
        after = [c.start_ns for c in self.chunks if c.offset >= d.end_byte]
        return replace(
            d,
            start_ns=max(before, default=None),
            end_ns=min(after, default=None),
            span_from="neighbours" if before or after else "",
        )

    # ----------------------------------------------------------------------------- resync
    def _read_summary(self) -> None:
        """Trust the summary only if the footer's CRC over it checks; then its offsets guide the walk."""
        found = trusted_summary(self.buf, check_crc=self.check)
        if found is None:
            return
        self.summary, self.known, self.expected = found.chunk_indexes, found.known_offsets, found.expected
        self.summary_start = found.start
        for ch in found.channels:
            self.channels.setdefault(ch.id, ch)
        for sc in found.schemas:
            self.schemas.setdefault(sc.id, sc)

    def _next_after(self, pos: int, bad: BadRecord) -> int | None:
        """Where to read on after the unreadable record at ``pos``, or None (nothing readable follows)."""
        if self.known:
            return next((k for k in self.known if k > pos), None)
        if bad.end is not None and bad.end < self.size and self._plausible(bad.end):
            return bad.end  # its length was intact, only its body is damaged
        return self._resync(pos + 1)

    def _resync(self, pos: int) -> int | None:
        """The first offset at or after ``pos`` where a record and the one after it read, or None."""
        for m in _CANDIDATE.finditer(self.buf, pos):
            c = m.start()
            opcode, length = HEAD.unpack_from(self.buf, c)
            if c + 9 + length > self.size or opcode == Opcode.HEADER:
                continue
            if opcode in _IN_CHUNK and not self.in_summary:
                continue
            if self._plausible(c):
                return c
        return None

    def _plausible(self, c: int) -> bool:
        """A record parses exactly at ``c`` and so does the one after it (or the file ends there)."""
        try:
            opcode, record, end = self._record(c)
        except BadRecord:
            return False
        if opcode == Opcode.CHUNK and self.check:
            return True  # its CRC checked: no stronger evidence exists
        if opcode == Opcode.FOOTER:
            return bytes(self.buf[end : end + 8]) == MAGIC[: self.size - end]
        if end == self.size:
            return True
        try:
            self._record(end)
        except BadRecord as bad:
            return bad.torn and bad.opcode is not None
        return True
