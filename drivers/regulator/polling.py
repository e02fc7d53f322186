"""The regulator driver's pressure polling: a thread reading pressure (and status) on a fixed grid.

A mixin of :class:`drivers.regulator.driver.ModbusRegulator`. It keeps out of the bus while an
announced setpoint write is due (the quiet window), so edges of the pump waveform are written on time.
"""

from __future__ import annotations

from drivers.base import (
    DeviceConnectionError,
    DeviceTimeoutError,
    DriverError,
    PressureSample,
    SafetyError,
)
from drivers.clock import MonotonicClock
from drivers.regulator.config import (
    RegulatorBusyError,
    RegulatorFaultError,
)
from drivers.regulator.profile import RegulatorStatus

__all__ = ["PressurePolling"]


class PressurePolling:
    """Pressure polling of a :class:`~drivers.regulator.driver.ModbusRegulator`."""

    def _check_status(self, status: RegulatorStatus) -> None:
        now = self.clock.now_ns()
        if status.faults:
            raise RegulatorFaultError(
                f"{self}: status reports {', '.join(status.faults)} (status word 0x{status.raw:04x})"
            )
        if not status.busy:
            self._busy_since_ns = None
        elif self._busy_since_ns is None:
            self._busy_since_ns = now
        elif now - self._busy_since_ns > self.config.busy_timeout_s * 1e9:
            raise RegulatorBusyError(
                f"{self}: busy flag {self.profile.status.busy!r} held for more than {self.config.busy_timeout_s} s"  # type: ignore[union-attr]
            )

    def _poll_loop(self) -> None:
        cfg = self.config
        period_ns = round(1e9 / cfg.poll_rate_hz)
        next_ns = self.clock.now_ns()
        missed = 0
        k = 0
        while not self._poll_stop.is_set():
            self._poll_sleep_until(next_ns)
            self._wait_out_quiet_time()
            if self._poll_stop.is_set():
                break
            try:
                pressure = self.read_pressure()
                t = self.clock.now_ns()
                self._emit(
                    PressureSample(
                        t_device_ns=t,
                        t_host_ns=t,
                        seq=self._seq_measured,
                        pressure_bar=pressure,
                        kind="measured",
                    )
                )
                self._seq_measured += 1
                if pressure > cfg.max_pressure_bar + cfg.overpressure_margin_bar:
                    raise SafetyError(
                        f"{self}: measured {pressure:.4g} bar is above max_pressure_bar = {cfg.max_pressure_bar:g} bar "
                        f"+ {cfg.overpressure_margin_bar:g} bar margin"
                    )
                if cfg.status_every and self.profile.status is not None and k % cfg.status_every == 0:
                    self._wait_out_quiet_time()
                    self._check_status(self.read_status())
                missed = 0
            except (DeviceTimeoutError, DeviceConnectionError) as exc:
                missed += 1
                self._event("poll_error", str(exc))
                if missed > cfg.max_missed_polls:
                    self._fault(exc)
                    return
            except DriverError as exc:
                self._fault(exc)
                return
            k += 1
            next_ns += period_ns
            now = self.clock.now_ns()
            if next_ns < now:  # late (bus reserved or slow reply): next slot on the same grid
                next_ns += -(-(now - next_ns) // period_ns) * period_ns

    def _poll_sleep_until(self, t_ns: int) -> None:
        """Wait for the next poll without spinning: poll times need no sub-ms precision, and a spinning
        poller would hold the GIL just when a scheduled setpoint write wants it."""
        if isinstance(self.clock, MonotonicClock):
            self._poll_stop.wait(max(0.0, (t_ns - self.clock.now_ns()) / 1e9))
        else:
            self.clock.sleep_until_ns(t_ns)

    def _wait_out_quiet_time(self) -> None:
        """Hold the next read while an announced write is due within the quiet time (or overdue by < 1 s)."""
        with self._write_cv:
            while not self._poll_stop.is_set() and self._write_due_ns is not None:
                now = self.clock.now_ns()
                due = self._write_due_ns
                if now < due - self._quiet_ns:
                    return
                if now > due + 1_000_000_000:  # the write never came: stop waiting for it
                    self._write_due_ns = None
                    return
                self._write_cv.wait(timeout=0.05)
