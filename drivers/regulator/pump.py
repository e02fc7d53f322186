"""The pumping scheduler: write a waveform's setpoints to a regulator on absolute monotonic deadlines.

Deadline k is ``start_ns + round(t_k × 1e9)`` with ``t_k`` from the waveform's integer-indexed
change times, so a late wake-up never shifts later writes (no drift accumulation). Just before each
deadline the pump reserves the regulator's bus (when it has one) so that no poll is on the wire when
the write is due. The pump measures itself: every setpoint sample the regulator emits during a
scheduled write is paired with its deadline, and the measured pressure stream is kept for a spectrum.

Stopping, finishing ``duration_s`` and any error all vent the regulator.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.base import PressureRegulator, PressureSample, SafetyError, Sample
from drivers.clock import MONOTONIC, Clock
from drivers.regulator.waveform import Waveform
from drivers.threads import join_started

__all__ = ["Pump", "PumpReport", "dominant_frequency_hz"]

_SLICE_NS = 50_000_000  # longest single sleep, so that stop() is honoured within 50 ms
#: per-write timings kept for the report: the last ~17 min of a 2 Hz square wave (4 writes a second)
HISTORY_WRITES = 4096
#: pressure samples kept for the spectrum: minutes at the pollers' rates, a 2 Hz peak resolved to < 0.01 Hz
HISTORY_SAMPLES = 8192


@dataclass(frozen=True, kw_only=True)
class PumpReport:
    """What a pump run did: write-time offsets from the ideal deadlines and the measured spectrum peak.

    :param offsets_ns: per scheduled write, the setpoint's recorded write time minus its deadline, ns.
    :param bus_wait_ns: per scheduled write, how long reserving the regulator's bus took (a poll on
        the wire), ns; ``wake_ns``: when the final sleep returned, minus the deadline, ns. They tell a
        late write's cause: the link, or the thread waking late.
    :param skipped: changes dropped because the next one was already due (the pump fell behind).
    :param measured_peak_hz: strongest non-DC frequency of the measured pressure (None: too few samples).
    :param total_writes: scheduled writes since the start; the per-write tuples keep the last
        :data:`HISTORY_WRITES` of them and the spectrum the last :data:`HISTORY_SAMPLES` pressure samples,
        so that an hour of pumping holds the same memory as a minute (``measured_samples`` counts all).
    """

    start_ns: int
    realtime: bool
    deadlines_ns: tuple[int, ...]
    offsets_ns: tuple[int, ...]
    bus_wait_ns: tuple[int, ...]
    wake_ns: tuple[int, ...]
    skipped: int
    measured_samples: int
    measured_peak_hz: float | None
    total_writes: int

    @property
    def writes(self) -> int:
        """Scheduled writes since the start (the offsets cover the last :data:`HISTORY_WRITES`)."""
        return self.total_writes

    def offset_ms(self, q: float) -> float:
        """The ``q``-th percentile (0..100) of the absolute write-time offsets, ms."""
        if not self.offsets_ns:
            return float("nan")
        return float(np.percentile(np.abs(np.asarray(self.offsets_ns, dtype=float)), q)) / 1e6

    def summary(self) -> str:
        """One line for a terminal."""
        peak = "n/a" if self.measured_peak_hz is None else f"{self.measured_peak_hz:.3f} Hz"
        last = f" (last {len(self.offsets_ns)})" if len(self.offsets_ns) < self.writes else ""
        return (
            f"{self.writes} setpoint writes, |offset|{last} p50 {self.offset_ms(50):.3f} ms, p99 {self.offset_ms(99):.3f} ms, "
            f"max {self.offset_ms(100):.3f} ms, {self.skipped} skipped; {self.measured_samples} pressure samples, "
            f"spectrum peak {peak}"
            + ("" if self.realtime else " (normal priority: grant rtprio for tighter edges)")
        )


def dominant_frequency_hz(
    t_ns: np.ndarray, values: np.ndarray, *, rate_hz: float | None = None
) -> float | None:
    """Strongest non-DC frequency of an irregularly sampled signal, Hz (None with < 16 samples).

    ``t_ns`` shape (N,) int host ns, ``values`` shape (N,). The signal is resampled on a uniform grid
    at ``rate_hz`` (default: the median sample rate), Hann-windowed, and the peak bin is refined by a
    parabola through its neighbours.
    """
    t = (np.asarray(t_ns, dtype=np.int64) - int(np.asarray(t_ns)[0])).astype(float) / 1e9
    v = np.asarray(values, dtype=float)
    if t.size < 16 or t[-1] <= 0:
        return None
    rate = rate_hz or 1.0 / float(np.median(np.diff(t)))
    n = int(t[-1] * rate)
    grid = np.arange(n) / rate
    u = np.interp(grid, t, v)
    u = (u - u.mean()) * np.hanning(n)
    mag = np.abs(np.fft.rfft(u))
    mag[0] = 0.0
    i = int(np.argmax(mag))
    shift = 0.0
    if 0 < i < mag.size - 1:
        a, b, c = np.log(mag[i - 1 : i + 2] + 1e-300)
        denom = a - 2 * b + c
        shift = 0.5 * (a - c) / denom if denom != 0 else 0.0
    return float((i + shift) * rate / n)


class Pump:
    """Drive ``regulator`` with ``waveform`` in a background thread.

    :param regulator: any :class:`~drivers.base.PressureRegulator`; it should be connected and configured.
    :param waveform: what to write (:mod:`drivers.regulator.waveform`).
    :param clock: deadline clock (the regulator should stamp with the same one).
    :param duration_s: stop (and vent) this long after the start; None: run until :meth:`stop`.
    :param lead_in_s: delay between :meth:`start` and the first deadline, so that the first write is on time.
    :param bus_guard_s: how long before a deadline the regulator's bus is reserved (> one poll round trip).
    :param quiet_s: how long before a deadline the regulator's poller starts no read (it reads right
        after the write instead); capped at half the time between writes.
    :param realtime: ask for SCHED_FIFO priority for the schedule thread (Linux; needs root, CAP_SYS_NICE
        or an rtprio limit; without it the pump runs at normal priority and says so in its report).
    """

    def __init__(
        self,
        regulator: PressureRegulator,
        waveform: Waveform,
        clock: Clock = MONOTONIC,
        *,
        duration_s: float | None = None,
        lead_in_s: float = 0.05,
        bus_guard_s: float = 0.015,
        quiet_s: float = 0.03,
        realtime: bool = True,
    ):
        if duration_s is not None and not duration_s > 0:
            raise ValueError(f"Pump.duration_s: expected a number of seconds > 0 or None, got {duration_s!r}")
        if not lead_in_s >= 0 or not bus_guard_s >= 0:
            raise ValueError(
                f"Pump: lead_in_s and bus_guard_s must be >= 0, got {lead_in_s!r}, {bus_guard_s!r}"
            )
        self.regulator, self.waveform, self.clock = regulator, waveform, clock
        self.duration_s, self.lead_in_s, self.bus_guard_s = duration_s, lead_in_s, bus_guard_s
        self.quiet_s = quiet_s
        self.want_realtime = realtime
        self.realtime = False
        self.start_ns = 0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        # bounded: a session pumps for an hour (the soak bench measured 15 MB/h with plain lists)
        self._deadlines: deque[int] = deque(maxlen=HISTORY_WRITES)
        self._offsets: deque[int] = deque(maxlen=HISTORY_WRITES)
        self._bus_wait: deque[int] = deque(maxlen=HISTORY_WRITES)
        self._wake: deque[int] = deque(maxlen=HISTORY_WRITES)
        self._measured_t: deque[int] = deque(maxlen=HISTORY_SAMPLES)
        self._measured_p: deque[float] = deque(maxlen=HISTORY_SAMPLES)
        self._writes = 0
        self._samples = 0
        self._skipped = 0
        self._pending_deadline: int | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """Check the waveform against the regulator's limits, then start the schedule thread."""
        high, low = self.waveform.max_bar, self.waveform.min_bar
        limit = getattr(self.regulator, "max_pressure_bar", None)
        if limit is not None and high > limit:
            raise SafetyError(
                f"{self.regulator}: waveform peak {high:g} bar is above max_pressure_bar = {limit:g} bar"
            )
        floor = getattr(self.regulator, "min_pressure_bar", None)
        if floor is not None and low < floor:
            raise SafetyError(
                f"{self.regulator}: waveform low {low:g} bar is below min_pressure_bar = {floor:g} bar"
            )
        if self._thread is not None:
            raise RuntimeError("Pump.start: already started (make a new Pump)")
        self.regulator.subscribe(self._on_sample)
        self.start_ns = self.clock.now_ns() + round(self.lead_in_s * 1e9)
        self._thread = threading.Thread(target=self._run, name="pump", daemon=True)
        self._thread.start()

    def stop(self) -> PumpReport:
        """Stop the schedule and vent; returns the report (the error, if any, stays in ``error``)."""
        self._stop.set()
        self._join(None)
        return self.report()

    def wait(self, timeout_s: float | None = None) -> PumpReport:
        """Wait for ``duration_s`` to run out; raises the error that stopped the pump, if any."""
        self._join(timeout_s)
        if self.error is not None:
            raise self.error
        return self.report()

    def report(self) -> PumpReport:
        with self._lock:
            peak = (
                dominant_frequency_hz(np.asarray(self._measured_t), np.asarray(self._measured_p))
                if len(self._measured_t) >= 16
                else None
            )
            return PumpReport(
                start_ns=self.start_ns,
                realtime=self.realtime,
                deadlines_ns=tuple(self._deadlines),
                offsets_ns=tuple(self._offsets),
                bus_wait_ns=tuple(self._bus_wait),
                wake_ns=tuple(self._wake),
                skipped=self._skipped,
                measured_samples=self._samples,
                measured_peak_hz=peak,
                total_writes=self._writes,
            )

    # ------------------------------------------------------------------ internals
    def _join(self, timeout_s: float | None) -> None:
        thread = self._thread
        if join_started(thread, timeout_s):
            self.regulator.unsubscribe(self._on_sample)

    def _on_sample(self, sample: Sample) -> None:
        if not isinstance(sample, PressureSample):
            return
        with self._lock:
            if sample.kind == "setpoint":
                if self._pending_deadline is not None and threading.current_thread() is self._thread:
                    self._deadlines.append(self._pending_deadline)
                    self._offsets.append(sample.t_host_ns - self._pending_deadline)
                    self._writes += 1
            else:
                self._measured_t.append(sample.t_host_ns)
                self._measured_p.append(sample.pressure_bar)
                self._samples += 1

    def _sleep_until(self, t_ns: int) -> bool:
        """Sleep until ``t_ns`` in slices; False when stop() was called meanwhile."""
        while not self._stop.is_set():
            now = self.clock.now_ns()
            if now >= t_ns:
                return True
            self.clock.sleep_until_ns(min(t_ns, now + _SLICE_NS))
        return False

    def _raise_priority(self) -> bool:
        """SCHED_FIFO for this thread, so that a loaded machine does not delay its wake-ups."""
        if not self.want_realtime or not hasattr(os, "sched_setscheduler"):
            return False
        try:
            os.sched_setscheduler(
                0, os.SCHED_FIFO, os.sched_param(min(10, os.sched_get_priority_max(os.SCHED_FIFO)))
            )
        except OSError:
            return False
        return True

    def _run(self) -> None:
        self.realtime = self._raise_priority()
        reserve: Any = getattr(self.regulator, "reserve_bus", None)
        announce: Any = getattr(self.regulator, "announce_write", None)
        previous_ns = self.start_ns - round(self.quiet_s * 2e9)
        guard_ns = round(self.bus_guard_s * 1e9)
        chunk_s = 1.0
        t0_s = 0.0
        try:
            while not self._stop.is_set():
                t1_s = t0_s + chunk_s if self.duration_s is None else min(t0_s + chunk_s, self.duration_s)
                changes = self.waveform.changes(t0_s, t1_s)
                for i, change in enumerate(changes):
                    deadline = self.start_ns + round(change.t_s * 1e9)
                    if i + 1 < len(changes) and self.clock.now_ns() >= self.start_ns + round(
                        changes[i + 1].t_s * 1e9
                    ):
                        self._skipped += 1  # fell behind: the next change is already due
                        continue
                    if announce is not None:
                        announce(deadline, quiet_s=min(self.quiet_s, (deadline - previous_ns) / 2e9))
                    previous_ns = deadline
                    if not self._sleep_until(deadline - guard_ns):
                        break
                    asked = self.clock.now_ns()
                    with reserve() if reserve is not None else contextlib.nullcontext():
                        got = self.clock.now_ns()
                        self.clock.sleep_until_ns(deadline)
                        with self._lock:
                            self._bus_wait.append(got - asked)
                            self._wake.append(self.clock.now_ns() - deadline)
                            self._pending_deadline = deadline
                        try:
                            self.regulator.set_pressure(change.pressure_bar)
                        finally:
                            with self._lock:
                                self._pending_deadline = None
                t0_s = t1_s
                if self.duration_s is not None and t0_s >= self.duration_s:
                    self._sleep_until(self.start_ns + round(self.duration_s * 1e9))
                    break
        except BaseException as exc:  # noqa: BLE001 - reported through wait() after venting
            self.error = exc
        finally:
            if announce is not None:
                announce(None)
            try:
                self.regulator.vent()
            except Exception as exc:  # noqa: BLE001
                if self.error is None:
                    self.error = exc
