"""The tolerant reader on hand-made damage: each case names the record it hits and checks what is kept."""

from __future__ import annotations

import io
import random

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from rig.record.damage import NotMcapError
from rig.record.mcap_records import MAGIC
from rig.record.recover import recover
from rig.record.tolerant import iter_messages, scan


def _file(
    compression: CompressionType = CompressionType.ZSTD, n: int = 60, *, data_crc: bool = False
) -> bytes:
    """Two topics, ``n`` messages in chunks of about 10, one metadata record, one attachment."""
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=300, compression=compression, enable_data_crcs=data_crc)
    w.start()
    sid = w.register_schema("s", "jsonschema", b"{}")
    a, b = w.register_channel("/a", "json", sid), w.register_channel("/b", "json", sid)
    w.add_metadata("time_anchor", {"flush_interval_s": "0.5"})
    for k in range(n):
        w.add_message(a if k % 2 else b, 1_000 + 10 * k, b'{"k": %d}' % k, 1_000 + 10 * k, k)
    w.add_attachment(1, 1, "notes.txt", "text/plain", b"hello")
    w.finish()
    return buf.getvalue()


def _chunks(data: bytes):
    with io.BytesIO(data) as f:
        return make_reader(f).get_summary().chunk_indexes


def _flip(data: bytes, at: int, n: int = 1) -> bytes:
    out = bytearray(data)
    for j in range(at, at + n):
        out[j] ^= 0xFF
    return bytes(out)


def _write(tmp_path, data: bytes, name: str = "f.mcap"):
    p = tmp_path / name
    p.write_bytes(data)
    return p


def test_an_intact_file_reads_whole_with_nothing_damaged(tmp_path):
    data = _file()
    p = _write(tmp_path, data)
    s = scan(p)
    assert s.closed and s.summary_ok and s.damaged == () and s.message_count == 60
    with open(p, "rb") as f:
        stock = [
            (c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=False)
        ]
    assert [(c.topic, m.log_time, m.data) for _, c, m in iter_messages(p, s)] == stock
    ranged = [
        m.log_time for _, _, m in iter_messages(p, s, topics=["/a"], starting_at=1_100, ending_before=1_300)
    ]
    assert ranged == [t for t in range(1_100, 1_300, 10) if (t - 1_000) // 10 % 2]


def test_one_damaged_chunk_of_a_closed_file_is_named_with_its_span_topics_and_count(tmp_path):
    data = _file()
    ci = _chunks(data)[2]
    p = _write(tmp_path, _flip(data, ci.chunk_start_offset + ci.chunk_length - 20, 4))
    s = scan(p)
    (d,) = s.damaged
    assert (d.what, d.start_byte, d.end_byte) == (
        "chunk",
        ci.chunk_start_offset,
        ci.chunk_start_offset + ci.chunk_length,
    )
    assert (d.start_ns, d.end_ns, d.span_from) == (ci.message_start_time, ci.message_end_time, "summary")
    assert d.topics == ("/a", "/b") and d.loses_messages and not d.torn
    lost = (ci.message_end_time - ci.message_start_time) // 10 + 1
    assert d.messages == lost and s.message_count == 60 - lost
    assert sum(s.missing_per_topic().values()) == lost
    report = recover(p)
    assert report.messages == 60 - lost and report.loss_bound == "file"
    assert report.loss_window_ns == (ci.message_start_time, ci.message_end_time)
    assert f"{lost} messages on /a, /b" in report.to_text()


def test_a_damaged_chunk_length_in_a_torn_file_resyncs_at_the_next_chunk(tmp_path):
    data = _file(CompressionType.NONE)
    chunks = _chunks(data)
    ci = chunks[1]
    cut = chunks[-1].chunk_start_offset + 20  # no summary to guide the walk
    p = _write(tmp_path, _flip(data, ci.chunk_start_offset + 3)[:cut])  # a high byte of its length
    s = scan(p)
    assert not s.closed and not s.summary_ok
    assert [d.what for d in s.damaged] == ["chunk", "chunk"] and s.damaged[-1].torn
    d = s.damaged[0]
    assert (d.start_byte, d.end_byte) == (ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length)
    assert (d.start_ns, d.end_ns, d.span_from) == (
        ci.message_start_time,
        ci.message_end_time,
        "message index",
    )
    kept = {m.log_time for _, _, m in iter_messages(p, s)}
    expected = {
        t for c in chunks[:-1] if c is not ci for t in range(c.message_start_time, c.message_end_time + 1, 10)
    }
    assert kept == expected


def test_a_cut_inside_the_summary_or_footer_loses_no_message(tmp_path):
    data = _file()
    for cut in (len(data) - 60, len(data) - 30, len(data) - 3):
        s = scan(_write(tmp_path, data[:cut]))
        assert s.message_count == 60 and not s.closed and not s.loses_messages
        assert s.damaged and all(d.what in ("summary", "footer") and d.torn for d in s.damaged)


def test_damaged_magic_bytes_are_reported_and_the_rest_is_read(tmp_path):
    s = scan(_write(tmp_path, _flip(_file(), 2)))
    assert s.damaged[0].what == "magic" and s.message_count == 60


@pytest.mark.parametrize("content", [b"", b"hello, not an mcap file", b"\x00" * 64])
def test_a_file_that_is_not_mcap_is_a_user_error(tmp_path, content):
    with pytest.raises(NotMcapError, match="not an MCAP file"):
        scan(_write(tmp_path, content))


def test_a_file_cut_inside_its_magic_is_torn_with_nothing_in_it(tmp_path):
    s = scan(_write(tmp_path, MAGIC[:5]))
    assert [(d.what, d.torn) for d in s.damaged] == [("magic", True)] and s.message_count == 0


def test_fast_mode_skips_the_crc_so_damage_inside_an_uncompressed_chunk_goes_unseen(tmp_path):
    data = _file(CompressionType.NONE)
    ci = _chunks(data)[1]
    p = _write(tmp_path, _flip(data, ci.chunk_start_offset + ci.chunk_length - 3))  # message payload bytes
    assert scan(p).damaged[0].what == "chunk"
    fast = scan(p, check_crcs=False)
    assert fast.damaged == () and fast.message_count == 60 and not fast.crcs_checked


def test_a_damaged_message_index_is_caught_by_the_data_section_crc_and_loses_nothing(tmp_path):
    data = _file(data_crc=True)  # the stock writer's option (off by default, as in the recorder's files)
    assert scan(_write(tmp_path, data)).damaged == ()
    ci = _chunks(data)[1]
    s = scan(_write(tmp_path, _flip(data, ci.chunk_start_offset + ci.chunk_length + 20)))  # a log time in it
    assert [d.what for d in s.damaged] == ["data section"] and "CRC" in s.damaged[0].cause
    assert s.message_count == 60 and not s.loses_messages


def test_a_damaged_attachment_is_caught_by_its_crc(tmp_path):
    data = _file()
    at = data.index(b"hello")
    s = scan(_write(tmp_path, _flip(data, at)))
    assert [d.what for d in s.damaged] == ["attachment"] and s.attachments == () and s.message_count == 60


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.LZ4])
def test_uncompressed_and_lz4_chunks_cut_and_damaged_keep_what_the_stock_reader_reads(tmp_path, compression):
    """Inner records of an uncompressed chunk must never be taken for top-level ones while resyncing."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    data = _file(compression)
    chunks = _chunks(data)

    def stock(copy: bytes) -> list[tuple[int, int, bytes]]:
        out = []
        for ci in chunks:
            rs = ReadDataStream(io.BytesIO(copy[ci.chunk_start_offset :]))
            try:
                if rs.read1() != 0x06 or rs.read8() != ci.chunk_length - 9:
                    continue
                records = breakup_chunk(Chunk.read(rs), validate_crc=True)
            except Exception:  # noqa: BLE001 - the stock library's verdict: damaged
                continue
            out += [(m.channel_id, m.log_time, m.data) for m in records if isinstance(m, Message)]
        return sorted(out)

    rng = random.Random(7)
    copies = [data[:cut] for cut in range(9, len(data), len(data) // 60)]
    for _ in range(60):
        at, width = rng.randrange(8, len(data)), rng.choice((1, 8, 64))
        copies.append(_flip(data, at, min(width, len(data) - at)))
    for i, copy in enumerate(copies):
        p = _write(tmp_path, copy, f"c{i}.mcap")
        s = scan(p)
        got = sorted((m.channel_id, m.log_time, m.data) for _, _, m in iter_messages(p, s))
        assert got == stock(copy), f"copy {i}: {[d.describe() for d in s.damaged]}"
