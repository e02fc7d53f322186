"""The Elfin's two command generations as dialect objects: which requests to send, how to read replies.

``current`` (CPS/HRIF: ``WayPoint`` moves, ``ReadRobotState`` + ``ReadCurFSM`` + ``ReadActPos`` polls)
and ``legacy`` (``MoveL`` / ``MoveJ`` / ``MoveRelL`` moves with speed set through ``SetOverride``,
``ReadMoveState`` + ``ReadPcsActualPos`` + ``ReadAcsActualPos`` polls), protocols.md §2. The wire
format they build on (requests, replies, framing, errors) is :mod:`drivers.elfin.codec`; pure, no I/O.

>>> override, move = make_dialect("legacy").move_linear(
...     (1, 2, 3, 0, 0, 0), ref_joints=(), speed_mm_s=50, acc_mm_s2=0)
>>> override.encode(), move.encode()
(b'SetOverride,0,0.5,;', b'MoveL,0,1,2,3,0,0,0,;')
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from drivers.elfin.codec import (
    ERROR_FSM,
    ESTOP_FSM,
    FSM_MOVING,
    FSM_STANDBY,
    MOVE_ERROR,
    MOVE_FREE,
    MOVE_MOVING,
    MOVE_WAITING,
    ElfinProtocolError,
    Reply,
    Request,
    RobotState,
    format_token,
    parse_floats,
    parse_ints,
)

__all__ = ["CurrentDialect", "Dialect", "DialectName", "LegacyDialect", "PolledState", "make_dialect"]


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
    #: whether the generation has the streaming servo mode (StartServo, PushServoP)
    has_servo: bool = False

    def start_servo(self, period_s: float, lookahead_s: float) -> Request:
        """``StartServo,0,servoTime,lookaheadTime,;`` (s): enter servo mode at a fixed update period."""
        if not self.has_servo:
            raise ValueError(f"the {self.name.value} dialect has no servo mode")
        return self.req("StartServo", float(period_s), float(lookahead_s))

    def push_servo_pose(self, pose: tuple[float, ...]) -> Request:
        """``PushServoP,0,X,Y,Z,Rx,Ry,Rz,<ucs 6>,<tcp 6>,;``: a set-point; both frames sent as zeros."""
        if not self.has_servo:
            raise ValueError(f"the {self.name.value} dialect has no servo mode")
        return self.req("PushServoP", *map(float, pose), *([0.0] * 12))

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
    has_servo = True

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
