"""Sim twins that can be made to fail on purpose, so every safety trigger can be exercised in sim.

Each class behaves exactly like its :mod:`sim.twins` parent until a fault is injected:

* :class:`FaultableForceTorque`: ``spike()`` adds a load for a while, ``freeze()`` stops the stream.
* :class:`FaultableArm`: ``trigger_error()``, ``trigger_estop()`` (inherited), ``freeze()``,
  ``drift_to()`` (the flange runs away, bypassing the limits, as a faulty controller would).
* :class:`FaultableRegulator`: ``runaway()`` holds the chamber at a pressure above the limit (a stuck
  valve) until :meth:`vent`.

:func:`inject` applies a :class:`Fault` by kind; ``loop_stall`` is the host watchdog's fault and is
played by the session runner itself (it stops checking in).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np

from drivers.base import (
    ArmStateSample,
    DeviceEvent,
    PressureSample,
    SafetyError,
    Sample,
    WrenchSample,
)
from sim.twins import SimArm, SimForceTorque, SimRegulator

__all__ = ["Fault", "FaultKind", "FaultableArm", "FaultableForceTorque", "FaultableRegulator", "inject"]


class FaultKind(StrEnum):
    """The faults that can be injected."""

    FORCE_SPIKE = "force_spike"
    TORQUE_SPIKE = "torque_spike"
    FREEZE_FT = "freeze_ft"
    FREEZE_ARM = "freeze_arm"
    FREEZE_PRESSURE = "freeze_pressure"
    PRESSURE_RUNAWAY = "pressure_runaway"
    ARM_ERROR = "arm_error"
    ESTOP = "estop"
    WORKSPACE_ESCAPE = "workspace_escape"
    LOOP_STALL = "loop_stall"


@dataclass(frozen=True, kw_only=True)
class Fault:
    """When and how to fail.

    :param kind: what fails.
    :param at_s: session time of the fault (sim s from the start), or
    :param phase: the name of the phase whose ``occurrence``-th start (0-based) triggers it, ``after_s`` later.
    :param magnitude: N for force spikes, N·m for torque spikes, bar for a runaway, mm/s for an escape.
    :param duration_s: how long a spike or a loop stall lasts.
    """

    kind: FaultKind
    at_s: float | None = None
    phase: str | None = None
    occurrence: int = 0
    after_s: float = 0.0
    magnitude: float | None = None
    duration_s: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", FaultKind(self.kind))
        if (self.at_s is None) == (self.phase is None):
            raise ValueError(
                f"Fault.at_s / Fault.phase: expected exactly one, got at_s={self.at_s!r}, "
                f"phase={self.phase!r}"
            )
        if self.after_s < 0 or self.duration_s <= 0:
            raise ValueError(
                f"Fault: expected after_s >= 0 and duration_s > 0, got {self.after_s}, {self.duration_s}"
            )


class FaultableForceTorque(SimForceTorque):
    """:class:`~sim.twins.SimForceTorque` with load spikes and a freezable stream."""

    def __init__(self, *args, **kwargs) -> None:  # noqa: ANN002, ANN003 - same as the parent
        super().__init__(*args, **kwargs)
        self._extra = np.zeros(6)
        self._extra_until_ns = 0
        self.frozen = False

    def spike(
        self,
        force_n: tuple[float, float, float] = (0.0, 0.0, 0.0),
        torque_nm: tuple[float, float, float] = (0.0, 0.0, 0.0),
        *,
        duration_s: float = 0.1,
    ) -> None:
        """Add this load to every reading for ``duration_s`` from now."""
        self._extra = np.array([*force_n, *torque_nm], dtype=float)
        self._extra_until_ns = self.world.now_ns() + round(duration_s * 1e9)

    def freeze(self, frozen: bool = True) -> None:
        """Stop (or resume) emitting samples, as a dead serial link would."""
        self.frozen = frozen

    def raw(self) -> np.ndarray:
        base = super().raw()
        if self.world.now_ns() < self._extra_until_ns:
            return base + self._extra
        return base

    def _emit(self, sample: Sample) -> None:
        if self.frozen and isinstance(sample, WrenchSample):
            return
        super()._emit(sample)


class FaultableArm(SimArm):
    """:class:`~sim.twins.SimArm` with injectable errors, a freezable state stream, run-away and servo set-points."""

    def __init__(self, *args, **kwargs) -> None:  # noqa: ANN002, ANN003 - same as the parent
        super().__init__(*args, **kwargs)
        self._error_code = 0
        self.frozen = False

    def servo_pose(self, pose: tuple[float, ...], *, period_s: float) -> None:
        if self._error_code:
            raise SafetyError(f"{self}: motion blocked after error {self._error_code}; call reset() first")
        super().servo_pose(pose, period_s=period_s)

    def move_linear(self, pose: tuple[float, ...], *, speed_mm_s: float, acc_mm_s2: float = 500.0) -> None:
        if self._error_code:
            raise SafetyError(f"{self}: motion blocked after error {self._error_code}; call reset() first")
        super().move_linear(pose, speed_mm_s=speed_mm_s, acc_mm_s2=acc_mm_s2)

    def trigger_error(self, code: int = 20018, detail: str = "injected") -> None:
        """Simulate a controller error: motion stops, the state reports ``error``, blocked until reset."""
        self.world.stop_flange()
        self._error_code = int(code)
        t = self.world.now_ns()
        self._emit(
            DeviceEvent(
                t_device_ns=t, t_host_ns=t, seq=self._seq, kind="arm_error", detail=f"code {code}: {detail}"
            )
        )

    def drift_to(self, pose: tuple[float, ...], *, speed_mm_s: float = 20.0) -> None:
        """Make the flange run to ``pose`` without any limit check (a controller gone wrong)."""
        self.world.move_flange(tuple(pose), speed=speed_mm_s, acc=5000.0)

    def freeze(self, frozen: bool = True) -> None:
        """Stop (or resume) emitting arm states, as a dead TCP link would."""
        self.frozen = frozen

    def reset(self) -> None:
        super().reset()
        self._error_code = 0

    def read_state(self) -> ArmStateSample:
        state = super().read_state()
        if self._error_code:
            return replace(state, error=True, error_code=self._error_code)
        return state

    def _emit(self, sample: Sample) -> None:
        if self.frozen and isinstance(sample, ArmStateSample):
            return
        super()._emit(sample)


class FaultableRegulator(SimRegulator):
    """:class:`~sim.twins.SimRegulator` with a stuck-valve run-away and a freezable pressure stream."""

    def __init__(self, *args, **kwargs) -> None:  # noqa: ANN002, ANN003 - same as the parent
        super().__init__(*args, **kwargs)
        self._runaway_bar: float | None = None
        self.frozen = False

    def runaway(self, pressure_bar: float) -> None:
        """Drive the chamber to ``pressure_bar`` regardless of the limit; setpoints are ignored until vent."""
        self._runaway_bar = float(pressure_bar)
        self.world.phantom.set_pressure_pa(pressure_bar * 1e5)

    def set_pressure(self, pressure_bar: float) -> None:
        if self._runaway_bar is not None:
            return  # the valve is stuck: writes have no effect until vent()
        super().set_pressure(pressure_bar)

    def vent(self) -> None:
        self._runaway_bar = None
        super().vent()

    def freeze(self, frozen: bool = True) -> None:
        """Stop (or resume) emitting measured pressure."""
        self.frozen = frozen

    def _emit(self, sample: Sample) -> None:
        if self.frozen and isinstance(sample, PressureSample) and sample.kind == "measured":
            return
        super()._emit(sample)


def inject(
    fault: Fault, *, ft: FaultableForceTorque, arm: FaultableArm, regulator: FaultableRegulator
) -> str:
    """Apply ``fault`` to the twins now; returns a one-line description (``loop_stall`` is not a device fault)."""
    k, m = fault.kind, fault.magnitude
    if k is FaultKind.FORCE_SPIKE:
        ft.spike(force_n=(0.0, 0.0, 50.0 if m is None else m), duration_s=fault.duration_s)
        return f"Fz spike of {50.0 if m is None else m:g} N for {fault.duration_s:g} s"
    if k is FaultKind.TORQUE_SPIKE:
        ft.spike(torque_nm=(0.0, 3.0 if m is None else m, 0.0), duration_s=fault.duration_s)
        return f"Ty spike of {3.0 if m is None else m:g} N·m for {fault.duration_s:g} s"
    if k is FaultKind.FREEZE_FT:
        ft.freeze()
        return "F/T stream frozen"
    if k is FaultKind.FREEZE_ARM:
        arm.freeze()
        return "arm state stream frozen"
    if k is FaultKind.FREEZE_PRESSURE:
        regulator.freeze()
        return "pressure stream frozen"
    if k is FaultKind.PRESSURE_RUNAWAY:
        regulator.runaway(1.0 if m is None else m)
        return f"pressure runaway to {1.0 if m is None else m:g} bar"
    if k is FaultKind.ARM_ERROR:
        arm.trigger_error()
        return "arm controller error"
    if k is FaultKind.ESTOP:
        arm.trigger_estop()
        return "arm e-stop pressed"
    if k is FaultKind.WORKSPACE_ESCAPE:
        x, y, z, rx, ry, rz = arm.world.commanded_pose()
        arm.drift_to((x + 200.0, y, z, rx, ry, rz), speed_mm_s=50.0 if m is None else m)
        return f"flange runs away along +x at {50.0 if m is None else m:g} mm/s"
    raise ValueError(f"inject: {k.value} is not a device fault (the runner plays it)")
