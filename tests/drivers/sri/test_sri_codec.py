"""SRI M8128 codec: the public test vector, literal commands, and property tests of the frame decoder."""

from __future__ import annotations

import os
import struct
import zlib

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from drivers.sri.codec import (
    HEADER,
    Ack,
    AckScanner,
    CheckMode,
    CodecError,
    Command,
    Frame,
    UploadFormat,
    max_frame_rate_hz,
)
from drivers.sri.decoder import FrameDecoder

VECTOR = bytes.fromhex(
    "AA 55 00 1B D1 EB 41 A3 A4 3E CA D1 B4 3F 36 06 12 BE 6A 6F 83 3B 24 02 56 BB 00 EA 3C 37 8B"
)
#: SRI_FUZZ_EXAMPLES=5000 for a long fuzzing run; 150 keeps the suite fast
PROPS = settings(
    max_examples=int(os.environ.get("SRI_FUZZ_EXAMPLES", "150")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def frame(package: int, k: float = 0.0) -> Frame:
    return Frame(package=package % 65536, force_n=(1.0 + k, -2.0, 3.5), torque_nm=(0.25, -0.125, k))


def stream(frames: list[Frame], check: CheckMode = CheckMode.SUM) -> bytes:
    return b"".join(f.encode(check) for f in frames)


def decode_all(
    data: bytes, check: CheckMode = CheckMode.SUM, cuts: list[int] | None = None
) -> tuple[list[Frame], FrameDecoder]:
    dec = FrameDecoder(check)
    out: list[Frame] = []
    pos = 0
    for n in cuts or []:
        out += dec.feed(data[pos : pos + n])
        pos += n
    out += dec.feed(data[pos:])
    out += dec.flush()
    assert dec.internal_errors == 0
    return out, dec


# --------------------------------------------------------------------------- literal vectors


def test_public_vector_decodes_to_the_published_values() -> None:
    f = Frame.decode(VECTOR)
    assert f.package == 53739
    assert f.force_n == pytest.approx((0.3216, 1.4127, -0.1426), abs=5e-5)
    assert f.torque_nm == pytest.approx((0.00401, -0.00327, 0.0000113), abs=5e-6)
    assert f.torque_nm[2] == pytest.approx(1.13e-5, rel=1e-2)
    assert VECTOR[30] == sum(VECTOR[6:30]) & 0xFF == 0x8B
    assert f.encode() == VECTOR


def test_public_vector_through_the_stream_decoder() -> None:
    nxt = Frame(package=53740, force_n=(0.0, 0.0, 0.0), torque_nm=(0.0, 0.0, 0.0))
    out, dec = decode_all(b"\x00\xaa\x55\x13" + VECTOR + nxt.encode(), cuts=[3, 10, 1])
    assert out == [Frame.decode(VECTOR), nxt]
    assert dec.counters["lost"] == 0


def test_frame_layout_both_check_modes() -> None:
    f = frame(0x1234, 0.5)
    raw = f.encode(CheckMode.SUM)
    assert len(raw) == 31 and raw[:6] == b"\xaa\x55\x00\x1b\x12\x34"
    assert struct.unpack("<6f", raw[6:30]) == (*f.force_n, *f.torque_nm)
    crc = f.encode(CheckMode.CRC32)
    assert len(crc) == 34 and crc[:6] == b"\xaa\x55\x00\x1e\x12\x34" and crc[6:30] == raw[6:30]
    assert crc[30:] == struct.pack("<I", zlib.crc32(raw[6:30]))
    assert Frame.decode(crc, CheckMode.CRC32) == f == Frame.decode(raw)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda b: b[:-1], "31 bytes"),
        (lambda b: b"\xab" + b[1:], "bad header"),
        (lambda b: b[:3] + b"\x1c" + b[4:], "bad length"),
        (lambda b: b[:10] + bytes([b[10] ^ 1]) + b[11:], "check failed"),
    ],
)
def test_strict_decode_rejects(mutate, message: str) -> None:
    with pytest.raises(CodecError, match=message):
        Frame.decode(mutate(VECTOR))


def test_encode_rejects_bad_fields() -> None:
    with pytest.raises(CodecError, match="package"):
        Frame(package=65536, force_n=(0.0, 0.0, 0.0), torque_nm=(0.0, 0.0, 0.0)).encode()
    with pytest.raises(CodecError, match="float32"):
        Frame(package=1, force_n=(1e300, 0.0, 0.0), torque_nm=(0.0, 0.0, 0.0)).encode()


def test_link_rates() -> None:
    assert max_frame_rate_hz(115200) == pytest.approx(371.6, abs=0.1)
    assert max_frame_rate_hz(921600) == pytest.approx(2972.9, abs=0.1)
    assert max_frame_rate_hz(921600, CheckMode.CRC32) == pytest.approx(2710.6, abs=0.1)
    assert CheckMode("crc32") is CheckMode.CRC32


def test_commands_and_acks_literal() -> None:
    assert Command(name="GSD", params="STOP").encode() == b"AT+GSD=STOP\r\n"
    assert Command(name="GOD").encode() == b"AT+GOD\r\n"
    assert Command(name="ADJZF", params="1;1;1;1;1;1").encode() == b"AT+ADJZF=1;1;1;1;1;1\r\n"
    assert Command.decode(b"at+smpf=?\r\n") == Command(name="SMPF", params="?")
    sgdm = b"AT+SGDM=(A01,A02,A03,A04,A05,A06);E;1;(WMA:1)\r\n"
    assert Command(name="SGDM", params=UploadFormat().encode()).encode() == sgdm
    ack = Ack.decode(b"ACK+DCKMD=SUM$OK\r\n")
    assert ack == Ack(name="DCKMD", params="SUM") and ack.ok and ack.encode() == b"ACK+DCKMD=SUM$OK\r\n"
    assert not Ack.decode(b"ACK+SMPF=5000$ERROR").ok
    assert Ack.decode(b"ACK+GSD").status == ""
    with pytest.raises(CodecError):
        Ack.decode(b"NAK+SMPF")
    with pytest.raises(CodecError):
        Command.decode(b"\xff\xfe")
    with pytest.raises(CodecError):
        Command(name="SM PF").encode()


def test_upload_format_round_trip_and_validation() -> None:
    fmt = UploadFormat(wma_weights=(1, 2, 4, 2, 1))
    assert UploadFormat.decode(fmt.encode()) == fmt
    with pytest.raises(CodecError, match=r"UploadFormat.unit must be one of \{'E'\}.*'C'"):
        UploadFormat.decode("(A01,A02,A03,A04,A05,A06);C;1;(WMA:1)")
    with pytest.raises(CodecError, match="wma_weights"):
        UploadFormat(wma_weights=tuple([1] * 17))
    with pytest.raises(CodecError, match="bad SGDM"):
        UploadFormat.decode("garbage")


def test_ack_scanner_finds_lines_among_noise_and_splits() -> None:
    noise = b"\xaa\x55\x00\x1b\x01ACK+SM" + b"\x00" * 3
    data = noise + b"ACK+SMPF=1000$OK\r\n\x07\x07ACK+SGDM=(A01);E;1;(WMA:1)$OK\r\n"
    scanner = AckScanner()
    acks = []
    for i in range(len(data)):
        acks += scanner.feed(data[i : i + 1])
    assert [a.name for a in acks] == ["SMPF", "SGDM"]
    assert acks[0].params == "1000"
    assert scanner.other_bytes == len(noise) + 2
    assert scanner.sample.startswith(b"\xaa\x55")


# --------------------------------------------------------------------------- decoder behaviour


def test_counters_gap_over_rollover_bad_frame_and_resync() -> None:
    frames = [frame(65533), frame(65534), frame(65535), frame(2), frame(3), frame(4)]
    raw = bytearray(stream(frames[:3]) + b"noise" + stream(frames[3:]))
    out, dec = decode_all(bytes(raw))
    # 65535 is followed by noise: it cannot be confirmed and is counted as lost
    assert [f.package for f in out] == [65533, 65534, 2, 3, 4]
    assert dec.gaps == 1 and dec.lost == 3 and dec.unconfirmed == 1 and dec.resyncs == 1
    bad = bytearray(stream([frame(p) for p in (65532, 65533, 65534, 65535, 0)]))
    bad[2 * 31 + 10] ^= 0x10  # data bit flip in 65534
    out, dec = decode_all(bytes(bad))
    assert [f.package for f in out] == [65532, 65533, 65535, 0]
    assert dec.bad_frames == 1 and dec.gaps == 1 and dec.lost == 1


def test_duplicate_package_is_counted_not_emitted() -> None:
    frames = [frame(5), frame(6), frame(6, 1.0), frame(7)]
    out, dec = decode_all(stream(frames))
    assert [f.package for f in out] == [5, 6, 7] and out[1] == frames[1]
    assert dec.duplicates == 1 and dec.lost == 0


def test_flush_releases_only_a_last_frame_backed_by_its_predecessor() -> None:
    assert decode_all(stream([frame(7)]))[0] == []  # a lone frame cannot be confirmed
    out, dec = decode_all(stream([frame(1), frame(2)]) + b"\x00" + stream([frame(3)]))
    assert [f.package for f in out] == [1] and dec.unconfirmed == 2  # 2 is followed by noise, 3 is alone
    out, _ = decode_all(stream([frame(1), frame(2), frame(3)]) + b"\xaa\x55")
    assert [f.package for f in out] == [1, 2, 3]  # a partial next header still backs the last frame


def test_an_ending_stream_releases_its_last_backed_frame_at_the_reply_line_after_it() -> None:
    """After ``AT+GSD=STOP`` the box's reply line follows its last frame: with ``ending`` that frame is kept."""
    reply = b"ACK+GSD=STOP\r\n"
    raw = stream([frame(1), frame(2), frame(3)])
    for ending, want in ((False, [1, 2]), (True, [1, 2, 3])):
        dec = FrameDecoder()
        dec.ending = ending
        out = dec.feed(raw[:40]) + dec.feed(raw[40:]) + dec.feed(reply[:3]) + dec.feed(reply[3:])
        assert [f.package for f in out] == want
    dec = FrameDecoder()
    dec.ending = True  # a lone frame is still not released, nor a backed one that anything else follows
    assert dec.feed(stream([frame(7)]) + reply) == []
    assert [f.package for f in FrameDecoder().feed(raw + b"ACK+")] == [1, 2]
    dec = FrameDecoder()
    dec.ending = True
    assert [f.package for f in dec.feed(raw + b"\x00CK+GSD" + reply)] == [1, 2] and dec.unconfirmed == 1


def test_receive_time_is_the_feed_that_delivered_the_last_byte() -> None:
    raw = stream([frame(1), frame(2), frame(3)])
    dec = FrameDecoder()
    got = dec.feed_timed(raw[:20], 100) + dec.feed_timed(raw[20:31], 200) + dec.feed_timed(raw[31:70], 300)
    got += dec.feed_timed(raw[70:], 400) + dec.flush_timed()
    assert [(r.frame.package, r.t_ns) for r in got] == [(1, 200), (2, 300), (3, 400)]


def test_shifted_window_that_passes_the_sum_is_refused_by_alignment() -> None:
    frames = [frame(p) for p in range(1, 6)]
    for slip in ("delete", "insert"):
        raw = bytearray(stream(frames))
        at = 2 * 31 + 12  # a data byte of package 3
        if slip == "delete":
            del raw[at]
            raw[2 * 31 + 6] = (raw[2 * 31 + 6] + 0xAA - sum(raw[2 * 31 + 6 : 2 * 31 + 30])) % 256
        else:
            raw.insert(at, 0)
            raw[at] = (raw[2 * 31 + 30] - sum(raw[2 * 31 + 6 : 2 * 31 + 30])) % 256
        window = bytes(raw[2 * 31 : 3 * 31])
        assert sum(window[6:30]) & 0xFF == window[30]  # the slipped window passes the 1-byte sum
        out, dec = decode_all(bytes(raw))
        assert out == [frames[0], frames[1], frames[3], frames[4]], slip  # 3 is refused
        assert dec.unconfirmed >= 1 and dec.lost == 1


def test_next_package_after_damage_must_be_adjacent_to_count_as_continuing() -> None:
    """Package 4 damaged, 5's number flipped to 4: it continues 3 but is not adjacent to it."""
    frames = [frame(p) for p in range(1, 8)]
    raw = bytearray(stream(frames))
    raw[3 * 31 + 12] ^= 0x01  # data of 4
    raw[4 * 31 + 5] ^= 0x01  # package number 5 → 4
    out, dec = decode_all(bytes(raw))
    assert [f.package for f in out] == [1, 2, 3, 6, 7]
    assert dec.bad_frames == 1 and dec.lost == 2


def test_limit_sum_misses_a_lost_and_a_stray_byte_in_one_frame_that_collide() -> None:
    """The documented SUM-mode residual risk: a lost plus a stray byte keeps the length; 1 in 256 pass."""
    frames = [frame(p) for p in range(1, 6)]
    raw = bytearray(stream(frames))
    start = 2 * 31  # package 3
    del raw[start + 12]
    stray = sum(raw[start + 6 : start + 30]) % 256  # the shifted window's data sum
    raw.insert(start + 30, stray)  # the stray byte lands where the check byte was
    out, _ = decode_all(bytes(raw))
    assert [f.package for f in out] == [1, 2, 3, 4, 5] and out[2] != frames[2]  # shifted data got through


def test_limit_two_adjacent_consistently_damaged_package_numbers_pass() -> None:
    """The documented residual risk: the package number is unchecked, so a consistent two-frame forgery passes."""
    raw = bytearray(stream([frame(3), frame(4), frame(5), frame(6), frame(7)]))
    for k in (1, 2):  # flip bit 3 of packages 4 and 5 → 12 and 13
        raw[31 * k + 5] ^= 0x08
    out, _ = decode_all(bytes(raw))
    assert [f.package for f in out] == [12, 13, 6, 7]  # 3 is refused: 12 does not continue it


# --------------------------------------------------------------------------- properties

f32 = st.floats(width=32, allow_nan=False)
wrench = st.tuples(f32, f32, f32)
start_package = st.one_of(st.integers(0, 65535), st.integers(65520, 65535))


@st.composite
def frame_runs(draw, min_size: int = 2, max_size: int = 10) -> list[Frame]:
    first = draw(start_package)
    n = draw(st.integers(min_size, max_size))
    return [
        Frame(package=(first + k) % 65536, force_n=draw(wrench), torque_nm=draw(wrench)) for k in range(n)
    ]


cuts = st.lists(st.integers(1, 45), max_size=30)


@PROPS
@given(
    chunks=st.lists(
        st.one_of(
            st.binary(max_size=64),
            st.sampled_from([HEADER, b"\xaa", b"\xaa\x55\x00\x1b", b"\xaa\x55\x00\x1e", VECTOR, VECTOR[:17]]),
        ),
        max_size=25,
    ),
    check=st.sampled_from(CheckMode),
    cut_points=cuts,
)
def test_any_bytes_never_crash_and_chunking_does_not_matter(
    chunks: list[bytes], check: CheckMode, cut_points
) -> None:
    data = b"".join(chunks)
    whole, dec_whole = decode_all(data, check)
    pieces, dec_pieces = decode_all(data, check, cut_points)
    assert pieces == whole
    assert dec_pieces.counters == dec_whole.counters
    assert dec_whole.frames == len(whole) and min(dec_whole.counters.values()) >= 0


@PROPS
@given(frames=frame_runs(), check=st.sampled_from(CheckMode), cut_points=cuts)
def test_valid_stream_cut_anywhere_decodes_to_exactly_those_frames(frames, check, cut_points) -> None:
    out, dec = decode_all(stream(frames, check), check, cut_points)
    assert out == frames
    assert dec.counters | {"frames": 0} == dict.fromkeys(dec.counters, 0)


@PROPS
@given(runs=st.lists(frame_runs(max_size=5), min_size=1, max_size=4), cut_points=cuts)
def test_valid_runs_with_gaps_are_all_emitted_and_gaps_counted(runs, cut_points) -> None:
    frames = [f for run in runs for f in run]
    packages = [f.package for f in frames]
    jumps = [(b - a - 1) % 65536 for a, b in zip(packages, packages[1:], strict=False)]
    assume(len(set(packages)) == len(packages) and 65535 not in jumps)  # no duplicates (tested apart)
    out, dec = decode_all(stream(frames), cuts=cut_points)
    assert out == frames
    assert dec.lost == sum(jumps) and dec.gaps == sum(1 for j in jumps if j)


@st.composite
def noise(draw, min_size: int = 1) -> bytes:
    """Random bytes that do not start with 0xAA (so they never continue a header)."""
    data = draw(st.binary(min_size=min_size, max_size=40))
    if data and data[0] == 0xAA:
        data = b"\x00" + data
    return data


@st.composite
def fake_burst(draw, check: CheckMode, near: int | None = None) -> tuple[bytes, int]:
    """Noise with embedded fake frames (right header, length and check).

    Fake package numbers are random or, when ``near`` is given, close to it, so that only alignment
    can refuse them. Every fake is followed by at least one noise byte: a fake glued to the front of a
    real frame with the preceding package number is indistinguishable from a real frame.
    """
    parts = [draw(noise(min_size=0))]
    n_fakes = draw(st.integers(0, 3))
    numbers = st.integers(0, 65535)
    if near is not None:
        numbers = st.one_of(numbers, st.sampled_from([(near + d) % 65536 for d in (-1, 0, 1, 2)]))
    for _ in range(n_fakes):
        fake = Frame(package=draw(numbers), force_n=draw(wrench), torque_nm=draw(wrench))
        parts += [fake.encode(check), draw(noise())]
    return b"".join(parts), n_fakes


def _damage(draw, raw: bytearray, check: CheckMode, following: int | None) -> None:
    """Apply one damage to a frame's bytes in place; ``following`` is the next byte on the wire."""
    kinds = ["flip", "replace", "delete", "insert"]
    if check is CheckMode.SUM:
        kinds += ["slip_delete", "slip_insert"]
    kind = draw(st.sampled_from(kinds))
    hot = [0, 1, 3, 4, 5, 6, len(raw) - 2, len(raw) - 1]
    at = draw(st.one_of(st.integers(0, len(raw) - 1), st.sampled_from(hot)))
    if kind == "flip":
        raw[at] ^= 1 << draw(st.integers(0, 7))
    elif kind == "replace":
        raw[at] = (raw[at] + draw(st.integers(1, 255))) % 256
    elif kind == "delete":
        del raw[at]
    elif kind == "insert":
        raw.insert(at, draw(st.integers(0, 255)))
    elif kind == "slip_delete" and following is not None:
        # a lost data byte, crafted so the shifted 31-byte window still passes the sum
        del raw[draw(st.integers(7, 29))]
        raw[6] = (raw[6] + following - sum(raw[6:30])) % 256
    elif kind == "slip_insert":
        # a duplicated data byte, crafted so the shifted window still passes the sum
        pos = draw(st.integers(6, 29))
        raw.insert(pos, 0)
        raw[pos] = (raw[30] - sum(raw[6:30])) % 256


@st.composite
def damaged_stream(draw, check: CheckMode) -> tuple[list[Frame], bytes, set[int]]:
    """Valid frames with byte damage (never in two adjacent frames) and fake bursts between frames.

    SUM mode gets one random damage per frame (two can cancel in an 8-bit sum) or a crafted slip
    whose shifted window passes the sum, and no burst right after a damaged frame (a lost byte plus
    a stray byte is a two-byte damage); CRC32 gets up to three random damages and bursts anywhere.
    Returns the frames, the wire bytes and the indices of frames damaged or followed by a burst.
    """
    frames = draw(frame_runs(min_size=3, max_size=14))
    per_frame = 1 if check is CheckMode.SUM else 3
    parts: list[bytes] = []
    touched: set[int] = set()
    previous_damaged = False
    for k, f in enumerate(frames):
        original = f.encode(check)
        raw = bytearray(original)
        damage = not previous_damaged and draw(st.booleans())
        burst = b""
        if k < len(frames) - 1 and not (damage and check is CheckMode.SUM) and draw(st.integers(0, 4)) == 0:
            burst = draw(fake_burst(check, near=f.package))[0]
        following = (burst or (b"\xaa" if k < len(frames) - 1 else b""))[:1]
        if damage:
            for _ in range(draw(st.integers(1, per_frame))):
                _damage(draw, raw, check, following[0] if following else None)
        previous_damaged = bytes(raw) != original
        if previous_damaged or burst:
            touched.add(k)
        parts += [bytes(raw), burst]
    return frames, b"".join(parts), touched


@PROPS
@given(data=st.data(), check=st.sampled_from(CheckMode), cut_points=cuts)
def test_damaged_or_forged_frames_are_never_emitted(data, check: CheckMode, cut_points) -> None:
    frames, raw, touched = data.draw(damaged_stream(check))
    out, dec = decode_all(raw, check, cut_points)
    index = {f.package: k for k, f in enumerate(frames)}
    positions = [index.get(f.package) for f in out]
    assert None not in positions, "a forged package number was emitted"
    assert all(out[i] == frames[p] for i, p in enumerate(positions)), "a damaged frame was emitted"
    assert positions == sorted(set(positions))
    # liveness: a clean frame followed directly by a clean frame is always emitted
    for k in range(len(frames) - 1):
        if k not in touched and k + 1 not in touched:
            assert k in positions, f"clean frame {k} was lost"
    emitted = [o.package for o in out]
    assert dec.lost == sum((b - a - 1) % 65536 for a, b in zip(emitted, emitted[1:], strict=False))


@PROPS
@given(data=st.data(), check=st.sampled_from(CheckMode), cut_points=cuts)
def test_noise_with_embedded_fake_frames_never_becomes_a_sample(data, check: CheckMode, cut_points) -> None:
    raw, n_fakes = data.draw(fake_burst(check))
    out, dec = decode_all(raw, check, cut_points)
    assert out == []
    assert dec.unconfirmed >= n_fakes  # each fake passed its check and was then refused
