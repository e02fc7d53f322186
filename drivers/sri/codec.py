"""Wire codec for the SRI M8128 / M8126 F/T interface box (M3815A1 sensor): pure, no I/O.

Three things live here, each a frozen record with ``encode()``/``decode()`` mirroring each other:
:class:`Command` (``AT+...`` lines host → box), :class:`Ack` (``ACK+...$OK`` lines box → host) and
:class:`Frame` (the binary data package). :class:`AckScanner` finds ACK lines among stray bytes.
The incremental stream decoder, which turns bytes cut at arbitrary points into confirmed frames, is
:class:`~drivers.sri.decoder.FrameDecoder`.
Protocol facts and their sources: ``shared/specs/protocols.md`` §1.

>>> frame = Frame.decode(bytes.fromhex(
...     "AA55001BD1EB41A3A43ECAD1B43F360612BE6A6F833B240256BB00EA3C378B"))
>>> frame.package, round(frame.force_n[1], 4), round(frame.torque_nm[2], 7)
(53739, 1.4127, 1.13e-05)
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from enum import Enum

HEADER = b"\xaa\x55"
PACKAGE_MODULUS = 1 << 16  # the package number is a uint16 and rolls 65535 → 0
ACK_PREFIX = b"ACK+"  # how every reply line of the box begins
CHANNELS = ("A01", "A02", "A03", "A04", "A05", "A06")
MAX_WMA_TAPS = 16  # manual: "WMA:p1,...,pn, n < 17"

_HEAD = struct.Struct(">2sHH")  # header, length, package number
_VALUES = struct.Struct("<6f")
_CRC = struct.Struct("<I")


class CodecError(ValueError):
    """Bytes or fields that do not form a valid record (strict ``decode``/``encode`` only)."""


class CheckMode(Enum):
    """Data check of a binary frame (``AT+DCKMD``): 1-byte sum or CRC32 of the 24 data bytes."""

    SUM = "SUM"
    CRC32 = "CRC32"

    @classmethod
    def _missing_(cls, value: object) -> CheckMode | None:
        if isinstance(value, str):
            for member in cls:
                if member.value == value.strip().upper():
                    return member
        return None

    @property
    def check_size(self) -> int:
        """Bytes of check value at the end of a frame."""
        return 1 if self is CheckMode.SUM else 4

    @property
    def length_field(self) -> int:
        """Value of the length field: bytes after it (package 2 + data 24 + check)."""
        return 2 + 24 + self.check_size

    @property
    def frame_size(self) -> int:
        """Total bytes of one frame on the wire."""
        return 4 + self.length_field

    def check_value(self, data: bytes | bytearray | memoryview) -> bytes:
        """Check bytes for the 24 data bytes (the package number is not covered, per SRI)."""
        if self is CheckMode.SUM:
            return bytes((sum(data) & 0xFF,))
        return _CRC.pack(zlib.crc32(data) & 0xFFFFFFFF)


def max_frame_rate_hz(baud: int, check: CheckMode = CheckMode.SUM) -> float:
    """Most frames/s an 8N1 link carries: 10 bit times per byte (371.6 at 115200 with SUM)."""
    return baud / (10 * check.frame_size)


# --------------------------------------------------------------------------- ASCII commands


@dataclass(frozen=True, kw_only=True, slots=True)
class Command:
    """One host → box command line: ``AT+<name>[=<params>]\\r\\n``.

    :param name: command name without ``AT+`` (``"SMPF"``, ``"GSD"``, ...).
    :param params: text after ``=`` (``"1000"``, ``"STOP"``, ``"?"``), or None for a bare command.

    >>> Command(name="SMPF", params="1000").encode()
    b'AT+SMPF=1000\\r\\n'
    >>> Command.decode(b"AT+GSD\\r\\n")
    Command(name='GSD', params=None)
    """

    name: str
    params: str | None = None

    def encode(self) -> bytes:
        """The command line as sent, with CR LF."""
        if not self.name.isalnum() or not self.name.isascii():
            raise CodecError(f"command name must be ASCII letters/digits, got {self.name!r}")
        if self.params is not None and (not self.params.isascii() or any(c in self.params for c in "\r\n")):
            raise CodecError(f"AT+{self.name}: params must be one line of ASCII, got {self.params!r}")
        text = f"AT+{self.name}" if self.params is None else f"AT+{self.name}={self.params}"
        return text.encode("ascii") + b"\r\n"

    @classmethod
    def decode(cls, line: bytes) -> Command:
        """Parse one line (with or without CR LF); :class:`CodecError` if it is not ``AT+...``."""
        text = _ascii_line(line)
        if not text.upper().startswith("AT+") or len(text) < 4:
            raise CodecError(f"not an AT+ command: {line[:40]!r}")
        body = text[3:]
        name, sep, params = body.partition("=")
        return cls(name=name.upper(), params=params if sep else None)

    def __str__(self) -> str:
        return self.encode().decode("ascii").strip()


@dataclass(frozen=True, kw_only=True, slots=True)
class Ack:
    """One box → host reply line: ``ACK+<name>=<params>$<status>\\r\\n``, status ``OK`` on success.

    The error form is not documented publicly; anything but ``$OK`` counts as refused.

    >>> Ack.decode(b"ACK+SMPF=1000$OK\\r\\n")
    Ack(name='SMPF', params='1000', status='OK')
    """

    name: str
    params: str | None = None
    status: str = "OK"

    @property
    def ok(self) -> bool:
        """True when the box accepted the command."""
        return self.status.upper() == "OK"

    def encode(self) -> bytes:
        """The reply line as the box sends it."""
        text = f"ACK+{self.name}" if self.params is None else f"ACK+{self.name}={self.params}"
        return f"{text}${self.status}\r\n".encode("ascii")

    @classmethod
    def decode(cls, line: bytes) -> Ack:
        """Parse one line; :class:`CodecError` if it does not start with ``ACK+``."""
        text = _ascii_line(line)
        if not text.startswith("ACK+"):
            raise CodecError(f"not an ACK+ line: {line[:40]!r}")
        body, dollar, status = text[4:].rpartition("$")
        if not dollar:
            body, status = text[4:], ""
        name, sep, params = body.partition("=")
        return cls(name=name.upper(), params=params if sep else None, status=status)

    def __str__(self) -> str:
        return self.encode().decode("ascii").strip()


def _ascii_line(line: bytes) -> str:
    try:
        return bytes(line).decode("ascii").strip("\r\n")
    except UnicodeDecodeError:
        raise CodecError(f"line is not ASCII: {bytes(line)[:40]!r}") from None


class AckScanner:
    """Finds ``ACK+...\\r\\n`` lines in a byte stream that may also carry frames or noise; never raises.

    Bytes that are not part of an ACK line are counted in :attr:`other_bytes` (for error messages).
    """

    MAX_LINE = 256

    def __init__(self) -> None:
        self._buf = bytearray()
        self.other_bytes = 0
        self.sample = b""  # the first few stray bytes, for error messages

    def feed(self, data: bytes) -> list[Ack]:
        """Add bytes; return the ACK lines completed by them, in order."""
        self._buf += data
        acks: list[Ack] = []
        while True:
            start = self._buf.find(ACK_PREFIX)
            if start < 0:
                keep = _partial_suffix(self._buf, ACK_PREFIX)
                self._stray(len(self._buf) - keep)
                break
            self._stray(start)
            end = self._buf.find(b"\r\n", 4)
            again = self._buf.find(ACK_PREFIX, len(ACK_PREFIX))
            if again >= 0 and (end < 0 or again < end):
                self._stray(again)  # a broken line followed by a new ACK+
                continue
            if end < 0:
                if len(self._buf) > self.MAX_LINE:
                    self._stray(4)
                    continue
                break
            line = bytes(self._buf[: end + 2])
            del self._buf[: end + 2]
            try:
                acks.append(Ack.decode(line))
            except CodecError:
                self.other_bytes += len(line)
        return acks

    def _stray(self, n: int) -> None:
        if n <= 0:
            return
        if len(self.sample) < 16:
            self.sample += bytes(self._buf[: 16 - len(self.sample)][:n])
        self.other_bytes += n
        del self._buf[:n]


def _partial_suffix(buf: bytearray, token: bytes) -> int:
    """Length of the longest tail of ``buf`` that is a proper prefix of ``token``."""
    for n in range(min(len(token) - 1, len(buf)), 0, -1):
        if buf[-n:] == token[:n]:
            return n
    return 0


# --------------------------------------------------------------------------- upload format


@dataclass(frozen=True, kw_only=True, slots=True)
class UploadFormat:
    """Parameters of ``AT+SGDM``: channels, unit, points per channel and the WMA filter.

    Only the layout this codec decodes is allowed: all six channels in order, ``E`` (calibrated
    floats in N and N·m; ``C`` raw AD counts need the calibration sheet) and one point per channel.
    ``wma_weights`` are the weighted-moving-average taps; ``(1,)`` means no filtering.

    >>> UploadFormat(wma_weights=(1, 2, 1)).encode()
    '(A01,A02,A03,A04,A05,A06);E;1;(WMA:1,2,1)'
    """

    channels: tuple[str, ...] = CHANNELS
    unit: str = "E"
    points: int = 1
    wma_weights: tuple[int, ...] = (1,)

    def __post_init__(self) -> None:
        if tuple(self.channels) != CHANNELS:
            raise CodecError(f"UploadFormat.channels must be {CHANNELS}, got {self.channels!r}")
        if self.unit != "E":
            raise CodecError(
                f"UploadFormat.unit must be one of {{'E'}} (calibrated N, N·m), got {self.unit!r}"
            )
        if self.points != 1:
            raise CodecError(f"UploadFormat.points must be one of {{1}}, got {self.points!r}")
        weights = self.wma_weights
        if not 1 <= len(weights) <= MAX_WMA_TAPS or any(not isinstance(w, int) or w < 1 for w in weights):
            raise CodecError(
                f"UploadFormat.wma_weights must be 1..{MAX_WMA_TAPS} positive integers, got {weights!r}"
            )

    def encode(self) -> str:
        """The ``AT+SGDM=`` parameter text."""
        taps = ",".join(str(w) for w in self.wma_weights)
        return f"({','.join(self.channels)});{self.unit};{self.points};(WMA:{taps})"

    @classmethod
    def decode(cls, params: str) -> UploadFormat:
        """Parse ``AT+SGDM=`` parameter text; :class:`CodecError` if malformed or unsupported."""
        parts = params.strip().split(";")
        try:
            channels_text, unit, points, filt = parts
            if not (channels_text.startswith("(") and channels_text.endswith(")")):
                raise ValueError
            if not (filt.upper().startswith("(WMA:") and filt.endswith(")")):
                raise ValueError
            channels = tuple(c.strip().upper() for c in channels_text[1:-1].split(","))
            weights = tuple(int(w) for w in filt[5:-1].split(","))
            return cls(channels=channels, unit=unit.strip().upper(), points=int(points), wma_weights=weights)
        except ValueError as exc:
            if isinstance(exc, CodecError):
                raise
            raise CodecError(f"bad SGDM parameters {params!r}: expected (A01,...,A06);E;1;(WMA:1)") from None


# --------------------------------------------------------------------------- binary frame


@dataclass(frozen=True, kw_only=True, slots=True)
class Frame:
    """One data package as streamed by ``AT+GSD`` and returned by ``AT+GOD`` (upload format ``E``).

    Byte layout (SUM check, 31 bytes; CRC32 check, 34 bytes)::

        offset  size  field
        0       2     header 0xAA 0x55
        2       2     length = bytes after this field: 27 (SUM) / 30 (CRC32), big-endian uint16
        4       2     package number, big-endian uint16, rolls 65535 → 0
        6       24    Fx, Fy, Fz (N), Mx, My, Mz (N·m): 6 × float32 little-endian
        30      1|4   SUM: (sum of the 24 data bytes) & 0xFF
                      CRC32: zlib.crc32 of the 24 data bytes, little-endian (unconfirmed by SRI)

    The package number is *not* covered by the check; :class:`~drivers.sri.decoder.FrameDecoder`
    confirms it by sequence.

    :param package: package number 0..65535.
    :param force_n: (Fx, Fy, Fz) in N.
    :param torque_nm: (Mx, My, Mz) in N·m.
    """

    package: int
    force_n: tuple[float, float, float]
    torque_nm: tuple[float, float, float]

    def encode(self, check: CheckMode = CheckMode.SUM) -> bytes:
        """The frame's wire bytes in the given check mode."""
        if not 0 <= self.package < PACKAGE_MODULUS:
            raise CodecError(f"Frame.package must be 0..65535, got {self.package!r}")
        try:
            data = _VALUES.pack(*self.force_n, *self.torque_nm)
        except (struct.error, TypeError, OverflowError) as exc:
            raise CodecError(f"Frame values must be 3 + 3 float32-range numbers ({exc})") from None
        return _HEAD.pack(HEADER, check.length_field, self.package) + data + check.check_value(data)

    def payload(self) -> bytes:
        """The 24 data bytes (six float32), the inverse of :meth:`from_payload`."""
        return _VALUES.pack(*self.force_n, *self.torque_nm)

    @classmethod
    def decode(cls, data: bytes, check: CheckMode = CheckMode.SUM) -> Frame:
        """Parse exactly one frame (no leading or trailing bytes); :class:`CodecError` if invalid."""
        data = bytes(data)
        if len(data) != check.frame_size:
            raise CodecError(f"a {check.value} frame is {check.frame_size} bytes, got {len(data)}")
        header, length, package = _HEAD.unpack_from(data)
        if header != HEADER:
            raise CodecError(f"bad header {header.hex(' ')}, expected aa 55")
        if length != check.length_field:
            raise CodecError(f"bad length field {length}, expected {check.length_field} for {check.value}")
        payload = data[6:30]
        if data[30:] != check.check_value(payload):
            raise CodecError(f"{check.value} check failed on package {package}")
        return cls.from_payload(package, payload)

    @classmethod
    def from_payload(cls, package: int, payload: bytes | bytearray | memoryview, offset: int = 0) -> Frame:
        """The frame whose 24 data bytes start at ``offset``, unchecked: the stream decoder's fast path."""
        v = _VALUES.unpack_from(payload, offset)
        return cls(package=package, force_n=(v[0], v[1], v[2]), torque_nm=(v[3], v[4], v[5]))
