"""The Elfin driver's servo mode: streamed set-points at the control rate (``StartServo`` + ``PushServoP``).

A mixin of :class:`drivers.elfin.driver.ElfinArm`. The second-generation command list documents
``StartServo,0,servoTime,lookaheadTime,;`` (the fixed update period and a lookahead, both in s)
and ``PushServoP,0,X,Y,Z,Rx,Ry,Rz,<ucs 6>,<tcp 6>,;`` (mm, deg; the list gives the two frames in
either order, we send zeros for both so the order does not matter). Each push waits for its
reply (one request outstanding, protocols.md §2.4).

Unverified (no public source shows it), and what the driver assumes instead:

* there is no StopServo: the driver leaves servo mode with ``GrpStop`` and waits for StandBy
  before any other motion command;
* what the controller does when pushes stop coming (the simulator stops the arm after
  ``servo_watchdog_s`` and answers later pushes with ``Fail``): a ``Fail`` to a push makes the
  driver send ``StartServo`` again and retry the push once, recording a ``servo_restart`` event;
* its step-size limits: the driver refuses, before sending, any set-point further from the last
  one than ``limits.max_speed_mm_s`` × period (and the rotation than ``max_joint_speed_deg_s`` ×
  period), besides the workspace box, the tilt limit and the e-stop latch that every move gets.
"""

from __future__ import annotations

import math

import numpy as np

from drivers.base import SafetyError
from drivers.elfin.codec import ElfinFailError, ElfinUnknownCommandError
from drivers.limits import tool_axis

__all__ = ["ServoStreaming"]


class ServoStreaming:
    """Servo mode of an :class:`~drivers.elfin.driver.ElfinArm` (see the module docstring)."""

    _servo_period_s: float | None = None  # the period StartServo was sent with; None: not in servo mode
    _servo_last: tuple[float, ...] | None = None
    _servo_unsupported: str | None = None

    @property
    def can_servo(self) -> bool:
        """Whether :meth:`servo_pose` streams: the dialect has servo mode, the config allows it and
        the controller has not answered ``errorcmd`` to ``StartServo``."""
        return bool(self.config.servo and self.dialect.has_servo and self._servo_unsupported is None)

    @property
    def servo_active(self) -> bool:
        """Whether the driver believes the controller is in servo mode."""
        return self._servo_period_s is not None

    def servo_pose(self, pose: tuple[float, ...], *, period_s: float) -> None:
        """Stream one set-point (x, y, z mm; rx, ry, rz deg), to be reached one ``period_s`` from now.

        Enters servo mode on the first call (or when the period changes). Checked like a move,
        plus the step from the last set-point; raises :class:`SafetyError` with nothing sent.
        """
        what = "servo set-point"
        if not self.can_servo:
            raise SafetyError(
                f"{self}: {what} refused, nothing sent: servo mode is not available "
                f"({self._servo_unsupported or 'disabled in the config or the dialect'})"
            )
        if not (math.isfinite(period_s) and 0.001 <= period_s <= 1.0):
            raise SafetyError(
                f"{self}: {what} refused, nothing sent: period {period_s} s outside [0.001, 1] s"
            )
        self._check_unblocked(what)
        target = self._pose6(pose, what)
        self._check(lambda: self.config.limits.check_pose(target), what)
        last = (
            self._servo_last if self.servo_active and self._servo_last is not None else self.read_state().pose
        )
        self._check_step(what, last, target, period_s)
        if self._servo_period_s != period_s:
            self._start_servo(period_s)
        try:
            self._command(self.dialect.push_servo_pose(target), motion=True)
        except ElfinFailError as exc:
            self._servo_period_s = None  # the controller left servo mode (watchdog?) or refused the step
            self._event(
                "servo_restart", f"PushServoP answered Fail {exc.code}; StartServo again and retry once"
            )
            self._start_servo(period_s)
            self._command(self.dialect.push_servo_pose(target), motion=True)
        self._servo_last = target

    def _check_step(
        self, what: str, last: tuple[float, ...], target: tuple[float, ...], period_s: float
    ) -> None:
        lim = self.config.limits
        step_mm = math.dist(last[:3], target[:3])
        if step_mm > lim.max_speed_mm_s * period_s:
            raise SafetyError(
                f"{self}: {what} refused, nothing sent: a step of {step_mm:.2f} mm in {period_s * 1e3:.0f} ms "
                f"is {step_mm / period_s:.0f} mm/s > max_speed_mm_s {lim.max_speed_mm_s:g}"
            )
        cos = float(np.clip(tool_axis(*last[3:6]) @ tool_axis(*target[3:6]), -1.0, 1.0))
        turn_deg = math.degrees(math.acos(cos))
        if turn_deg > self.config.max_joint_speed_deg_s * period_s:
            raise SafetyError(
                f"{self}: {what} refused, nothing sent: the tool axis turns {turn_deg:.2f}° in "
                f"{period_s * 1e3:.0f} ms > max_joint_speed_deg_s {self.config.max_joint_speed_deg_s:g}"
            )

    def _start_servo(self, period_s: float) -> None:
        try:
            self._command(self.dialect.start_servo(period_s, self.config.servo_lookahead_s), motion=True)
        except ElfinUnknownCommandError as exc:
            self._servo_unsupported = f"the controller does not know StartServo ({exc})"
            self._event("servo_unsupported", self._servo_unsupported)
            raise
        self._servo_period_s = period_s
        self._event(
            "servo_start",
            f"period {period_s * 1e3:g} ms, lookahead {self.config.servo_lookahead_s * 1e3:g} ms",
        )

    def _leave_servo(self) -> None:
        """Before any other motion: GrpStop ends servo mode (no StopServo is documented), then wait for StandBy."""
        if self._servo_period_s is None:
            return
        self._servo_period_s = self._servo_last = None
        self._command(self.dialect.stop())
        self._event("servo_stop", "left servo mode with GrpStop")
        self._wait_state(
            lambda s: s.ready, self.config.reply_timeout_s * 2, "StandBy after servo mode", fail_on_latch=True
        )
