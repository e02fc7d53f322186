"""Parse one MCAP record at a byte offset of a mapped file, turning any failure into :class:`BadRecord`.

The tolerant reader (:mod:`rig.record.tolerant`) needs a yes/no answer per record: parsed, or
damaged with a reason. Records are parsed by the mcap library's record classes; the two hot ones
(messages inside chunks and message indexes) by ``struct`` with the same layout, because the
library reads them field by field (about 30 µs per message). Chunks are decompressed with the
library's rules (zstd, lz4, none) and their CRC is checked.
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

__all__ = [
    "MAGIC",
    "BadRecord",
    "Parsed",
    "TrustedSummary",
    "chunk_records",
    "parse_record",
    "trusted_summary",
]

MAGIC = b"\x89MCAP0\r\n"
HEAD = struct.Struct("<BQ")
#: a footer record: opcode, length, summary start, summary offset start, summary CRC
FOOTER_BYTES = 9 + 20
#: a zstd frame claiming more than this is damaged (a real chunk is megabytes, not gigabytes)
MAX_CHUNK_BYTES = 1 << 32
_MSG = struct.Struct("<HIQQ")
_INDEX = struct.Struct("<HI")
_READERS = {
    Opcode.HEADER: Header.read,
    Opcode.FOOTER: Footer.read,
    Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK: Chunk.read,
    Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.ATTACHMENT: Attachment.read,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
    Opcode.STATISTICS: Statistics.read,
    Opcode.METADATA: Metadata.read,
    Opcode.METADATA_INDEX: MetadataIndex.read,
    Opcode.SUMMARY_OFFSET: SummaryOffset.read,
    Opcode.DATA_END: DataEnd.read,
}
#: what a damaged record is called; summary-only records are all "summary"
KIND = {
    Opcode.HEADER: "header",
    Opcode.FOOTER: "footer",
    Opcode.CHUNK: "chunk",
    Opcode.MESSAGE_INDEX: "message index",
    Opcode.ATTACHMENT: "attachment",
    Opcode.METADATA: "metadata",
    Opcode.DATA_END: "data end",
    Opcode.MESSAGE: "message",
    Opcode.SCHEMA: "schema",
    Opcode.CHANNEL: "channel",
}


class BadRecord(Exception):
    """The record at one offset could not be read.

    :param what: its kind when its header was readable (``chunk``, ``summary``...), else ``record``.
    :param torn: the file ends inside it. :param opcode: its opcode, None if unknown.
    :param end: where it would end by its length field, None when that runs past the file.
    """

    def __init__(
        self, what: str, cause: str, *, torn: bool = False, opcode: int | None = None, end: int | None = None
    ) -> None:
        super().__init__(cause)
        self.what, self.cause, self.torn, self.opcode, self.end = what, cause, torn, opcode, end


class Parsed:
    """A record read at an offset: its opcode, the record (a chunk: the records inside it), its end."""

    __slots__ = ("opcode", "record", "end")

    def __init__(self, opcode: int, record: McapRecord | list[McapRecord], end: int) -> None:
        self.opcode, self.record, self.end = opcode, record, end


@dataclass(frozen=True, kw_only=True)
class TrustedSummary:
    """A summary section whose CRC in the footer checks: what it says can guide a walk of the data.

    :param start: offset of the summary section.
    :param chunk_indexes: chunk start offset → its index record.
    :param known_offsets: sorted offsets where a data record starts (chunks, their message indexes,
        metadata, attachments, the data end, the summary, the footer).
    :param expected: message count per channel id from the statistics record, if any.
    """

    start: int
    chunk_indexes: dict[int, ChunkIndex]
    known_offsets: list[int]
    channels: tuple[Channel, ...]
    schemas: tuple[Schema, ...]
    expected: dict[int, int] | None


def trusted_summary(buf: bytes | memoryview, *, check_crc: bool = True) -> TrustedSummary | None:
    """The file's summary, or None when the footer, the closing magic or the summary CRC is not intact."""
    size = len(buf)
    at = size - 8 - FOOTER_BYTES
    if at < 8 or bytes(buf[size - 8 :]) != MAGIC:
        return None
    opcode, length = HEAD.unpack_from(buf, at)
    if opcode != Opcode.FOOTER or length != 20:
        return None
    start, _, crc = struct.unpack_from("<QQI", buf, at + 9)
    if not 8 < start <= at or crc == 0 or zlib.crc32(buf[at : at + 9 + 16], zlib.crc32(buf[start:at])) != crc:
        return None
    known = {8, start, start - 13, at}
    chunks: dict[int, ChunkIndex] = {}
    channels, schemas, expected = [], [], None
    pos = start
    try:
        while pos < at:
            parsed = parse_record(buf, pos, check_crc=check_crc)
            record, pos = parsed.record, parsed.end
            if isinstance(record, ChunkIndex):
                chunks[record.chunk_start_offset] = record
                known.add(record.chunk_start_offset)
                known.update(record.message_index_offsets.values())
            elif isinstance(record, MetadataIndex | AttachmentIndex):
                known.add(record.offset)
            elif isinstance(record, Channel):
                channels.append(record)
            elif isinstance(record, Schema):
                schemas.append(record)
            elif isinstance(record, Statistics):
                expected = dict(record.channel_message_counts)
    except BadRecord:
        return None
    return TrustedSummary(
        start=start,
        chunk_indexes=chunks,
        known_offsets=sorted(known),
        channels=tuple(channels),
        schemas=tuple(schemas),
        expected=expected,
    )


def why(exc: BaseException) -> str:
    """An exception as ``Type: first line`` for a damage report (our own ValueErrors without the type)."""
    text = str(exc).strip().splitlines()
    if not text:
        return type(exc).__name__
    return text[0] if type(exc) is ValueError else f"{type(exc).__name__}: {text[0]}"


def parse_record(buf: bytes | memoryview, pos: int, *, check_crc: bool = True) -> Parsed:
    """Read the record at ``pos`` of ``buf``; its body must fill its length exactly. Raises BadRecord."""
    size = len(buf)
    if pos + 9 > size:
        raise BadRecord("record", "file ends inside a record header", torn=True)
    opcode, length = HEAD.unpack_from(buf, pos)
    end = pos + 9 + length
    try:
        kind = KIND.get(Opcode(opcode), "summary")
    except ValueError:
        raise BadRecord("record", f"unknown opcode 0x{opcode:02x}") from None
    if end > size:
        raise BadRecord(
            kind, f"its length ({length} bytes) runs past the end of the file", torn=True, opcode=opcode
        )
    body = buf[pos + 9 : end]
    try:
        if opcode == Opcode.MESSAGE_INDEX:
            return Parsed(opcode, _message_index(body), end)
        stream = ReadDataStream(io.BytesIO(body))
        record = (
            Message.read(stream, length) if opcode == Opcode.MESSAGE else _READERS[Opcode(opcode)](stream)
        )
        if stream.count != length:
            raise ValueError(f"record body is {stream.count} bytes, its length says {length}")
        if isinstance(record, Chunk):
            return Parsed(opcode, chunk_records(record, check_crc=check_crc), end)
        if opcode == Opcode.ATTACHMENT and check_crc:
            (stored,) = struct.unpack_from("<I", body, length - 4)
            if stored != 0 and zlib.crc32(body[: length - 4]) != stored:
                raise ValueError("attachment CRC mismatch")
    except Exception as exc:  # noqa: BLE001 - any failure inside one record is damage of that record
        raise BadRecord(kind, why(exc), opcode=opcode, end=end) from None
    return Parsed(opcode, record, end)


def _message_index(body: bytes | memoryview) -> MessageIndex:
    """A message index body (the library's layout, read with ``struct``)."""
    cid, n = _INDEX.unpack_from(body, 0)
    if n % 16 or _INDEX.size + n != len(body):
        raise ValueError(f"message index of {len(body)} bytes announces {n} bytes of entries")
    return MessageIndex(cid, list(struct.iter_unpack("<QQ", body[_INDEX.size :])))


def chunk_records(chunk: Chunk, *, check_crc: bool = True) -> list[McapRecord]:
    """The records inside a chunk: decompress, check the CRC, split. Raises on any damage.

    Same rules as the library's ``breakup_chunk`` (a CRC of 0 means none was written); messages are
    split with ``struct``, schemas and channels by the library's parsers.
    """
    if chunk.compression == "zstd":
        import zstandard

        if zstandard.frame_content_size(chunk.data) > MAX_CHUNK_BYTES:
            raise ValueError("zstd frame claims more than 4 GiB")
        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError(f"unknown chunk compression {chunk.compression[:20]!r}")
    if check_crc and chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError(
            f"chunk CRC mismatch (stored {chunk.uncompressed_crc:#010x}, computed {zlib.crc32(data):#010x})"
        )
    view = memoryview(data)
    out: list[McapRecord] = []
    pos, n = 0, len(data)
    while pos < n:
        if pos + 9 > n:
            raise ValueError("chunk ends inside a record header")
        opcode, length = HEAD.unpack_from(view, pos)
        start, end = pos + 9, pos + 9 + length
        if end > n:
            raise ValueError(f"a record in the chunk runs {end - n} bytes past its end")
        if opcode == Opcode.MESSAGE:
            if length < _MSG.size:
                raise ValueError(f"message record of {length} bytes")
            cid, seq, log_time, publish_time = _MSG.unpack_from(view, start)
            out.append(
                Message(
                    channel_id=cid,
                    log_time=log_time,
                    data=bytes(view[start + _MSG.size : end]),
                    publish_time=publish_time,
                    sequence=seq,
                )
            )
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            stream = ReadDataStream(io.BytesIO(view[start:end]))
            out.append(Schema.read(stream) if opcode == Opcode.SCHEMA else Channel.read(stream))
        pos = end
    return out
