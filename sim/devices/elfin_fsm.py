"""The Elfin controller's state machine and motion model, as the simulator runs it: no I/O, no event loop.

FSM codes (protocols.md §2.3): power-up Blackout48V 7 → Electrifying 8 → ControllerDisconnect 14
→ Disable 24 → Enabling 23 → StandBy 33; Moving 25; Error 22; EmergencyStop 5; Reseting 19.
Commands in the wrong state raise :class:`RefusedError` with a :class:`FailCode`; moves follow
trapezoidal-velocity lines in wall time (:class:`~sim.trajectory.TrapezoidalMove`).

Joints come from the Elfin 3's published kinematics (:mod:`drivers.elfin.kinematics`) through the
arm's place on the bench (:class:`~drivers.elfin.reach.ArmMount`): poses on the wire are bench-frame
poses, joint values are what the arm's joints would read there, and both agree to 1e-6 in every
``ReadActPos``. Linear moves to a pose the arm cannot reach are refused (``UNREACHABLE``); joint
moves interpolate the joints. Servo mode (``StartServo``, ``PushServoP``/``PushServoJ``) is added by
:class:`~sim.devices.elfin_servo.ServoController`. :class:`~sim.devices.elfin.ElfinSimulator` serves this
controller over TCP.

>>> arm = ElfinController(ElfinSimConfig(powered=True))
>>> arm.fsm, arm.pose
(33, (0.0, 0.0, 185.0, 0.0, 0.0, 0.0))
>>> arm.inject_estop()
>>> arm.fsm, arm.estop_signal
(5, True)
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import numpy as np

from drivers.elfin.codec import (
    FSM_DISABLE,
    FSM_ERROR,
    FSM_ESTOP,
    FSM_MOVING,
    FSM_STANDBY,
    MOVE_ERROR,
    MOVE_FREE,
    MOVE_MOVING,
    MOVE_WAITING,
)
from drivers.elfin.dialects import DialectName
from drivers.elfin.kinematics import LOWER_RAD, UPPER_RAD, UnreachableError
from drivers.elfin.reach import READY_DEG, SIM_MOUNT, ArmMount
from sim.trajectory import TrapezoidalMove

__all__ = ["ElfinController", "ElfinSimConfig", "FailCode", "RefusedError"]


Pose = tuple[float, float, float, float, float, float]
FSM_BLACKOUT, FSM_ELECTRIFYING, FSM_NO_MASTER, FSM_CONNECTING, FSM_ENABLING, FSM_RESETTING = (
    7,
    8,
    14,
    15,
    23,
    19,
)


class FailCode(IntEnum):
    """Fail codes the simulator sends. Chosen here: the controller's table is not public (§2.4)."""

    NOT_READY = 20018  # the code seen for MoveRelL while not ready; used for every wrong-state refusal
    FORMAT = 39500  # wrong field count (REC_FormatError)
    PARAM = 39501  # a field is not a number or out of range (REC_ParamError)
    ROBOT_NOT_EXIST = 39502  # rbtID other than 0 (REC_RobotNotExist)
    ESTOP_ACTIVE = 39510  # GrpReset while the e-stop button is still pressed
    UNREACHABLE = 39520  # the target is out of reach or breaks a joint limit
    NOT_IN_SERVO = 40014  # a push outside servo mode (40014 is the manual's PushServoJ failure example)
    SERVO_STEP = 39521  # a push further from the last set-point than the servo step limits allow


@dataclass(frozen=True, kw_only=True)
class ElfinSimConfig:
    """Simulator settings.

    :param host, port: where to listen; port 0 picks a free one (see ``ElfinSimulator.address``).
    :param dialect: answer only this command generation; None answers both.
    :param home_pose: flange pose at start (mm, deg); the default is the phantom's home.
    :param mount: where the arm stands in the bench frame (the frame of the poses on the wire).
    :param ready_joints_deg: a posture on the branch the arm works in; the home joints are solved from it.
    :param powered: start in StandBy instead of Blackout48V (skips the power-up sequence).
    :param electrify_s, start_master_s, enable_s, reset_s: durations of the power and reset steps
        (the real Electrify takes ~44 s).
    :param tick_hz: rate of trajectory updates and ``flange_sink`` calls.
    :param legacy_full_speed_mm_s, legacy_acc_mm_s2, legacy_joint_speed_deg_s: speeds of legacy
        moves at override 1 (they carry no speed of their own).
    :param servo_watchdog_s: servo mode ends (the arm stops, FSM back to StandBy) when no push
        arrives for this long. The real controller's behaviour is not public; this is a guess.
    :param servo_max_speed_mm_s, servo_max_joint_speed_deg_s: the largest step a push may ask,
        per servo period (the URDF's joint velocity limit is 1.57 rad/s = 90 deg/s).
    """

    host: str = "127.0.0.1"
    port: int = 0
    dialect: DialectName | None = None
    home_pose: Pose = (0.0, 0.0, 185.0, 0.0, 0.0, 0.0)
    mount: ArmMount = SIM_MOUNT
    ready_joints_deg: tuple[float, ...] = READY_DEG
    powered: bool = False
    electrify_s: float = 0.05
    start_master_s: float = 0.02
    enable_s: float = 0.05
    reset_s: float = 0.02
    tick_hz: float = 250.0
    legacy_full_speed_mm_s: float = 100.0
    legacy_acc_mm_s2: float = 500.0
    legacy_joint_speed_deg_s: float = 30.0
    servo_watchdog_s: float = 0.2
    servo_max_speed_mm_s: float = 250.0
    servo_max_joint_speed_deg_s: float = 90.0

    def __post_init__(self) -> None:
        if self.dialect is not None:
            object.__setattr__(self, "dialect", DialectName(self.dialect))
        if len(self.home_pose) != 6 or len(self.ready_joints_deg) != 6:
            raise ValueError(
                f"home_pose and ready_joints_deg need 6 values, got {self.home_pose}, {self.ready_joints_deg}"
            )
        if not 0 <= self.port < 65536:
            raise ValueError(f"port must be in 0..65535, got {self.port}")
        for name in ("electrify_s", "start_master_s", "enable_s", "reset_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.tick_hz <= 0:
            raise ValueError(f"tick_hz must be > 0, got {self.tick_hz}")
        for name in ("servo_watchdog_s", "servo_max_speed_mm_s", "servo_max_joint_speed_deg_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


class RefusedError(Exception):
    """The controller refuses a command (wrong state, bad field); the simulator replies ``Cmd,Fail,code``."""

    def __init__(self, code: FailCode):
        self.code = code


class _PowerStep(NamedTuple):
    duration_s: float
    fsm_after: int


class ElfinController:
    """The controller's state: FSM, power flags, override, the flange pose and the move under way.

    Methods whose names start with ``_`` must be called with ``_lock`` held; the faults and views take it.

    :param config: simulator settings (home pose, step durations, legacy speeds are used here).
    :param flange_source: if given, returns the pose the arm actually reached (e.g. the phantom's
        welded tool); ``ReadActPos`` reports it instead of the commanded pose.
    """

    def __init__(
        self, config: ElfinSimConfig, *, flange_source: Callable[[], tuple[float, ...]] | None = None
    ):
        self.config = cfg = config
        self.flange_source = flange_source
        self._lock = threading.Lock()
        self._home = np.array(cfg.home_pose, dtype=float)
        self._pose = self._home.copy()
        try:
            self._joints = np.array(cfg.mount.joints(cfg.home_pose, seed_deg=cfg.ready_joints_deg))
        except UnreachableError as exc:
            raise ValueError(f"ElfinSimConfig.home_pose: the arm cannot reach it ({exc})") from None
        self._joints_of: np.ndarray = self._pose.copy()  # the pose self._joints were solved for
        self._move: TrapezoidalMove | None = None
        self._move_joint = False
        self._timers: list[tuple[float, int]] = []  # (due monotonic s, FSM to enter)
        self.electrified = self.master = cfg.powered
        self.fsm = FSM_STANDBY if cfg.powered else FSM_BLACKOUT
        self.estop_signal = False
        self.error_code = 0
        self.override = 1.0

    # ------------------------------------------------------------------ faults and views
    def inject_estop(self) -> None:
        """Press the e-stop: motion freezes, FSM 5, further commands refused until release and reset."""
        with self._lock:
            self._freeze()
            self.estop_signal = True
            self.fsm = FSM_ESTOP

    def release_estop(self) -> None:
        """Release the e-stop button; the FSM stays at 5 until GrpReset."""
        with self._lock:
            self.estop_signal = False

    def inject_error(self, code: int = 1001) -> None:
        """Raise a controller error (FSM 22, error flag, ``code``); motion freezes."""
        with self._lock:
            self._freeze()
            self.fsm, self.error_code = FSM_ERROR, int(code)

    @property
    def pose(self) -> Pose:
        """The commanded flange pose now (mm, deg)."""
        with self._lock:
            self._advance(time.monotonic())
            return tuple(float(v) for v in self._pose)  # type: ignore[return-value]

    @property
    def moving(self) -> bool:
        with self._lock:
            self._advance(time.monotonic())
            return self._move is not None

    def fk(self, joints: np.ndarray) -> np.ndarray:
        """The bench pose (mm, deg) at joints J1..J6 (deg): the Elfin 3 kinematics through the mount."""
        return np.array(self.config.mount.pose(np.asarray(joints, dtype=float)))

    def ik(self, pose: np.ndarray) -> np.ndarray:
        """Joints (deg) for a bench pose, on the branch of the current joints; :class:`UnreachableError`."""
        return np.array(self.config.mount.joints(np.asarray(pose, dtype=float), seed_deg=self._joints))

    def _joints_at(self, pose: np.ndarray) -> np.ndarray:
        """Joints for ``pose``, solved from the last ones (cached while the pose stands still)."""
        if not np.array_equal(pose, self._joints_of):
            try:
                self._joints = self.ik(pose)
            except UnreachableError:
                pass  # a reported pose just out of reach (the welded tool's lag): keep the last joints
            self._joints_of = np.array(pose, dtype=float)
        return self._joints

    def _reachable(self, target: np.ndarray) -> np.ndarray:
        """Joints for a motion target, or refuse it with ``UNREACHABLE``."""
        try:
            return self.ik(target)
        except UnreachableError:
            raise RefusedError(FailCode.UNREACHABLE) from None

    def _holds_moving(self) -> bool:
        """Whether the FSM stays at Moving when a trajectory ends (servo mode overrides this)."""
        return False

    # ------------------------------------------------------------------ motion model (under _lock)
    def _advance(self, now: float) -> None:
        for due, fsm in list(self._timers):
            if now >= due:
                self._timers.remove((due, fsm))
                self.fsm = fsm
        if self._move is None:
            return
        value = np.array(self._move.pose_at(now))
        if self._move_joint:
            self._joints, self._pose = value, self.fk(value)
            self._joints_of = self._pose.copy()
        else:
            self._pose = value
        if self._move.done(now):
            self._move = None
            if self.fsm == FSM_MOVING and not self._holds_moving():
                self.fsm = FSM_STANDBY

    def _freeze(self) -> None:
        self._advance(time.monotonic())
        self._move = None
        self._timers.clear()

    def _start_move(self, target: np.ndarray, *, speed: float, acc: float, joint: bool) -> None:
        if self.fsm != FSM_STANDBY:
            raise RefusedError(FailCode.NOT_READY)
        if not joint:
            self._reachable(target)
        elif np.any(target < np.degrees(LOWER_RAD)) or np.any(target > np.degrees(UPPER_RAD)):
            raise RefusedError(FailCode.UNREACHABLE)
        start = self._joints_at(self._pose) if joint else self._pose
        self._move = TrapezoidalMove(
            start=tuple(map(float, start)),
            end=tuple(map(float, target)),
            speed=speed,
            acc=acc,
            t0_s=time.monotonic(),
        )
        self._move_joint = joint
        self.fsm = FSM_MOVING

    def _reported(self) -> tuple[np.ndarray, np.ndarray]:
        pose = np.array(self.flange_source(), dtype=float) if self.flange_source else self._pose
        return pose, self._joints_at(pose)

    def _power_begin(self, name: str) -> _PowerStep | None:
        """Begin ``Electrify`` or ``StartMaster``: how long it takes and the FSM after it; None if done."""
        cfg = self.config
        if self.estop_signal or self.fsm in (FSM_ESTOP, FSM_ERROR):
            raise RefusedError(FailCode.NOT_READY)
        if name == "Electrify":
            if self.electrified:
                return None
            self.fsm, duration, after = FSM_ELECTRIFYING, cfg.electrify_s, FSM_NO_MASTER
        else:
            if not self.electrified:
                raise RefusedError(FailCode.NOT_READY)
            if self.master:
                return None
            self.fsm, duration, after = FSM_CONNECTING, cfg.start_master_s, FSM_DISABLE
        return _PowerStep(duration, after)

    def _power_done(self, name: str, step: _PowerStep) -> None:
        """Finish a power step begun by :meth:`_power_begin` (the controller answers only now)."""
        if name == "Electrify":
            self.electrified = True
        else:
            self.master = True
        self.fsm = step.fsm_after

    # ------------------------------------------------------------------ commands (under _lock)
    def _execute(self, name: str, v: list[float]) -> tuple[object, ...]:
        cfg = self.config
        now = time.monotonic()
        if name == "ReadActPos":
            pose, joints = self._reported()
            return (*joints, *pose, *pose, *pose)
        if name == "ReadPcsActualPos":
            return tuple(self._reported()[0])
        if name == "ReadAcsActualPos":
            return tuple(self._reported()[1])
        if name == "ReadCurFSM":
            return (self.fsm,)
        if name == "ReadRobotState":
            moving, enabled = (
                self._move is not None or self._holds_moving(),
                self.fsm in (FSM_STANDBY, FSM_MOVING),
            )
            return (
                moving,
                enabled,
                self.fsm == FSM_ERROR,
                self.error_code,
                0,
                enabled,
                0,
                self.fsm == FSM_ESTOP or self.estop_signal,
                0,
                self.electrified,
                1,
                not moving,
                not moving,
            )
        if name == "ReadMoveState":
            # an error stays an error until the reset is done, so a legacy client can wait on it
            code = {FSM_STANDBY: MOVE_FREE, FSM_MOVING: MOVE_MOVING, FSM_ERROR: MOVE_ERROR, FSM_ESTOP: MOVE_ERROR,
                    FSM_RESETTING: MOVE_ERROR}  # fmt: skip
            return (code.get(self.fsm, MOVE_WAITING),)
        if name == "ReadOverride":
            return (self.override,)
        if name == "SetOverride":
            if not 0.01 <= v[1] <= 1.0:
                raise RefusedError(FailCode.PARAM)
            self.override = v[1]
        elif name == "GrpPowerOn":
            if not self.master or self.fsm not in (FSM_DISABLE, FSM_STANDBY, FSM_ENABLING):
                raise RefusedError(FailCode.NOT_READY)
            if self.fsm == FSM_DISABLE:
                self.fsm = FSM_ENABLING
                self._timers.append((now + cfg.enable_s, FSM_STANDBY))
        elif name == "GrpPowerOff":
            if self.fsm in (FSM_STANDBY, FSM_MOVING, FSM_ENABLING):
                self._freeze()
                self.fsm = FSM_DISABLE
        elif name == "GrpReset":
            if self.estop_signal:
                raise RefusedError(FailCode.ESTOP_ACTIVE)
            if self.fsm in (FSM_ERROR, FSM_ESTOP):
                self.fsm, self.error_code = FSM_RESETTING, 0
                self._timers.append((now + cfg.reset_s, FSM_DISABLE))
        elif name == "GrpStop":
            if self._move is not None:
                self._freeze()
                self.fsm = FSM_STANDBY
        elif name == "BlackOut":
            self._freeze()
            self.electrified = self.master = False
            self.fsm = FSM_BLACKOUT
        elif name == "CloseMaster":
            self._freeze()
            self.master = False
            self.fsm = FSM_NO_MASTER if self.electrified else FSM_BLACKOUT
        else:
            self._motion(name, v)
        return ()

    def _motion(self, name: str, v: list[float]) -> None:
        cfg, ov = self.config, self.override
        if name == "WayPoint":
            pose, joints, vel, acc, linear, is_joint = v[1:7], v[7:13], v[15], v[16], v[18], v[19]
            if vel <= 0 or acc <= 0 or linear not in (0, 1) or is_joint not in (0, 1):
                raise RefusedError(FailCode.PARAM)
            if linear:
                self._start_move(np.array(pose), speed=vel * ov, acc=acc, joint=False)
            else:
                target = np.array(joints) if is_joint else self._reachable(np.array(pose))
                self._start_move(target, speed=vel * ov, acc=acc, joint=True)
        elif name == "MoveL":
            self._start_move(
                np.array(v[1:7]), speed=cfg.legacy_full_speed_mm_s * ov, acc=cfg.legacy_acc_mm_s2, joint=False
            )
        elif name == "MoveJ":
            self._start_move(
                np.array(v[1:7]),
                speed=cfg.legacy_joint_speed_deg_s * ov,
                acc=cfg.legacy_acc_mm_s2,
                joint=True,
            )
        elif name == "MoveRelL":
            axis, direction, dist = int(v[1]), v[2], v[3]
            if not 0 <= axis < 6 or direction not in (0, 1) or dist < 0:
                raise RefusedError(FailCode.PARAM)
            target = self._pose.copy()
            target[axis] += dist if direction else -dist
            self._start_move(
                target, speed=cfg.legacy_full_speed_mm_s * ov, acc=cfg.legacy_acc_mm_s2, joint=False
            )
