"""The simulated Elfin controller's servo mode: ``StartServo``, then ``PushServoP`` / ``PushServoJ`` each period.

What the second-generation command list documents: ``StartServo,0,servoTime,lookaheadTime,;``
sets the fixed update period; each ``PushServoJ,0,J1..J6,;`` (deg) or
``PushServoP,0,X..Rz,<6>,<6>,;`` (mm, deg, then two frames) is a set-point the arm tracks in real
time. What it does not (marked unverified in protocols.md, chosen here): the controller reaches
each set-point one period after it arrives (the lookahead is accepted and ignored); a push further
from the last set-point than ``servo_max_speed_mm_s`` × period (or a joint further than
``servo_max_joint_speed_deg_s`` × period), or out of reach, is refused with ``Fail`` and the arm
holds; when no push arrives for ``servo_watchdog_s`` the arm stops and servo mode ends (FSM back
to StandBy), so later pushes get ``Fail`` (:attr:`FailCode.NOT_IN_SERVO`) until ``StartServo``;
``GrpStop`` ends servo mode too, and while it lasts the FSM reads Moving, so ``WayPoint`` is refused.

>>> from sim.devices.elfin_fsm import ElfinSimConfig
>>> arm = ServoController(ElfinSimConfig(powered=True))
>>> with arm._lock:
...     _ = arm._execute("StartServo", [0, 0.01, 0.02])
...     _ = arm._execute("PushServoP", [0, 0.5, 0, 185, 0, 0, 0] + [0] * 12)
>>> arm.fsm, arm.servo_active
(25, True)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from drivers.elfin.kinematics import UnreachableError
from sim.devices.elfin_fsm import FSM_MOVING, FSM_STANDBY, ElfinController, FailCode, RefusedError
from sim.trajectory import TrapezoidalMove

__all__ = ["SERVO_COMMANDS", "ServoController"]

#: field counts (robot id included) of the servo commands
SERVO_COMMANDS = {"StartServo": {3}, "PushServoP": {19}, "PushServoJ": {7}}


@dataclass
class _Servo:
    period_s: float
    lookahead_s: float
    last_push_s: float
    target: np.ndarray  # the last accepted set-point (bench pose)
    joints: np.ndarray  # its joints (deg)


class ServoController(ElfinController):
    """:class:`~sim.devices.elfin_fsm.ElfinController` with servo mode (see the module docstring)."""

    def __init__(self, *args, **kwargs) -> None:  # noqa: ANN002, ANN003 - same as the parent
        super().__init__(*args, **kwargs)
        self._servo: _Servo | None = None
        #: how often the watchdog ended servo mode, and how many pushes were refused for their step
        self.servo_watchdog_stops = 0
        self.servo_refused_steps = 0

    @property
    def servo_active(self) -> bool:
        with self._lock:
            self._advance(time.monotonic())
            return self._servo is not None

    # ------------------------------------------------------------------ hooks (under _lock)
    def _holds_moving(self) -> bool:
        return self._servo is not None

    def _advance(self, now: float) -> None:
        servo = self._servo
        if servo is not None and now - servo.last_push_s > self.config.servo_watchdog_s:
            super()._advance(servo.last_push_s + self.config.servo_watchdog_s)
            self._end_servo()
            self.servo_watchdog_stops += 1
        super()._advance(now)

    def _freeze(self) -> None:
        super()._freeze()
        self._servo = None

    def _end_servo(self) -> None:
        self._move = None
        self._servo = None
        if self.fsm == FSM_MOVING:
            self.fsm = FSM_STANDBY

    def _execute(self, name: str, v: list[float]) -> tuple[object, ...]:
        if name == "StartServo":
            self._start_servo(period_s=v[1], lookahead_s=v[2])
            return ()
        if name in ("PushServoP", "PushServoJ"):
            self._push(name, v)
            return ()
        if name == "GrpStop" and self._servo is not None:
            super()._freeze()
            self._end_servo()
            return ()
        return super()._execute(name, v)

    # ------------------------------------------------------------------ servo commands (under _lock)
    def _start_servo(self, *, period_s: float, lookahead_s: float) -> None:
        if not (0.001 <= period_s <= 1.0 and 0.0 <= lookahead_s <= 1.0):
            raise RefusedError(FailCode.PARAM)
        if self._servo is not None:  # a new period while streaming: keep the set-point
            self._servo.period_s, self._servo.lookahead_s = period_s, lookahead_s
            return
        if self.fsm != FSM_STANDBY:
            raise RefusedError(FailCode.NOT_READY)
        pose = self._pose.copy()
        self._servo = _Servo(period_s, lookahead_s, time.monotonic(), pose, self._joints_at(pose).copy())
        self.fsm = FSM_MOVING

    def _push(self, name: str, v: list[float]) -> None:
        servo = self._servo
        if servo is None:
            raise RefusedError(FailCode.NOT_IN_SERVO)
        cfg = self.config
        if name == "PushServoJ":
            joints = np.array(v[1:7], dtype=float)
            target = self.fk(joints)
        else:
            target = np.array(v[1:7], dtype=float)
            joints = self._reachable_from(target, servo.joints)
        step_mm = float(np.linalg.norm(target[:3] - servo.target[:3]))
        joint_step = float(np.max(np.abs(joints - servo.joints)))
        if step_mm > cfg.servo_max_speed_mm_s * servo.period_s + 1e-9 or (
            joint_step > cfg.servo_max_joint_speed_deg_s * servo.period_s + 1e-9
        ):
            self.servo_refused_steps += 1
            raise RefusedError(FailCode.SERVO_STEP)
        now = time.monotonic()
        self._advance(now)
        distance = math.dist(self._pose[:3], target[:3])
        turn = float(np.max(np.abs(self._pose[3:] - target[3:])))
        self._move = TrapezoidalMove(  # reach the set-point one period from now
            start=tuple(map(float, self._pose)),
            end=tuple(map(float, target)),
            speed=max((distance if distance > 1e-9 else turn) / servo.period_s, 1e-6),
            acc=1e9,
            t0_s=now,
        )
        self._move_joint = False
        servo.last_push_s, servo.target, servo.joints = now, target, joints
        self._joints, self._joints_of = joints, target.copy()

    def _reachable_from(self, target: np.ndarray, joints: np.ndarray) -> np.ndarray:
        try:
            return np.array(self.config.mount.joints(target, seed_deg=joints))
        except UnreachableError:
            raise RefusedError(FailCode.UNREACHABLE) from None
