"""Motion and force control of a session: approach, push by depth or force, lock, shear, release, retract.

:class:`SessionMotion` owns the commanded set-point and the push results; the session
(:class:`rig.protocol.runner.SessionRunner`) owns the control period and hands it over as ``tick``, so every
wait here is supervised, pumped and abortable. Force pushes, force holds and force-mode shear strokes
share one PI admittance loop on Fz (:class:`rig.protocol.spec.ForceControl`).
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from itertools import islice
from typing import Protocol as TypingProtocol

from drivers.base import DeviceTimeoutError, DriverError
from drivers.clock import Clock
from rig.bench_config import BenchConfig
from rig.protocol.safety import GuardedArm, SafetySupervisor, SafetyTripError
from rig.protocol.spec import Protocol, PushMode, Trial

__all__ = ["FzLog", "PushResult", "SessionMotion", "Tick"]


@dataclass(frozen=True, kw_only=True)
class PushResult:
    """How a push ended.

    :param force_n: mean Fz over the last 0.1 s of the push; ``lock_force_n`` the mean over the lock.
    :param depth_mm: flange depth below the rest-surface contact height at the end of the push.
    :param settled: force pushes: within tolerance for ``settle_s``; depth pushes: the depth was reached.
    """

    trial: int
    mode: PushMode
    target: float
    force_n: float
    depth_mm: float
    settled: bool
    duration_s: float
    lock_force_n: float | None = None


class FzLog:
    """Fz (N) of the recent control periods: a window of ``maxlen`` periods and a running count.

    Bounded because a session may run for hours (the soak found the unbounded list growing 3 MB an
    hour); ``maxlen`` must cover the longest span read back (a lock phase).

    >>> log = FzLog(maxlen=3)
    >>> for v in (1.0, 2.0, 3.0, 4.0):
    ...     log.append(v)
    >>> log.tail(2), log.since(1), log.count
    ([3.0, 4.0], [2.0, 3.0, 4.0], 4)
    """

    def __init__(self, *, maxlen: int):
        self._values: deque[float] = deque(maxlen=max(1, int(maxlen)))
        self.count = 0

    def append(self, fz_n: float) -> None:
        self._values.append(fz_n)
        self.count += 1

    def tail(self, n: int) -> list[float]:
        """The last ``n`` values (fewer if the log holds fewer)."""
        n = max(0, min(n, len(self._values)))
        return list(islice(self._values, len(self._values) - n, None))

    def since(self, mark: int) -> list[float]:
        """The values appended since ``count`` was ``mark`` (those still in the window)."""
        return self.tail(self.count - mark)


class Tick(TypingProtocol):
    """Wait one control period and return the host time (ns); raise on a trip or abort when ``raising``."""

    def __call__(self, *, raising: bool = True) -> int: ...


class SessionMotion:
    """Moves the tool through a session: straight moves, servo set-points and the PI force loop.

    :param protocol: motion speeds, force-control gains and the trials; ``bench``: the speed limits.
    :param arm: the guarded arm to command; ``supervisor`` has its latest state and the latest wrench.
    :param clock: the session clock; ``period_s`` the control period.
    :param contact_z: flange height (mm) at rest-surface contact; ``hover_z`` at the hover pose;
        ``home`` the home pose.
    :param tick: the session's control period (see :class:`Tick`); ``phase(name, trial)`` starts a
        phase, ``event(kind, detail)`` records a session event.
    :param fz_log: Fz (N) of the recent control periods, appended by ``tick``.
    """

    def __init__(
        self,
        protocol: Protocol,
        bench: BenchConfig,
        *,
        arm: GuardedArm,
        supervisor: SafetySupervisor,
        clock: Clock,
        period_s: float,
        contact_z: float,
        hover_z: float,
        home: tuple[float, ...],
        tick: Tick,
        phase: Callable[[str, int | None], None],
        event: Callable[[str, str], None],
        fz_log: FzLog,
    ):
        self.protocol, self.bench = protocol, bench
        self.arm, self.supervisor, self.clock = arm, supervisor, clock
        self.period_s = period_s
        self._period_ns = round(period_s * 1e9)
        self.contact_z, self.hover_z, self.home = contact_z, hover_z, home
        self.tick, self.phase, self.event = tick, phase, event
        self.fz_log = fz_log
        self.cmd: tuple[float, ...] = home
        self.pushes: list[PushResult] = []
        self.servo_skipped = 0
        self._streaming = False  # the last set-point went out in servo mode

    # ------------------------------------------------------------------ readings
    def fz(self) -> float:
        """The latest Fz (N), 0 before the first wrench."""
        w = self.supervisor.wrench()
        return w.force_n[2] if w is not None else 0.0

    def pose(self) -> tuple[float, ...]:
        """The latest arm pose, ``home`` before the first arm state."""
        s = self.supervisor.arm_state()
        return tuple(s.pose) if s is not None else self.home

    # ------------------------------------------------------------------ primitives
    def wait_for(
        self, target: tuple[float, ...], timeout_s: float, what: str, *, raising: bool = True
    ) -> None:
        """Tick until the arm stands within 0.5 mm of ``target``; a timeout names the move."""
        t_end = self.clock.now_ns() + round(timeout_s * 1e9)
        while True:
            now = self.tick(raising=raising)
            s = self.supervisor.arm_state()
            if s is not None and not s.moving and math.dist(s.pose[:3], target[:3]) < 0.5:
                return
            if now > t_end:
                raise DeviceTimeoutError(
                    f"{self.arm}: {what} did not reach {tuple(round(v, 1) for v in target)} "
                    f"within {timeout_s:.1f} s"
                )

    def settle(self, *, raising: bool = True, timeout_s: float = 2.0) -> None:
        """Tick until the arm reports no motion, at most ``timeout_s``: after short fallback moves the
        last one may still run, and a controller that refuses a move while moving (the Elfin) would
        refuse the next move."""
        if self._streaming:
            return  # a streaming arm leaves servo mode itself before the move
        t_end = self.clock.now_ns() + round(timeout_s * 1e9)
        while self.clock.now_ns() < t_end:
            s = self.supervisor.arm_state()
            if s is None or not s.moving:
                return
            self.tick(raising=raising)

    def move(self, target: tuple[float, ...], speed: float, what: str, *, raising: bool = True) -> None:
        """A straight move at ``speed``, supervised every control period until the arm is there."""
        self.settle(raising=raising)
        self._streaming = False
        start = self.pose()
        acc = self.protocol.motion.acc_mm_s2
        self.arm.move_linear(target, speed_mm_s=speed, acc_mm_s2=acc)
        self.cmd = tuple(target)
        duration = math.dist(start[:3], target[:3]) / speed + speed / acc
        self.wait_for(target, 1.5 * duration + 1.0, what, raising=raising)

    def servo(self, pose: tuple[float, ...]) -> None:
        """Send one control set-point: streamed when the arm can, else a short move once the last one is done.

        Streamed (``can_servo``: the Elfin's StartServo + PushServoP, the twin's servo mode), each
        period's set-point is checked and sent; one refused or lost is skipped and counted. Without
        servo mode (a controller that refuses moves while moving, like the Elfin's WayPoint), a
        period whose arm state still shows motion sends nothing, and a refused step is skipped: the
        loop simply sends the accumulated set-point a period later. A safety trip always propagates.
        """
        if self.arm.can_servo:
            try:
                self.arm.servo_pose(pose, period_s=self.period_s)
            except SafetyTripError:
                raise
            except DriverError:  # refused or lost: the next period sends the next set-point
                self.servo_skipped += 1
                return
            self._streaming = True
            self.cmd = tuple(pose)
            return
        state = self.supervisor.arm_state()
        if state is not None and state.moving:
            return
        step = math.dist(self.cmd[:3], pose[:3]) / self.period_s
        try:
            self.arm.move_linear(pose, speed_mm_s=min(self.bench.max_speed_mm_s, max(0.5, 1.5 * step)),
                                 acc_mm_s2=self.bench.max_acc_mm_s2)  # fmt: skip
        except SafetyTripError:
            raise
        except DriverError:
            self.servo_skipped += 1
            return
        self.cmd = tuple(pose)

    def hold(self, seconds: float) -> None:
        """Keep the tool where it is for ``seconds`` (control periods keep ticking; a streaming arm keeps
        getting the last set-point, so its controller's watchdog does not stop it)."""
        t_end = self.clock.now_ns() + round(seconds * 1e9)
        while self.clock.now_ns() + self._period_ns // 2 < t_end:
            self.tick()
            if self._streaming:
                self.servo(self.cmd)

    def force_loop(
        self,
        target_n: float,
        *,
        duration_s: float | None = None,
        path: Callable[[float], tuple[float, float]] | None = None,
    ) -> bool:
        """PI admittance on Fz at the control rate; until settled (``duration_s`` None) or for ``duration_s``.

        Returns whether the force settled within tolerance (always True for timed runs).
        """
        fc, v_max = self.protocol.force_control, self.protocol.motion.push_speed_mm_s
        x, y, z, *rot = self.cmd
        floor = self.contact_z - fc.max_depth_mm
        integral, settled_since, t0 = 0.0, None, self.clock.now_ns()
        while True:
            now = self.tick()
            t = (now - t0) / 1e9
            fz = self.fz()
            error = target_n - fz
            u = fc.kp_mm_s_per_n * error + fc.ki_mm_s2_per_n * integral
            if fz > fc.contact_n and abs(u) < v_max:
                integral += error * self.period_s
            v = max(-v_max, min(v_max, u))
            z = min(self.hover_z, max(floor, z - v * self.period_s))
            if path is not None:
                x, y = path(t + self.period_s)
            self.servo((x, y, z, *rot))
            if duration_s is not None:
                if t + self.period_s / 2 >= duration_s:
                    return True
                continue
            if abs(error) <= fc.tolerance * target_n:
                settled_since = now if settled_since is None else settled_since
                if (now - settled_since) / 1e9 >= fc.settle_s:
                    return True
            else:
                settled_since = None
            if t >= fc.timeout_s:
                self.event("push_timeout", f"Fz {fz:.2f} N, target {target_n:g} N after {t:.1f} s")
                return False

    # ------------------------------------------------------------------ the session's moves
    def go_home(self) -> None:
        """Move home if the tool is more than 1 mm away, and command from the home pose on."""
        if math.dist(self.pose()[:3], self.home[:3]) > 1.0:
            self.phase("retract", None)
            self.move(self.home, self.protocol.motion.retract_speed_mm_s, "move home")
        self.cmd = self.home

    def run_trial(self, index: int, trial: Trial) -> None:
        """One trial's phases: approach, push, lock, [shear], release, retract, rest."""
        p, m = self.protocol, self.protocol.motion
        x, y = trial.point_mm
        rot = self.home[3:]
        self.event("trial", json.dumps({"index": index, "mode": trial.push_mode.value, **trial.to_mapping()}))
        self.phase("approach", index)
        self.move((x, y, self.hover_z, *rot), m.approach_speed_mm_s, "approach")
        self.phase("push", index)
        t_push = self.clock.now_ns()
        if trial.push_mode is PushMode.FORCE:
            settled = self.force_loop(float(trial.force_n))
        else:
            target = (x, y, self.contact_z - float(trial.depth_mm), *rot)
            self.move(target, m.push_speed_mm_s, "push")
            settled = True
        n_tail = max(1, round(0.1 / self.period_s))
        tail = self.fz_log.tail(n_tail)
        push_force = sum(tail) / len(tail) if tail else 0.0
        push_s = (self.clock.now_ns() - t_push) / 1e9
        depth = self.contact_z - self.pose()[2]
        self.phase("lock", index)
        n0 = self.fz_log.count
        if trial.hold.value == "force":
            self.force_loop(float(trial.force_n), duration_s=trial.lock_s)
        else:
            self.hold(trial.lock_s)
        lock_fz = self.fz_log.since(n0)
        self.pushes.append(
            PushResult(
                trial=index,
                mode=trial.push_mode,
                target=trial.target,
                force_n=push_force,
                depth_mm=depth,
                settled=settled,
                duration_s=push_s,
                lock_force_n=sum(lock_fz) / len(lock_fz) if lock_fz else None,
            )
        )
        self.event("push_result", json.dumps(asdict(self.pushes[-1]) | {"mode": trial.push_mode.value}))
        if trial.shear is not None:
            self.phase("shear", index)
            strokes = [(trial.point_mm, trial.shear.end_point(trial.point_mm))]
            if trial.shear.return_stroke:
                strokes.append((strokes[0][1], strokes[0][0]))
            for a, b in strokes:
                self.stroke(trial, a, b)
        self.phase("release", index)
        cx, cy = self.cmd[:2]
        self.move((cx, cy, self.hover_z, *rot), m.release_speed_mm_s, "release")
        self.phase("retract", index)
        self.move(self.home, m.retract_speed_mm_s, "retract")
        self.phase("rest", index)
        self.hold(p.rest_s)

    def stroke(self, trial: Trial, a: tuple[float, float], b: tuple[float, float]) -> None:
        """One shear stroke from ``a`` to ``b``: at the push depth, or on the force loop along a trapezoid."""
        from sim.trajectory import TrapezoidalMove

        s = trial.shear
        assert s is not None
        if trial.push_mode is PushMode.DEPTH:
            self.move((b[0], b[1], self.cmd[2], *self.cmd[3:]), s.speed_mm_s, "shear stroke")
            return
        move = TrapezoidalMove(
            start=(*a, 0, 0, 0, 0),
            end=(*b, 0, 0, 0, 0),
            speed=s.speed_mm_s,
            acc=self.protocol.motion.acc_mm_s2,
            t0_s=0.0,
        )
        self.force_loop(float(trial.force_n), duration_s=move.duration_s, path=lambda t: move.pose_at(t)[:2])

    def retract_after_abort(self, trial: int | None) -> None:
        """Lift to the hover height (when below it) and go home: the clean way out of an aborted session."""
        x, y, z, *_ = self.pose()
        self.cmd = self.pose()
        m = self.protocol.motion
        if z < self.hover_z - 0.5:
            self.phase("release", trial)
            self.move((x, y, self.hover_z, *self.home[3:]), m.release_speed_mm_s, "abort release")
        self.phase("retract", trial)
        self.move(self.home, m.retract_speed_mm_s, "abort retract")
