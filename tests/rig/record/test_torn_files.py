"""Torn and damaged session files: recover, inspect and doctor answer for every cut and every damage.

A recorded session (small chunks, so it has dozens of them) is cut at over 200 offsets that hit
every kind of record (magic, header, each chunk, each message index, metadata, the summary, the
footer) and damaged (bytes flipped) in 120 copies. For each file the three readers must answer
(a report, or a one-line user error for a file with nothing intact) and never raise anything else;
the messages ``recover`` keeps must be exactly those of the chunks the stock mcap library can still
read, counted here independently: seek to each chunk of the intact original and read it the library's
way (record header, ``Chunk.read``, ``breakup_chunk`` with CRC validation).
"""

from __future__ import annotations

import io
import random
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from drivers.base import ImageSample, PressureSample, WrenchSample
from rig.errors import UserError
from rig.record.recorder import Recorder, TimeAnchor
from rig.record.recover import recover
from rig.session.doctor import diagnose
from rig.session.inspect import inspect_session

MS = 1_000_000


def _record(path: Path) -> None:
    """0.4 s of camera (30 Hz, tiny frames), F/T (100 Hz), pressure (50 Hz) and phase events in ~30 small chunks."""
    rec = Recorder(
        path,
        anchor=TimeAnchor(monotonic_ns=0, utc_ns=1_700_000_000 * 10**9),
        flush_interval_s=60.0,
        chunk_size=400,
        block_when_full=True,
        metadata={"session": {"operator": "test"}},
    )
    rec.open()
    rng = np.random.default_rng(0)
    for k in range(40):
        t = 10 * MS * k + 1000 * MS
        rec.write_sample(
            "ft",
            WrenchSample(
                t_device_ns=t - 2 * MS,
                t_host_ns=t,
                seq=k,
                force_n=(0.1 * k, 0.0, 1.0),
                torque_nm=(0.0, 0.0, 0.0),
            ),
        )
        if k % 2 == 0:
            rec.write_sample(
                "regulator",
                PressureSample(t_device_ns=t, t_host_ns=t + MS, seq=k // 2, pressure_bar=0.2 + 0.001 * k),
            )
        if k % 3 == 0:
            img = rng.integers(0, 255, (4, 6, 3), dtype=np.uint8)
            rec.write_sample(
                "camera", ImageSample(t_device_ns=t, t_host_ns=t + 3 * MS, seq=k // 3, image=img)
            )
        if k % 15 == 0:
            rec.event("phase", ("rest", "push", "release")[k // 15], t_host_ns=t)
    rec.add_attachment("notes.txt", b"operator notes")
    rec.close()


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> tuple[Path, bytes]:
    path = tmp_path_factory.mktemp("torn") / "session.mcap"
    _record(path)
    return path, path.read_bytes()


def _layout(data: bytes):
    with io.BytesIO(data) as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 15
    return summary


def _stock_messages(original: bytes, copy: bytes) -> Counter:
    """(topic, log_time, sequence, data) of every chunk the mcap library still reads at its original offset."""
    summary = _layout(original)
    out: Counter = Counter()
    for ci in summary.chunk_indexes:
        stream = io.BytesIO(copy)
        stream.seek(ci.chunk_start_offset)
        rs = ReadDataStream(stream)
        try:
            if rs.read1() != 0x06 or rs.read8() != ci.chunk_length - 9:
                continue  # its record header is gone or damaged: no reader can find it
            records = breakup_chunk(Chunk.read(rs), validate_crc=True)
        except Exception:  # noqa: BLE001 - the stock library's verdict: this chunk is damaged
            continue
        for m in records:
            if isinstance(m, Message):
                out[(summary.channels[m.channel_id].topic, m.log_time, m.sequence, m.data)] += 1
    return out


def _recovered(path: Path) -> Counter:
    with open(path, "rb") as f:
        return Counter(
            (c.topic, m.log_time, m.sequence, m.data) for _, c, m in make_reader(f).iter_messages()
        )


def _cuts(data: bytes) -> list[int]:
    """≥ 200 offsets: in the magic and header, in and at every chunk and message index, the summary, the footer."""
    s = _layout(data)
    size = len(data)
    footer = size - 8 - 29
    summary_start = int.from_bytes(data[footer + 9 : footer + 17], "little")
    cuts = {3, 8, 9, 12, 20}
    for ci in s.chunk_indexes:
        a, n, mi = ci.chunk_start_offset, ci.chunk_length, ci.chunk_start_offset + ci.chunk_length
        cuts |= {a, a + 5, a + n // 2, mi + ci.message_index_length // 2}  # at, in its header, data, indexes
    cuts |= {summary_start - 13, summary_start - 5, summary_start}  # the data end record
    cuts |= set(range(summary_start + 1, footer, max(1, (footer - summary_start) // 50)))
    cuts |= set(range(footer, size))  # every byte of the footer and of the closing magic
    return sorted(c for c in cuts if 0 < c < size)


def _damaged_copies(data: bytes, n: int) -> list[tuple[int, bytes]]:
    """``n`` copies with 1, 8 or 64 bytes flipped at a seeded offset, spread over the whole file."""
    rng = random.Random(20)
    out = []
    for i in range(n):
        at = 8 + (i * (len(data) - 8)) // n + rng.randrange(0, max(1, (len(data) - 8) // n))
        width = (1, 8, 64)[i % 3]
        copy = bytearray(data)
        for j in range(at, min(len(copy), at + width)):
            copy[j] ^= rng.randrange(1, 256)
        out.append((at, bytes(copy)))
    return out


def _answer_all_three(path: Path, stock: Counter, total: int, *, cut: bool) -> None:
    """Run recover, inspect and doctor in process; anything raised but a one-line user error fails the test.

    A file that lost messages must say so: a cut one is partial (never closed), a damaged one names
    a damaged record that held messages, and doctor fails it.
    """
    out = path.with_name(path.stem + ".recovered.mcap")
    try:
        report = recover(path, out)
    except UserError as exc:
        assert not stock, (
            f"{path.name}: recover refused ({exc}) but {sum(stock.values())} messages are intact"
        )
        kept = Counter()
    else:
        kept = _recovered(out)
        assert kept == stock, (
            f"{path.name}: recovered {sum(kept.values())} messages, the stock reader finds "
            f"{sum(stock.values())} in intact chunks"
        )
        assert report.messages == sum(stock.values())
    try:
        info = inspect_session(path)
    except UserError:
        assert not stock
    else:
        assert sum(t.count for t in info.topics) == sum(stock.values())
        if sum(stock.values()) < total:
            assert info.partial if cut else info.loses_messages
    try:
        doc = diagnose(path)
    except UserError:
        assert not stock
    else:
        if sum(stock.values()) < total:
            assert doc.verdict == "fail" and doc.partial
            assert cut or any(r.startswith("damaged: ") for r in doc.reasons)


@pytest.mark.slow
def test_every_cut_and_every_damage_is_answered_and_keeps_the_intact_chunks(session, tmp_path):
    path, data = session
    total = sum(_stock_messages(data, data).values())
    cuts = _cuts(data)
    copies = _damaged_copies(data, 120)
    assert len(cuts) >= 200 and len(copies) >= 100
    for cut in cuts:
        p = tmp_path / f"cut_{cut}.mcap"
        p.write_bytes(data[:cut])
        _answer_all_three(p, _stock_messages(data, data[:cut]), total, cut=True)
    lost = 0
    for at, copy in copies:
        p = tmp_path / f"damaged_{at}.mcap"
        p.write_bytes(copy)
        stock = _stock_messages(data, copy)
        lost += sum(stock.values()) < total
        _answer_all_three(p, stock, total, cut=False)
    assert lost >= 30  # the damage really hit chunks, not only indexes


def _chunk_damaged(data: bytes, k: int) -> tuple[bytes, object]:
    ci = _layout(data).chunk_indexes[k]
    copy = bytearray(data)
    mid = ci.chunk_start_offset + ci.chunk_length // 2
    for j in range(mid, mid + 64):
        copy[j] ^= 0xA5
    return bytes(copy), ci


@pytest.mark.subprocess
def test_inspect_names_one_damaged_chunk_and_says_nothing_new_on_an_intact_file(session, tmp_path):
    path, data = session
    intact = subprocess.run(
        [sys.executable, "-m", "rig.cli", "inspect", str(path)], capture_output=True, text=True
    )
    assert intact.returncode == 0 and "damaged" not in intact.stdout and not intact.stderr
    copy, ci = _chunk_damaged(data, 7)
    bad = tmp_path / "one_bad_chunk.mcap"
    bad.write_bytes(copy)
    proc = subprocess.run(
        [sys.executable, "-m", "rig.cli", "inspect", str(bad)], capture_output=True, text=True
    )
    assert proc.returncode == 4, proc.stderr
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip().startswith("damaged:")]
    assert len(lines) == 1
    line = lines[0]
    assert f"chunk at bytes {ci.chunk_start_offset}–{ci.chunk_start_offset + ci.chunk_length}" in line
    assert f"{ci.message_start_time}–{ci.message_end_time} ns" in line
    assert "CRC" in line and "Traceback" not in proc.stderr
    fast = subprocess.run(
        [sys.executable, "-m", "rig.cli", "inspect", str(bad), "--fast", "--json"],
        capture_output=True,
        text=True,
    )
    assert fast.returncode in (0, 4) and "Traceback" not in fast.stderr


@pytest.mark.subprocess
def test_cli_exit_codes_on_torn_and_damaged_files(session, tmp_path):
    path, data = session
    copy, ci = _chunk_damaged(data, 3)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(copy)
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(data[: ci.chunk_start_offset + ci.chunk_length // 2])
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    expect = [
        (["rig.cli", "doctor", str(bad)], 4, "damaged: chunk"),
        (["rig.cli", "recover", str(bad)], 0, "chunk at bytes"),
        (["rig.cli", "recover", str(torn)], 0, "mtime is the only bound"),
        (["rig.cli", "inspect", str(torn)], 4, "torn chunk"),
        (["rig.cli", "inspect", str(junk)], 2, "not an MCAP file"),
    ]
    for argv, code, text in expect:
        proc = subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True)
        assert proc.returncode == code, (argv, proc.stdout, proc.stderr)
        assert text in proc.stdout + proc.stderr, (argv, proc.stdout, proc.stderr)
        assert "Traceback" not in proc.stderr
