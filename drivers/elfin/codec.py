"""Han's Elfin TCP text protocol: request encoding, reply parsing, framing, reply matching, errors.

Pure code, no I/O (protocols.md §2); the two command generations built on it are
:mod:`drivers.elfin.dialects`. Every message is ASCII text, fields joined by ``,`` and
ended by ``,;``::

    request   Cmd,0,p1,...,pn,;        (0 = robot id; a few power commands carry no id)
    reply     Cmd,OK,v1,...,vn,;
              Cmd,Fail,<code>,;        ("FAIL" also seen: status compared case-insensitively)
              errorcmd,...,;           (the controller does not know the command)

Replies are matched to the one outstanding request by name: a reply that names another command
is an error, never an answer (a public client log shows a ReadRobotState payload returned for
MoveRelL after a desync).

>>> Request("ReadCurFSM", ("0",)).encode()
b'ReadCurFSM,0,;'
>>> Reply.decode(b"ReadCurFSM,OK,33,;").values
('33',)
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from enum import Enum

from drivers.base import DeviceTimeoutError, DriverError

TERMINATOR = b",;"
#: longest frame accepted; a longer run without a terminator is dropped as garbage
MAX_FRAME_BYTES = 4096
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")
_BAD_TOKEN = re.compile(r"[,;\s]")


# --------------------------------------------------------------------------- errors


class ElfinError(DriverError):
    """Base of the Elfin driver's errors."""


class ElfinFailError(ElfinError):
    """The controller answered ``Cmd,Fail,code``: it understood the command and refused it."""

    def __init__(self, command: str, code: int, *, device: str = "elfin"):
        self.command, self.code = command, code
        super().__init__(
            f"{device}: {command} refused by the controller with Fail code {code} "
            "(code table not public; check the FSM with `rig arm state`)"
        )


class ElfinUnknownCommandError(ElfinError):
    """The controller answered ``errorcmd``: it does not know the command (wrong dialect?)."""

    def __init__(self, command: str, *, device: str = "elfin"):
        self.command = command
        super().__init__(
            f"{device}: controller answered errorcmd to {command} (unknown command; "
            "try the other dialect, 'current' or 'legacy')"
        )


class ElfinProtocolError(ElfinError, ValueError):
    """A reply could not be parsed, or does not have the fields its command needs."""

    def __init__(self, command: str, detail: str, *, device: str = "elfin"):
        self.command, self.detail = command, detail
        super().__init__(f"{device}: bad reply to {command}: {detail}")


class ElfinReplyMismatchError(ElfinProtocolError):
    """A reply named another command than the one outstanding: the stream is out of step."""

    def __init__(self, command: str, got: str, *, device: str = "elfin"):
        self.got = got
        super().__init__(
            command, f"reply is for {got!r}, not {command!r} (stream out of step)", device=device
        )


class ElfinTimeoutError(ElfinError, DeviceTimeoutError):
    """No reply to a command within its timeout."""

    def __init__(self, command: str, timeout_s: float, *, device: str = "elfin"):
        self.command, self.timeout_s = command, timeout_s
        super().__init__(
            f"{device}: no reply to {command} within {timeout_s:g} s (controller busy or stalled?)"
        )


# --------------------------------------------------------------------------- tokens


def format_token(value: object) -> str:
    """One request field as text: bools as 1/0, ints as is, floats with up to 6 decimals."""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"cannot send a non-finite number ({value})")
        text = f"{value:.6f}".rstrip("0").rstrip(".")
        return "0" if text in ("-0", "") else text
    if isinstance(value, str):
        if _BAD_TOKEN.search(value):
            raise ValueError(f"field {value!r} contains ',', ';' or whitespace")
        return value
    raise TypeError(f"cannot send a {type(value).__name__} field ({value!r})")


def _text(frame: bytes) -> str:
    """The frame without leading whitespace and without its terminator, as ASCII."""
    body = bytes(frame).lstrip()
    if not body.endswith(TERMINATOR):
        raise ValueError(f"frame does not end with ',;': {_show(frame)}")
    try:
        return body[: -len(TERMINATOR)].decode("ascii")
    except UnicodeDecodeError:
        raise ValueError(f"frame is not ASCII: {_show(frame)}") from None


def _show(frame: bytes, limit: int = 60) -> str:
    text = repr(bytes(frame[:limit]))
    return text + ("..." if len(frame) > limit else "")


# --------------------------------------------------------------------------- frames


@dataclass(frozen=True, slots=True)
class Request:
    """A request ``Name,a1,...,an,;``: ``args`` are the wire fields after the name (robot id first).

    >>> Request.decode(b"GrpReset,0,;")
    Request(name='GrpReset', args=('0',))
    """

    name: str
    args: tuple[str, ...] = ()

    def encode(self) -> bytes:
        if not _NAME.match(self.name):
            raise ValueError(f"bad command name {self.name!r}")
        fields = [self.name, *(format_token(a) for a in self.args)]
        return (",".join(fields)).encode("ascii") + TERMINATOR

    @classmethod
    def decode(cls, frame: bytes) -> Request:
        """Parse one framed request (the simulator's side); ``ValueError`` when malformed."""
        name, *args = _text(frame).split(",")
        if not _NAME.match(name):
            raise ValueError(f"bad command name {name!r}")
        return cls(name, tuple(args))


class ReplyStatus(Enum):
    """What kind of answer a reply is."""

    OK = "OK"
    FAIL = "Fail"
    ERRORCMD = "errorcmd"


@dataclass(frozen=True, slots=True)
class Reply:
    """A reply ``Name,OK,v...,;`` / ``Name,Fail,code,;`` / ``errorcmd,...,;``; ``values`` are text.

    >>> Reply.decode(b"GrpPowerOn,FAIL,20018,;").fail_code
    20018
    """

    name: str
    status: ReplyStatus
    values: tuple[str, ...] = ()

    @classmethod
    def ok(cls, name: str, *values: object) -> Reply:
        return cls(name, ReplyStatus.OK, tuple(format_token(v) for v in values))

    @classmethod
    def fail(cls, name: str, code: int) -> Reply:
        return cls(name, ReplyStatus.FAIL, (str(int(code)),))

    @classmethod
    def errorcmd(cls) -> Reply:
        return cls("errorcmd", ReplyStatus.ERRORCMD, ())

    @property
    def fail_code(self) -> int | None:
        return int(self.values[0]) if self.status is ReplyStatus.FAIL else None

    def encode(self) -> bytes:
        if self.status is ReplyStatus.ERRORCMD:
            fields = ["errorcmd", *self.values]
        else:
            fields = [self.name, self.status.value, *self.values]
        return ",".join(fields).encode("ascii") + TERMINATOR

    @classmethod
    def decode(cls, frame: bytes) -> Reply:
        """Parse one framed reply; ``ValueError`` (with the reason) when malformed."""
        tokens = _text(frame).split(",")
        name = tokens[0]
        if name.lower() == "errorcmd":
            return cls("errorcmd", ReplyStatus.ERRORCMD, tuple(tokens[1:]))
        if not _NAME.match(name):
            raise ValueError(f"bad command name {name!r} in {_show(frame)}")
        if len(tokens) < 2:
            raise ValueError(f"no status field in {_show(frame)}")
        status_text = tokens[1].lower()
        if status_text == "ok":
            return cls(name, ReplyStatus.OK, tuple(tokens[2:]))
        if status_text == "fail":
            if len(tokens) != 3 or not re.fullmatch(r"-?\d+", tokens[2]):
                raise ValueError(f"Fail reply needs one integer code, got {_show(frame)}")
            return cls(name, ReplyStatus.FAIL, (str(int(tokens[2])),))
        raise ValueError(f"status {tokens[1]!r} is neither OK nor Fail in {_show(frame)}")


@dataclass(frozen=True, slots=True)
class MalformedReply:
    """A framed chunk that is not a valid reply; kept so the driver can name it in its error."""

    raw: bytes
    reason: str


@dataclass(frozen=True, slots=True)
class FrameSplit:
    """Result of :func:`split_frame`: ``consumed`` bytes; ``frame`` None means need more or dropped."""

    consumed: int
    frame: bytes | None


def split_frame(buf: bytes | bytearray, *, max_len: int = MAX_FRAME_BYTES) -> FrameSplit:
    """Cut the first ``,;``-terminated frame off ``buf``.

    ``consumed == 0``: no terminator yet, read more. ``consumed > 0`` and ``frame is None``: that
    many bytes of garbage (over ``max_len`` without a terminator) were dropped to resync.
    """
    end = bytes(buf[: max_len + len(TERMINATOR)]).find(TERMINATOR)
    if end < 0:
        return FrameSplit(len(buf), None) if len(buf) > max_len else FrameSplit(0, None)
    stop = end + len(TERMINATOR)
    return FrameSplit(stop, bytes(buf[:stop]))


class ReplyFramer:
    """Reassembles replies from arbitrary TCP reads; counts what it had to throw away.

    >>> f = ReplyFramer()
    >>> f.feed(b"ReadCurFSM,O")
    []
    >>> f.feed(b"K,33,;GrpStop,OK,;")
    [Reply(name='ReadCurFSM', status=<ReplyStatus.OK: 'OK'>, values=('33',)), Reply(name='GrpStop', status=<ReplyStatus.OK: 'OK'>, values=())]
    """

    def __init__(self, *, max_len: int = MAX_FRAME_BYTES):
        self.max_len = max_len
        self._buf = bytearray()
        self.malformed_count = 0
        self.dropped_bytes = 0

    def feed(self, data: bytes) -> list[Reply | MalformedReply]:
        """Add received bytes; return every complete reply (or malformed frame) now available."""
        self._buf += data
        out: list[Reply | MalformedReply] = []
        while True:
            split = split_frame(self._buf, max_len=self.max_len)
            if split.consumed == 0:
                return out
            del self._buf[: split.consumed]
            if split.frame is None:
                self.dropped_bytes += split.consumed
                out.append(MalformedReply(b"", f"{split.consumed} bytes without a ',;' terminator"))
                self.malformed_count += 1
                continue
            if not split.frame.strip(b" \t\r\n"):
                continue
            try:
                out.append(Reply.decode(split.frame))
            except ValueError as exc:
                self.malformed_count += 1
                out.append(MalformedReply(split.frame, str(exc)))

    @property
    def pending_bytes(self) -> int:
        """Bytes received that are not yet a whole frame."""
        return len(self._buf)

    def clear(self) -> None:
        """Forget any partial frame (after a reconnect)."""
        self._buf.clear()


def expect_reply(command: str, item: Reply | MalformedReply, *, device: str = "elfin") -> Reply:
    """The OK reply to ``command``, or the typed error this reply means."""
    if isinstance(item, MalformedReply):
        raise ElfinProtocolError(command, f"malformed reply ({item.reason})", device=device)
    if item.status is ReplyStatus.ERRORCMD:
        raise ElfinUnknownCommandError(command, device=device)
    if item.name != command:
        raise ElfinReplyMismatchError(command, item.name, device=device)
    if item.status is ReplyStatus.FAIL:
        raise ElfinFailError(command, item.fail_code or 0, device=device)
    return item


# --------------------------------------------------------------------------- payloads


def parse_floats(reply: Reply, count: int, *, device: str = "elfin") -> tuple[float, ...]:
    """Exactly ``count`` numbers from an OK reply, else :class:`ElfinProtocolError`."""
    if len(reply.values) != count:
        raise ElfinProtocolError(
            reply.name, f"expected {count} values, got {len(reply.values)}", device=device
        )
    try:
        values = tuple(float(v) for v in reply.values)
    except ValueError:
        raise ElfinProtocolError(
            reply.name, f"non-numeric value in {reply.values!r}", device=device
        ) from None
    if not all(math.isfinite(v) for v in values):
        raise ElfinProtocolError(reply.name, f"non-finite value in {reply.values!r}", device=device)
    return values


def parse_ints(reply: Reply, count: int, *, device: str = "elfin") -> tuple[int, ...]:
    """Exactly ``count`` integers (``"1"`` or ``"1.0"``) from an OK reply."""
    values = parse_floats(reply, count, device=device)
    if any(v != int(v) for v in values):
        raise ElfinProtocolError(reply.name, f"expected integers, got {reply.values!r}", device=device)
    return tuple(int(v) for v in values)


@dataclass(frozen=True, slots=True)
class RobotState:
    """The 13 flags of ``ReadRobotState`` in wire order (SDK docstring)."""

    moving: bool
    enabled: bool
    error: bool
    error_code: int
    error_axis: int
    brake_open: bool
    paused: bool
    emergency_stop: bool
    safety_guard: bool
    electrified: bool
    box_connected: bool
    waypoint_done: bool
    in_position: bool

    def values(self) -> tuple[int, ...]:
        return tuple(int(getattr(self, f)) for f in self.__slots__)

    @classmethod
    def from_reply(cls, reply: Reply, *, device: str = "elfin") -> RobotState:
        v = parse_ints(reply, 13, device=device)
        return cls(bool(v[0]), bool(v[1]), bool(v[2]), v[3], v[4], *(bool(x) for x in v[5:]))


#: FSM codes (protocols.md §2.3) the driver treats as an e-stop and as an error.
FSM_STANDBY, FSM_MOVING, FSM_ERROR, FSM_ESTOP, FSM_DISABLE = 33, 25, 22, 5, 24
ESTOP_FSM = frozenset({4, 5})
ERROR_FSM = frozenset({2, 9, 10, 16, 17, 20, 21, 22, 40})
#: ReadMoveState codes of the legacy API
MOVE_FREE, MOVE_MOVING, MOVE_WAITING, MOVE_ERROR = 0, 1009, 1013, 1025
AXES = ("x", "y", "z", "rx", "ry", "rz")
