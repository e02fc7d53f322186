"""The MCAP writer's chunk indexes kept as their record bytes: a long session's memory stays flat.

The recorder flushes a chunk every second so that a crash loses at most a second, and the MCAP
summary written at close lists every chunk (a ``ChunkIndex`` record with one message-index offset
per channel in it). The ``mcap`` writer keeps those as Python objects until then, about 1.3 KB each with
a session's channels: 3,600 an hour, which the one-hour soak saw as resident memory growing 5.4 MB an hour (+4.9 % over
its last 50 minutes, the goal being 5 %). Kept as the bytes the summary will hold they take about
a sixth of that (~0.2 KB), and the file is byte-for-byte the same.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from mcap.data_stream import RecordBuilder
from mcap.records import ChunkIndex
from mcap.writer import Writer

__all__ = ["PackedChunkIndexes", "pack_chunk_indexes"]

#: where ``mcap.writer.Writer`` keeps its list of ChunkIndex records (a name-mangled private attribute)
_ATTRIBUTE = "_Writer__chunk_indices"


class _Records:
    """Already-encoded records, written into the summary as they are."""

    def __init__(self, data: bytes) -> None:
        self.data = data

    def write(self, stream: RecordBuilder) -> None:
        stream.write(self.data)


class PackedChunkIndexes:
    """Stands in for the writer's ``list[ChunkIndex]``: each index appended is encoded at once and only its bytes
    are kept; iterating (the writer does so once, writing the summary) yields them as one block of records.

    >>> packed = PackedChunkIndexes()
    >>> packed.append(ChunkIndex(message_start_time=1, message_end_time=2, chunk_start_offset=8, chunk_length=100,
    ...                          message_index_offsets={1: 108, 2: 130}, message_index_length=40,
    ...                          compression="zstd", compressed_size=90, uncompressed_size=200))
    >>> len(packed), packed.nbytes
    (1, 97)
    """

    def __init__(self) -> None:
        self._data = bytearray()
        self._count = 0

    def append(self, index: ChunkIndex) -> None:
        builder = RecordBuilder()
        index.write(builder)
        self._data += builder.end()
        self._count += 1

    def __len__(self) -> int:
        return self._count

    @property
    def nbytes(self) -> int:
        """Bytes held for all the indexes so far."""
        return len(self._data)

    def __iter__(self) -> Iterator[Any]:
        yield _Records(bytes(self._data))


def pack_chunk_indexes(writer: Writer) -> bool:
    """Make ``writer`` (an ``mcap.writer.Writer`` before its first chunk) keep its chunk indexes packed.

    Returns False, changing nothing, if this ``mcap`` version keeps them elsewhere or has already written one.
    """
    current = getattr(writer, _ATTRIBUTE, None)
    if not isinstance(current, list) or current:
        return False
    setattr(writer, _ATTRIBUTE, PackedChunkIndexes())
    return True
