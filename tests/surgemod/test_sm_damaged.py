"""The estimator's session loader on a damaged session: refuse it with one line, or read around it."""

from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.reader import make_reader
from sm_sessions import write_session

from surgemod.cli import main
from surgemod.clip import load_session, select_span
from surgemod.errors import DamagedSessionError
from surgemod.session import read_session_index

T0 = 1_700_000_000 * 10**9


@pytest.fixture()
def sessions(tmp_path):
    """An intact session of 24 frames in chunks of about 3 frames, and a copy with one frame chunk damaged."""
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 255, (24, 16, 20, 3), dtype=np.uint8)
    t = T0 + np.arange(24, dtype=np.int64) * 33_333_333
    good = write_session(
        tmp_path / "good.mcap", frames, t, events=[(int(t[0]), "phase", "natural")], chunk_size=2000
    )
    data = good.read_bytes()
    with io.BytesIO(data) as f:
        ci = make_reader(f).get_summary().chunk_indexes[2]
    bad = bytearray(data)
    mid = ci.chunk_start_offset + ci.chunk_length // 2
    bad[mid : mid + 16] = bytes(b ^ 0x5A for b in bad[mid : mid + 16])
    (tmp_path / "bad.mcap").write_bytes(bytes(bad))
    return frames, t, good, tmp_path / "bad.mcap", ci


def test_a_damaged_frame_chunk_is_refused_naming_its_span(sessions):
    _, _, good, bad, ci = sessions
    assert read_session_index(good).damaged == ()
    with pytest.raises(DamagedSessionError) as exc:
        read_session_index(bad)
    text = str(exc.value)
    assert f"chunk at bytes {ci.chunk_start_offset}–{ci.chunk_start_offset + ci.chunk_length}" in text
    assert f"{ci.message_start_time}–{ci.message_end_time} ns" in text and "--allow-damaged" in text
    assert exc.value.exit_code == 4


def test_allow_damaged_reads_exactly_the_intact_frames(sessions):
    frames, t, _, bad, ci = sessions
    clip = load_session(bad, allow_damaged=True)
    lost = (t + 2_000_000 >= ci.message_start_time) & (
        t + 2_000_000 <= ci.message_end_time
    )  # log = t + latency
    assert lost.sum() >= 2 and len(clip.damaged) == 1
    np.testing.assert_array_equal(clip.t_ns, t[~lost])
    np.testing.assert_array_equal(np.stack(list(clip.iter_frames())), frames[~lost])


def test_cli_refuses_with_one_line_and_exit_code_4(sessions, tmp_path, capsys):
    _, _, _, bad, _ = sessions
    code = main(
        [
            "modes",
            str(bad),
            "--mask",
            "0,0;19,0;19,15;0,15",
            "--k",
            "2",
            "--out",
            str(tmp_path / "m.npz"),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err
    assert code == 4
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1 and "damaged: chunk" in err


def test_cli_reads_a_span_the_damage_does_not_touch(tmp_path, capsys):
    rng = np.random.default_rng(4)
    frames = rng.integers(0, 255, (24, 16, 20, 3), dtype=np.uint8)
    t = T0 + np.arange(24, dtype=np.int64) * 33_333_333
    good = write_session(
        tmp_path / "g.mcap", frames, t, events=[(int(t[0]), "phase", "natural")], chunk_size=2000
    )
    data = good.read_bytes()
    with io.BytesIO(data) as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    ci = next(c for c in chunks if c.message_start_time > int(t[18]))  # frames after 0.6 s
    bad = bytearray(data)
    mid = ci.chunk_start_offset + ci.chunk_length // 2
    bad[mid : mid + 16] = bytes(b ^ 0x5A for b in bad[mid : mid + 16])
    path = tmp_path / "late_damage.mcap"
    path.write_bytes(bytes(bad))
    argv = ["modes", str(path), "--mask", "0,0;19,0;19,15;0,15", "--k", "2", "--out", str(tmp_path / "m.npz")]
    assert main([*argv, "--quiet"]) == 4  # the whole session includes the damage
    assert "damaged: chunk" in capsys.readouterr().err
    early = select_span(
        load_session(path, allow_damaged=True), segment="auto", auto_phase="natural", end_s=0.3
    )
    np.testing.assert_array_equal(
        early.t_ns, t[t - t[0] < 300_000_000]
    )  # 0-0.3 s is intact: read, no refusal
    assert early.damaged == ()
    with pytest.raises(DamagedSessionError, match="damaged: chunk"):
        select_span(load_session(path, allow_damaged=True), segment="natural", start_s=0.3)
