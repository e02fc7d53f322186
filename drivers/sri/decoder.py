"""Incremental, resynchronising decoder of the SRI M8128 binary frame stream: pure, no I/O.

:class:`FrameDecoder` turns bytes cut at arbitrary points (serial or TCP reads) into *confirmed*
:class:`~drivers.sri.codec.Frame` records, hunting for ``0xAA 0x55`` after garbage and counting
check failures, resyncs and package-number gaps. The frame layout itself is in :mod:`drivers.sri.codec`.

>>> frames = [Frame(package=p, force_n=(0.0, 0.0, -3.0), torque_nm=(0.0, 0.0, 0.0)) for p in (7, 8)]
>>> dec = FrameDecoder()
>>> [f.package for f in dec.feed(b"?" + b"".join(f.encode() for f in frames))], dec.skipped_bytes
([7], 1)
"""

from __future__ import annotations

import struct
import zlib
from bisect import bisect_left
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

from drivers.sri.codec import ACK_PREFIX, HEADER, PACKAGE_MODULUS, CheckMode, Frame

__all__ = ["FrameDecoder", "Received"]

_CRC = struct.Struct("<I")  # the CRC32 check value as Frame lays it out (little-endian uint32)


class Received(NamedTuple):
    """A confirmed frame and the host time of the feed that delivered its last byte."""

    frame: Frame
    t_ns: int


@dataclass(slots=True)
class _Candidate:
    frame: Frame
    start: int  # absolute stream offsets
    end: int
    backed: bool  # the previous emitted frame ends at start and continues into this package number


class FrameDecoder:
    """Incremental, resynchronising frame decoder; ``feed`` never raises on any input.

    A frame is emitted only when it is *confirmed*, so that noise or a damaged frame never becomes a
    sample even though a 1-byte sum lets 1 in 256 random frames through and the package number is
    not covered by the check at all. A frame (right header, length and check) is confirmed when

    * **forward**: a valid frame starts right at its end and carries the next package number, or
    * **backward**: it starts right at the end of the last emitted frame, carries the next package
      number, and the next frame's header and length (4 bytes) follow right after it.

    Both rules demand the next header at the frame's end, which rejects frames shifted by a lost or
    duplicated byte; both demand package continuity between two adjacent valid frames, which rejects
    a damaged package number. :meth:`flush` (end of stream, stall) also releases a last frame backed
    by its predecessor, and so does the stream's end that the box was told of: with ``ending`` set
    (after ``AT+GSD=STOP``, whose ``ACK+`` reply line follows the last frame) such a frame followed
    right away by ``ACK+`` is released, not dropped.

    What still gets through: two adjacent frames whose package numbers are damaged consistently, and,
    in SUM mode only, a frame damaged in two bytes (or losing one byte and gaining a stray one) whose
    sum happens to match, 1 in 256 such frames; CRC32 mode (``AT+DCKMD=CRC32``) closes the latter.

    Counters: ``frames`` emitted, ``bad_frames`` (header and length right, check wrong),
    ``unconfirmed`` (valid check but not confirmed), ``resyncs`` (times alignment was lost),
    ``skipped_bytes``, ``gaps`` and ``lost`` (package-number jumps between emitted frames, modulo
    65536), ``duplicates`` (repeated package number, not emitted).

    >>> dec = FrameDecoder()
    >>> stream = b"".join(Frame(package=p, force_n=(1.0, 2.0, 3.0), torque_nm=(0.0, 0.0, 0.5)).encode()
    ...                   for p in (65534, 65535, 0))
    >>> [f.package for f in dec.feed(b"junk" + stream[:40])], [f.package for f in dec.feed(stream[40:])]
    ([], [65534, 65535])
    >>> [f.package for f in dec.flush()], dec.lost
    ([0], 0)
    """

    def __init__(self, check: CheckMode = CheckMode.SUM):
        self.check = check
        self._size = check.frame_size
        self._head4 = HEADER + check.length_field.to_bytes(2, "big")  # header + length field
        self._sum = check is CheckMode.SUM
        self.frames = 0
        self.bad_frames = 0
        self.unconfirmed = 0
        self.resyncs = 0
        self.skipped_bytes = 0
        self.gaps = 0
        self.lost = 0
        self.duplicates = 0
        self.internal_errors = 0
        self.last_package: int | None = None
        self.ending = False
        self.reset()

    def reset(self) -> None:
        """Drop buffered bytes and pending frames (after a reconnect); counters and last package stay."""
        self._buf = bytearray()
        self._base = 0  # absolute offset of _buf[0]
        self._pos = 0  # absolute hunting position
        self._pend: _Candidate | None = None
        self._last_end = -1  # absolute end of the last emitted frame
        self._aligned = False
        self._chunks: deque[tuple[int, int]] = deque()  # (absolute end, t_ns) of fed pieces

    @property
    def counters(self) -> dict[str, int]:
        """All counters by name."""
        names = (
            "frames",
            "bad_frames",
            "unconfirmed",
            "resyncs",
            "skipped_bytes",
            "gaps",
            "lost",
            "duplicates",
            "internal_errors",
        )
        return {name: getattr(self, name) for name in names}

    def feed(self, data: bytes) -> list[Frame]:
        """Add bytes (any split); return the frames they confirm, in stream order."""
        return [r.frame for r in self.feed_timed(data, 0)]

    def feed_timed(self, data: bytes, t_ns: int) -> list[Received]:
        """Like :meth:`feed`, stamping each frame with the ``t_ns`` of the call that delivered its end."""
        try:
            return self._feed(bytes(data), t_ns)
        except Exception:  # noqa: BLE001 - a decoder bug must not kill acquisition; counted, tests assert 0
            self.internal_errors += 1
            self.reset()
            return []

    def flush(self) -> list[Frame]:
        """End of stream: release a last frame backed by its predecessor; drop the rest."""
        return [r.frame for r in self.flush_timed()]

    def flush_timed(self) -> list[Received]:
        """Like :meth:`flush`, with receive times."""
        out: list[Received] = []
        pend = self._pend
        if pend is not None and pend.backed:
            tail = self._buf[pend.end - self._base :]
            if self._head4.startswith(bytes(tail[:4])):
                self._emit(pend, out)
                self._pend = None
        if self._pend is not None:
            self.unconfirmed += 1
        self.skipped_bytes += max(0, self._base + len(self._buf) - max(self._pos, self._last_end))
        self.reset()
        return out

    # -- internals
    def _feed(self, data: bytes, t_ns: int) -> list[Received]:
        buf = self._buf
        buf += data
        self._chunks.append((self._base + len(buf), t_ns))
        out: list[Received] = []
        size = self._size
        head4 = self._head4
        while True:
            base = self._base
            avail_end = base + len(buf)
            pend = self._pend
            if pend is not None:
                e = pend.end - base
                tail = avail_end - pend.end
                if tail < 4:
                    after = bytes(buf[e : e + tail])
                    if tail and not head4.startswith(after) and not (self.ending and ACK_PREFIX.startswith(after)):
                        self._drop(pend)
                        continue
                    break
                if buf[e : e + 4] != head4:
                    self._end_or_drop(pend, bytes(buf[e : e + 4]), out)
                    continue
                if pend.backed:
                    self._emit(pend, out)
                    self._pend = None
                    self._pos = pend.end
                    continue
                if tail < size:
                    break
                nxt = self._parse(e)
                if nxt is not None and nxt.package == (pend.frame.package + 1) % PACKAGE_MODULUS:
                    self._emit(pend, out)
                    self._pend = _Candidate(nxt, pend.end, pend.end + size, True)
                    continue
                self._drop(pend)
                continue
            # hunting
            i = self._pos - base
            j = buf.find(HEADER, i)
            if j < 0:
                keep = 1 if buf and buf[-1] == 0xAA else 0
                self._skip(len(buf) - keep - i)
                self._pos = avail_end - keep
                break
            self._skip(j - i)
            self._pos = base + j
            if len(buf) - j < 4:
                break
            if buf[j : j + 4] != head4:
                self._skip(1)
                self._pos += 1
                continue
            if len(buf) - j < size:
                break
            frame = self._parse(j)
            if frame is None:
                self.bad_frames += 1
                self._lose_alignment()
                self._skip(1)
                self._pos += 1
                continue
            start = base + j
            backed = (
                start == self._last_end
                and self.last_package is not None
                and frame.package == (self.last_package + 1) % PACKAGE_MODULUS
            )
            self._pend = _Candidate(frame, start, start + size, backed)
        self._compact()
        return out

    def _parse(self, j: int) -> Frame | None:
        """The frame at buffer index ``j`` (header, length and bounds already checked), or None."""
        buf = self._buf
        if self._sum:
            if sum(buf[j + 6 : j + 30]) & 0xFF != buf[j + 30]:
                return None
        elif zlib.crc32(buf[j + 6 : j + 30]) != _CRC.unpack_from(buf, j + 30)[0]:
            return None
        return Frame.from_payload((buf[j + 4] << 8) | buf[j + 5], buf, j + 6)

    def _emit(self, cand: _Candidate, out: list[Received]) -> None:
        package = cand.frame.package
        last = self.last_package
        self._last_end = cand.end
        self._aligned = True
        if last is not None:
            jump = (package - last - 1) % PACKAGE_MODULUS
            if jump == PACKAGE_MODULUS - 1:
                self.duplicates += 1
                return
            if jump:
                self.gaps += 1
                self.lost += jump
        self.last_package = package
        self.frames += 1
        out.append(Received(cand.frame, self._time_of(cand.end)))

    def _end_or_drop(self, cand: _Candidate, after: bytes, out: list[Received]) -> None:
        """No header after ``cand``: the stream's last frame when it is ``ending``, ``cand`` is backed and
        the stop's reply line follows it."""
        if self.ending and cand.backed and after == ACK_PREFIX:
            self._emit(cand, out)
            self._pend = None
            self._pos = cand.end
        else:
            self._drop(cand)

    def _drop(self, cand: _Candidate) -> None:
        self.unconfirmed += 1
        self._lose_alignment()
        self._pend = None
        self._pos = cand.start + 1
        self.skipped_bytes += 1

    def _lose_alignment(self) -> None:
        if self._aligned:
            self._aligned = False
            self.resyncs += 1

    def _skip(self, n: int) -> None:
        if n > 0:
            self.skipped_bytes += n
            self._lose_alignment()

    def _time_of(self, end: int) -> int:
        chunks = self._chunks
        if len(chunks) == 1 or chunks[-2][0] < end:  # usual case: the frame ended in the latest piece
            return chunks[-1][1]
        k = bisect_left(chunks, end, key=lambda c: c[0])
        return chunks[min(k, len(chunks) - 1)][1]

    def _compact(self) -> None:
        keep_from = self._pos if self._pend is None else min(self._pos, self._pend.start)
        cut = keep_from - self._base  # at most a pending frame and the bytes after it are kept
        if cut > 0:
            del self._buf[:cut]
            self._base += cut
        chunks = self._chunks
        while len(chunks) > 1 and chunks[0][0] <= self._base:
            chunks.popleft()
