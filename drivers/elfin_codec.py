"""Han's Elfin TCP text protocol: request encoding, reply parsing, framing, reply matching, dialects.

Pure code, no I/O (protocols.md §2). Every message is ASCII text, fields joined by ``,`` and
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


# --------------------------------------------------------------------------- dialects


class DialectName(Enum):
    """The two command generations: ``current`` (CPS/HRIF: WayPoint, ReadActPos, ...) and ``legacy``."""

    CURRENT = "current"
    LEGACY = "legacy"

    @classmethod
    def _missing_(cls, value: object) -> DialectName:
        allowed = ", ".join(repr(m.value) for m in cls)
        raise ValueError(f"dialect must be one of {allowed}, got {value!r}")


@dataclass(frozen=True, kw_only=True, slots=True)
class PolledState:
    """One poll's worth of arm state, dialect-independent.

    :param fsm: ``ReadCurFSM`` code, or -1 where the dialect has no FSM (legacy).
    :param ready: the controller accepts a motion command now (StandBy / free to move).
    :param idle: the last motion is finished (not moving, waypoint done).
    """

    joints_deg: tuple[float, ...]
    pose: tuple[float, float, float, float, float, float]
    fsm: int
    moving: bool
    error: bool
    estop: bool
    error_code: int
    ready: bool
    idle: bool


class Dialect:
    """Builds the requests of one command generation and parses its state replies.

    :param robot_id: the ``rbtID`` field (0 on a single-arm controller).
    """

    name: DialectName

    def __init__(self, *, robot_id: int = 0):
        self.robot_id = robot_id

    def __repr__(self) -> str:
        return f"{type(self).__name__}(robot_id={self.robot_id})"

    def req(self, name: str, *params: object) -> Request:
        """A request carrying the robot id, then ``params``."""
        return Request(name, (str(self.robot_id), *(format_token(p) for p in params)))

    # -- power and state control, the same in both generations
    def electrify(self) -> Request:
        return Request("Electrify")

    def start_master(self) -> Request:
        return self.req("StartMaster")

    def power_on(self) -> Request:
        return self.req("GrpPowerOn")

    def reset(self) -> Request:
        return self.req("GrpReset")

    def stop(self) -> Request:
        return self.req("GrpStop")

    def set_override(self, ratio: float) -> Request:
        if not 0.01 <= ratio <= 1.0:
            raise ValueError(f"override ratio must be in [0.01, 1], got {ratio}")
        return self.req("SetOverride", float(ratio))

    # -- generation-specific
    #: index in :meth:`poll_requests` of the request whose reply carries the pose
    pose_index: int = 0

    def poll_requests(self) -> tuple[Request, ...]:
        """One poll's requests: motion flags first, then the pose, so an "idle" poll never shows a
        pose from before the motion ended."""
        raise NotImplementedError

    def parse_poll(self, replies: list[Reply], *, device: str = "elfin") -> PolledState:
        raise NotImplementedError

    def move_linear(
        self, pose: tuple[float, ...], *, ref_joints: tuple[float, ...], speed_mm_s: float, acc_mm_s2: float
    ) -> tuple[Request, ...]:
        raise NotImplementedError

    def move_joint(
        self, pose: tuple[float, ...], *, ref_joints: tuple[float, ...], speed_deg_s: float, acc_deg_s2: float
    ) -> tuple[Request, ...] | None:
        """Joint-interpolated move to a Cartesian pose; None where the generation has none."""
        return None

    def move_relative(
        self, axis: int, distance: float, *, speed_mm_s: float, acc_mm_s2: float
    ) -> tuple[Request, ...] | None:
        """A relative move along one base axis; None: send an absolute move instead."""
        return None


class CurrentDialect(Dialect):
    """CPS/HRIF commands: ``WayPoint`` moves; ``ReadActPos`` + ``ReadRobotState`` + ``ReadCurFSM`` polls.

    :param tcp_name, ucs_name: tool and user frame names sent with every WayPoint.
    """

    name = DialectName.CURRENT
    pose_index = 2

    def __init__(self, *, robot_id: int = 0, tcp_name: str = "TCP", ucs_name: str = "Base"):
        super().__init__(robot_id=robot_id)
        self.tcp_name, self.ucs_name = tcp_name, ucs_name

    def poll_requests(self) -> tuple[Request, ...]:
        return (self.req("ReadRobotState"), self.req("ReadCurFSM"), self.req("ReadActPos"))

    def parse_poll(self, replies: list[Reply], *, device: str = "elfin") -> PolledState:
        st = RobotState.from_reply(replies[0], device=device)
        (fsm,) = parse_ints(replies[1], 1, device=device)
        act = parse_floats(replies[2], 24, device=device)  # J1..J6, X..Rz (base), TCP x..rz, UCS x..rz
        estop = st.emergency_stop or fsm in ESTOP_FSM
        error = st.error or fsm in ERROR_FSM
        return PolledState(
            joints_deg=act[0:6],
            pose=act[6:12],
            fsm=fsm,
            moving=st.moving,
            error=error,
            estop=estop,
            error_code=st.error_code,
            ready=fsm == FSM_STANDBY and not (error or estop or st.moving),
            idle=not st.moving and st.waypoint_done and fsm != FSM_MOVING,
        )

    def waypoint(
        self,
        pose: tuple[float, ...],
        joints: tuple[float, ...],
        *,
        vel: float,
        acc: float,
        linear: bool,
        is_joint: bool = False,
    ) -> Request:
        """``WayPoint,0,X..Rz,J1..J6,tcp,ucs,vel,acc,radius,type,isJoint,isSeek,bit,state,cmdID,;``."""
        return self.req(
            "WayPoint",
            *map(float, pose),
            *map(float, joints),
            self.tcp_name,
            self.ucs_name,
            float(vel),
            float(acc),
            0.0,
            1 if linear else 0,
            is_joint,
            0,
            0,
            0,
            "0",
        )

    def move_linear(self, pose, *, ref_joints, speed_mm_s, acc_mm_s2):
        return (self.waypoint(pose, ref_joints, vel=speed_mm_s, acc=acc_mm_s2, linear=True),)

    def move_joint(self, pose, *, ref_joints, speed_deg_s, acc_deg_s2):
        return (self.waypoint(pose, ref_joints, vel=speed_deg_s, acc=acc_deg_s2, linear=False),)


class LegacyDialect(Dialect):
    """Older commands: ``MoveL`` / ``MoveJ`` / ``MoveRelL``; ``ReadPcsActualPos`` + ``ReadAcsActualPos``
    + ``ReadMoveState`` polls.

    Legacy moves carry no speed: it is set through ``SetOverride`` as a fraction of
    ``full_speed_mm_s`` (the controller's programmed speed at override 1; configure it to match),
    sent just before the move. The acceleration cannot be set. There is no FSM and no e-stop flag:
    an e-stop shows up as ReadMoveState 1025 (error).
    """

    name = DialectName.LEGACY
    pose_index = 1

    def __init__(self, *, robot_id: int = 0, full_speed_mm_s: float = 100.0):
        super().__init__(robot_id=robot_id)
        self.full_speed_mm_s = full_speed_mm_s

    def start_master(self) -> Request:
        return Request("StartMaster")

    def poll_requests(self) -> tuple[Request, ...]:
        return (self.req("ReadMoveState"), self.req("ReadPcsActualPos"), self.req("ReadAcsActualPos"))

    def parse_poll(self, replies: list[Reply], *, device: str = "elfin") -> PolledState:
        (code,) = parse_ints(replies[0], 1, device=device)
        pose = parse_floats(replies[1], 6, device=device)
        joints = parse_floats(replies[2], 6, device=device)
        if code not in (MOVE_FREE, MOVE_MOVING, MOVE_WAITING, MOVE_ERROR):
            raise ElfinProtocolError("ReadMoveState", f"unknown move state {code}", device=device)
        moving = code in (MOVE_MOVING, MOVE_WAITING)
        return PolledState(
            joints_deg=joints,
            pose=pose,
            fsm=-1,
            moving=moving,
            error=code == MOVE_ERROR,
            estop=False,
            error_code=code if code == MOVE_ERROR else 0,
            ready=code == MOVE_FREE,
            idle=code == MOVE_FREE,
        )

    def _override_for(self, speed_mm_s: float) -> Request:
        ratio = speed_mm_s / self.full_speed_mm_s
        if ratio < 0.01:
            raise ValueError(
                f"speed {speed_mm_s} mm/s is below 1 % of full_speed_mm_s={self.full_speed_mm_s}"
            )
        return self.set_override(min(1.0, ratio))

    def move_linear(self, pose, *, ref_joints, speed_mm_s, acc_mm_s2):
        return (self._override_for(speed_mm_s), self.req("MoveL", *map(float, pose)))

    def move_joint_angles(self, joints: tuple[float, ...]) -> Request:
        """``MoveJ,0,j1..j6,;`` (joint angles in deg; the driver does not send it: no box check)."""
        return self.req("MoveJ", *map(float, joints))

    def move_relative(self, axis, distance, *, speed_mm_s, acc_mm_s2):
        direction = 1 if distance >= 0 else 0
        return (
            self._override_for(speed_mm_s),
            self.req("MoveRelL", int(axis), direction, abs(float(distance))),
        )


def make_dialect(
    name: DialectName | str, *, robot_id: int = 0, legacy_full_speed_mm_s: float = 100.0
) -> Dialect:
    """The dialect object for a configured name."""
    if DialectName(name) is DialectName.CURRENT:
        return CurrentDialect(robot_id=robot_id)
    return LegacyDialect(robot_id=robot_id, full_speed_mm_s=legacy_full_speed_mm_s)
