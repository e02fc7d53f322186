"""The safety supervisor: one stop path, :meth:`SafetySupervisor.trip`, for every trigger.

Triggers, checked every control period by :meth:`SafetySupervisor.check`: force or torque over the
limit, the tool outside the workspace, a stale F/T, arm-state or pressure stream, pressure over the
limit, an arm error or e-stop, and the host watchdog (the control loop stopped checking in). A trip
stops the arm, stops the pump, vents the regulator, records a ``safety_trip`` event with the cause
and latches: :class:`GuardedArm` refuses motion and :class:`GuardedRegulator` refuses pressure
until :meth:`SafetySupervisor.reset`.

Samples arrive from the devices' threads (or the sim step loop) through :meth:`observe`, which only
stores them; the decision is taken in :meth:`check`, on the supervisor's own tick.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from drivers.base import (
    Arm,
    ArmStateSample,
    Device,
    DeviceEvent,
    DeviceStateError,
    PressureRegulator,
    PressureSample,
    SafetyError,
    Sample,
    WrenchSample,
)
from drivers.clock import Clock
from drivers.threads import join_started

__all__ = [
    "GuardedArm",
    "GuardedRegulator",
    "SafetyLimits",
    "SafetySupervisor",
    "SafetyTripError",
    "Trip",
    "TripCause",
    "tare_paused",
]


class TripCause(StrEnum):
    """Why the supervisor stopped the bench."""

    FORCE = "force"
    TORQUE = "torque"
    WORKSPACE = "workspace"
    STALE_FT = "stale_ft"
    STALE_ARM = "stale_arm"
    STALE_PRESSURE = "stale_pressure"
    PRESSURE = "pressure"
    ARM_ERROR = "arm_error"
    ESTOP = "estop"
    WATCHDOG = "watchdog"
    OPERATOR = "operator"


@dataclass(frozen=True, kw_only=True)
class SafetyLimits:
    """What the supervisor enforces (a 0 staleness or watchdog time switches that check off).

    :param max_force_n, max_torque_nm: limits on |F| and |T| of the tared F/T reading.
    :param max_pressure_bar: limit on the measured chamber pressure.
    :param workspace_min_mm, workspace_max_mm: box the measured TCP position must stay in (base frame).
    :param stale_ft_s, stale_arm_s, stale_pressure_s: longest silence tolerated on each stream.
    :param watchdog_s: longest time the control loop may go without checking in.
    """

    max_force_n: float = 30.0
    max_torque_nm: float = 1.5
    max_pressure_bar: float = 0.5
    workspace_min_mm: tuple[float, float, float] = (-60.0, -60.0, 160.0)
    workspace_max_mm: tuple[float, float, float] = (60.0, 60.0, 260.0)
    stale_ft_s: float = 0.1
    stale_arm_s: float = 0.1
    stale_pressure_s: float = 0.5
    watchdog_s: float = 0.1

    def __post_init__(self) -> None:
        for name in ("max_force_n", "max_torque_nm", "max_pressure_bar"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"limits.{name}: expected a number > 0, got {value!r}")
        for name in ("stale_ft_s", "stale_arm_s", "stale_pressure_s", "watchdog_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"limits.{name}: expected a number of seconds >= 0 (0 = off), got {value!r}")
        lo, hi = tuple(self.workspace_min_mm), tuple(self.workspace_max_mm)
        if len(lo) != 3 or len(hi) != 3 or any(a >= b for a, b in zip(lo, hi, strict=True)):
            raise ValueError(
                f"limits.workspace_min_mm: expected 3 values each below workspace_max_mm, got {lo} and {hi}"
            )
        object.__setattr__(self, "workspace_min_mm", lo)
        object.__setattr__(self, "workspace_max_mm", hi)


@dataclass(frozen=True, kw_only=True)
class Trip:
    """One trip: what, when (host ns) and the numbers behind it."""

    cause: TripCause
    detail: str
    t_host_ns: int

    def __str__(self) -> str:
        return f"{self.cause.value}: {self.detail}"


class SafetyTripError(SafetyError):
    """Motion or pressure was refused because the supervisor has tripped and not been reset."""

    def __init__(self, what: str, trip: Trip):
        self.trip = trip
        super().__init__(f"{what} refused: safety trip ({trip}); call reset() once the cause is cleared")


EventFn = Callable[[str, str, int], None]

#: device events from the arm that trip at the next check
_ARM_EVENTS = {"estop": TripCause.ESTOP, "error": TripCause.ARM_ERROR, "arm_error": TripCause.ARM_ERROR}


class SafetySupervisor:
    """Watches the bench streams and stops everything through one path.

    :param arm, regulator: the devices a trip stops and vents (the raw drivers, never refused).
    :param limits: what to enforce.
    :param clock: host time source (sim or monotonic) for staleness and the watchdog.
    :param on_event: ``(kind, detail, t_host_ns)`` sink for ``safety_trip`` / ``safety_reset`` events.
    """

    def __init__(
        self,
        *,
        arm: Arm,
        regulator: PressureRegulator,
        limits: SafetyLimits,
        clock: Clock,
        on_event: EventFn | None = None,
    ):
        self.arm, self.regulator, self.limits, self.clock = arm, regulator, limits, clock
        self.on_event = on_event or (lambda _kind, _detail, _t: None)
        self.trip_listeners: list[Callable[[Trip], None]] = []
        self.stoppers: list[Callable[[], None]] = []
        self.trips: list[Trip] = []
        self._lock = threading.RLock()
        self._latched: Trip | None = None
        self._armed = False
        self._wrench: WrenchSample | None = None
        self._state: ArmStateSample | None = None
        self._pressure: PressureSample | None = None
        self._device_flag: tuple[TripCause, str] | None = None
        self._last: dict[str, int] = {}
        self._heartbeat_ns = 0
        self.checks = 0

    # ------------------------------------------------------------------ inputs
    def observe(self, sample: Sample, *, role: str = "") -> None:
        """Keep the latest sample of each stream; arm events (e-stop, error) are flagged for the next check."""
        with self._lock:
            if isinstance(sample, WrenchSample):
                self._wrench, self._last["ft"] = sample, sample.t_host_ns
            elif isinstance(sample, ArmStateSample):
                self._state, self._last["arm"] = sample, sample.t_host_ns
            elif isinstance(sample, PressureSample) and sample.kind == "measured":
                self._pressure, self._last["pressure"] = sample, sample.t_host_ns
            elif isinstance(sample, DeviceEvent) and role == "arm" and sample.kind in _ARM_EVENTS:
                cause = _ARM_EVENTS[sample.kind]
                self._device_flag = (cause, f"arm reports {sample.kind} ({sample.detail or 'no detail'})")

    def watch(self, device: Device, role: str) -> None:
        """Subscribe to ``device`` (the bench's ``role``: ft, arm or regulator)."""
        device.subscribe(lambda sample: self.observe(sample, role=role))

    def arm_checks(self) -> None:
        """Start enforcing: streams count as fresh from now; call once the devices are streaming."""
        now = self.clock.now_ns()
        with self._lock:
            for stream in ("ft", "arm", "pressure"):
                self._last[stream] = max(self._last.get(stream, now), now)
            self._heartbeat_ns = now
            self._armed = True

    def heartbeat(self, t_host_ns: int | None = None) -> None:
        """The control loop is alive (call every control period)."""
        self._heartbeat_ns = self.clock.now_ns() if t_host_ns is None else t_host_ns

    # ------------------------------------------------------------------ decisions
    @property
    def tripped(self) -> Trip | None:
        """The latched trip, or None."""
        return self._latched

    def check(self, t_host_ns: int | None = None) -> Trip | None:
        """Evaluate every trigger now; trips (once) on the first that fires. Returns the latched trip."""
        now = self.clock.now_ns() if t_host_ns is None else t_host_ns
        with self._lock:
            self.checks += 1
            if self._latched is not None or not self._armed:
                return self._latched
            found = self._evaluate(now)
        if found is not None:
            self.trip(*found, t_host_ns=now)
        return self._latched

    def _evaluate(self, now: int) -> tuple[TripCause, str] | None:
        lim = self.limits
        if self._device_flag is not None:
            return self._device_flag
        w = self._wrench
        if w is not None:
            f, t = math.hypot(*w.force_n), math.hypot(*w.torque_nm)
            if f > lim.max_force_n:
                return TripCause.FORCE, f"|F| = {f:.2f} N > {lim.max_force_n:g} N"
            if t > lim.max_torque_nm:
                return TripCause.TORQUE, f"|T| = {t:.3f} N·m > {lim.max_torque_nm:g} N·m"
        s = self._state
        if s is not None:
            if s.estop:
                return TripCause.ESTOP, "arm reports e-stop"
            if s.error:
                return TripCause.ARM_ERROR, f"arm reports error code {s.error_code}"
            for v, lo, hi, axis in zip(
                s.pose[:3], lim.workspace_min_mm, lim.workspace_max_mm, "xyz", strict=True
            ):
                if not lo <= v <= hi:
                    return TripCause.WORKSPACE, f"tool {axis} = {v:.2f} mm outside [{lo:g}, {hi:g}] mm"
        p = self._pressure
        if p is not None and p.pressure_bar > lim.max_pressure_bar:
            return TripCause.PRESSURE, f"{p.pressure_bar:.3f} bar > {lim.max_pressure_bar:g} bar"
        for stream, limit_s, cause in (
            ("ft", lim.stale_ft_s, TripCause.STALE_FT),
            ("arm", lim.stale_arm_s, TripCause.STALE_ARM),
            ("pressure", lim.stale_pressure_s, TripCause.STALE_PRESSURE),
        ):
            age_s = (now - self._last.get(stream, now)) / 1e9
            if limit_s > 0 and age_s > limit_s:
                return cause, f"no {stream} sample for {age_s:.3f} s > {limit_s:g} s"
        age_s = (now - self._heartbeat_ns) / 1e9
        if lim.watchdog_s > 0 and age_s > lim.watchdog_s:
            return TripCause.WATCHDOG, f"control loop silent for {age_s:.3f} s > {lim.watchdog_s:g} s"
        return None

    def trip(self, cause: TripCause, detail: str, *, t_host_ns: int | None = None) -> Trip:
        """The one stop path: stop the arm, stop the pump, vent, record, latch. Idempotent while latched."""
        with self._lock:
            if self._latched is not None:
                return self._latched
            trip = Trip(
                cause=TripCause(cause),
                detail=detail,
                t_host_ns=self.clock.now_ns() if t_host_ns is None else t_host_ns,
            )
            self._latched = trip
            self.trips.append(trip)
        failures: list[str] = []
        for what, action in (
            ("stop arm", self.arm.stop_motion),
            *(("stop pump", s) for s in self.stoppers),
            ("vent", self.regulator.vent),
        ):
            try:
                action()
            except Exception as exc:  # noqa: BLE001 - every stop action must run even if one fails
                failures.append(f"{what}: {exc}")
        extra = f" [stop actions failed: {'; '.join(failures)}]" if failures else ""
        self.on_event("safety_trip", f"{trip}{extra}", trip.t_host_ns)
        for listener in list(self.trip_listeners):
            listener(trip)
        return trip

    def reset(self) -> None:
        """Clear the latch (and the arm's e-stop/error latch) so motion may resume; re-trips if the cause persists."""
        now = self.clock.now_ns()
        with self._lock:
            if self._latched is None:
                return
            self.arm.reset()
            previous = self._latched
            self._latched = None
            self._device_flag = None
            self._heartbeat_ns = now
        self.on_event("safety_reset", f"after {previous}", now)

    def require_clear(self, what: str) -> None:
        """Raise :class:`SafetyTripError` while tripped."""
        trip = self._latched
        if trip is not None:
            raise SafetyTripError(what, trip)

    def wrench(self) -> WrenchSample | None:
        """Latest F/T sample."""
        return self._wrench

    def arm_state(self) -> ArmStateSample | None:
        """Latest arm state sample."""
        return self._state

    def pressure(self) -> PressureSample | None:
        """Latest measured pressure sample."""
        return self._pressure


def tare_paused(ft: Device, supervisor: SafetySupervisor) -> None:
    """Tare ``ft``; a driver that cannot tare while streaming (the SRI box) is stopped for it and restarted,
    and the supervisor told that the pause was on purpose (its staleness clock restarts)."""
    try:
        ft.tare()  # type: ignore[attr-defined]
    except DeviceStateError:
        ft.stop()
        try:
            ft.tare()  # type: ignore[attr-defined]
        finally:
            ft.start()
            supervisor.arm_checks()


class SafetyTicker:
    """Calls ``supervisor.check()`` every ``period_s`` on its own thread (real-time benches)."""

    def __init__(self, supervisor: SafetySupervisor, period_s: float, clock: Clock):
        self.supervisor, self.period_ns, self.clock = supervisor, round(period_s * 1e9), clock
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="safety", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        deadline = self.clock.now_ns()
        while not self._stop.is_set():
            deadline += self.period_ns
            self.clock.sleep_until_ns(deadline)
            self.supervisor.check()
            deadline = max(deadline, self.clock.now_ns() - self.period_ns)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            join_started(self._thread)
            self._thread = None


class _Guarded:
    """Delegation shared by the guarded devices: everything not guarded goes to the wrapped device."""

    inner: Any

    def __getattr__(self, name: str) -> Any:
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def subscribe(self, callback: Any) -> None:
        self.inner.subscribe(callback)

    def unsubscribe(self, callback: Any) -> None:
        self.inner.unsubscribe(callback)

    def connect(self) -> None:
        self.inner.connect()

    def close(self) -> None:
        self.inner.close()


class GuardedArm(_Guarded, Arm):
    """The arm as the session sees it: every motion command first asks the supervisor.

    ``stop_motion`` is never refused. ``servo_pose`` (streamed set-points) is offered when the
    wrapped arm has it.
    """

    def __init__(self, inner: Arm, supervisor: SafetySupervisor):
        super().__init__(inner.name)
        self.inner, self.supervisor = inner, supervisor


    @property
    def can_servo(self) -> bool:
        """Whether the wrapped arm streams set-points now (it may stop offering it, e.g. after an errorcmd)."""
        return bool(getattr(self.inner, "can_servo", hasattr(self.inner, "servo_pose")))

    def move_linear(self, pose: tuple[float, ...], *, speed_mm_s: float, acc_mm_s2: float = 500.0) -> None:
        self.supervisor.require_clear(f"{self.inner}: move_linear")
        self.inner.move_linear(pose, speed_mm_s=speed_mm_s, acc_mm_s2=acc_mm_s2)

    def servo_pose(self, pose: tuple[float, ...], *, period_s: float) -> None:
        """Stream one set-point reached in ``period_s`` (only when the wrapped arm supports it)."""
        self.supervisor.require_clear(f"{self.inner}: servo_pose")
        self.inner.servo_pose(pose, period_s=period_s)  # type: ignore[attr-defined]

    def stop_motion(self) -> None:
        self.inner.stop_motion()

    def reset(self) -> None:
        self.supervisor.reset()

    def read_state(self) -> ArmStateSample:
        return self.inner.read_state()


class GuardedRegulator(_Guarded, PressureRegulator):
    """The regulator as the session sees it: setpoints above 0 are refused while tripped; venting never is."""

    def __init__(self, inner: PressureRegulator, supervisor: SafetySupervisor):
        super().__init__(inner.name)
        self.inner, self.supervisor = inner, supervisor


    def set_pressure(self, pressure_bar: float) -> None:
        if pressure_bar > 0:
            self.supervisor.require_clear(f"{self.inner}: set_pressure({pressure_bar:g} bar)")
        self.inner.set_pressure(pressure_bar)

    def vent(self) -> None:
        self.inner.vent()

    def read_pressure(self) -> float:
        return self.inner.read_pressure()
