"""The writer's chunk indexes kept packed: the same file, byte for byte, for a tenth of the memory."""

from __future__ import annotations

import io
import sys

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from rig.record.chunk_index import PackedChunkIndexes, pack_chunk_indexes
from rig.record.live_tee import Ros2TeeWriter


def _write(pack: bool, channels: int = 3) -> tuple[bytes, Writer]:
    """A small file whose chunks close every few messages of each channel, as a recorder's do every second."""
    out = io.BytesIO()
    writer = Writer(out, chunk_size=100 * channels, compression=CompressionType.NONE)
    if pack:
        assert pack_chunk_indexes(writer)
    writer.start(profile="", library="test")
    schema = writer.register_schema(name="raw", encoding="", data=b"")
    ids = [writer.register_channel(topic=f"/t{i}", message_encoding="raw", schema_id=schema) for i in range(channels)]
    for n in range(2000):
        writer.add_message(channel_id=ids[n % channels], log_time=n * 1000, publish_time=n * 1000, data=bytes(20), sequence=n)
    writer.finish()
    return out.getvalue(), writer


def test_packed_chunk_indexes_write_the_same_file_byte_for_byte_and_readers_find_every_chunk() -> None:
    plain, _ = _write(pack=False)
    packed, writer = _write(pack=True)
    assert packed == plain
    indexes = writer._Writer__chunk_indices  # type: ignore[attr-defined]
    assert isinstance(indexes, PackedChunkIndexes) and len(indexes) > 100
    summary = make_reader(io.BytesIO(packed)).get_summary()
    assert summary is not None and len(summary.chunk_indexes) == len(indexes)
    assert sum(1 for _ in make_reader(io.BytesIO(packed)).iter_messages()) == 2000


def test_a_packed_index_takes_a_fraction_of_the_objects_memory() -> None:
    _, writer = _write(pack=True, channels=12)  # a session's streams
    packed: PackedChunkIndexes = writer._Writer__chunk_indices  # type: ignore[attr-defined]
    _, plain_writer = _write(pack=False, channels=12)
    objects = plain_writer._Writer__chunk_indices  # type: ignore[attr-defined]
    held = sum(sys.getsizeof(i) + sys.getsizeof(i.message_index_offsets)  # the record, its offsets and their ints
               + sum(sys.getsizeof(v) for v in i.message_index_offsets.values()) for i in objects)
    assert len(objects) == len(packed)
    assert packed.nbytes < held / 3, (packed.nbytes, held)


def test_the_recorders_writer_packs_its_chunk_indexes_and_an_unknown_layout_is_left_alone() -> None:
    tee = Ros2TeeWriter(io.BytesIO())
    assert isinstance(tee._writer._Writer__chunk_indices, PackedChunkIndexes)  # type: ignore[attr-defined]
    assert not pack_chunk_indexes(tee._writer)  # already packed: nothing changes

    class Elsewhere:
        pass

    assert not pack_chunk_indexes(Elsewhere())  # type: ignore[arg-type]
