"""The Elfin driver's state polling: one thread reading pose, joints and FSM state at the poll rate.

A mixin of :class:`drivers.elfin.driver.ElfinArm` (it uses the arm's link, counters and events);
waiters block on a condition until a poll newer than their request satisfies them."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from drivers.base import (
    ArmStateSample,
    DeviceStatus,
    DeviceTimeoutError,
    DriverError,
)
from drivers.elfin.config import ElfinMotionBlockedError
from drivers.elfin.dialects import PolledState

__all__ = ["PolledSample", "StatePolling"]


@dataclass(frozen=True)
class PolledSample:
    sample: ArmStateSample
    state: PolledState
    epoch: int


class StatePolling:
    """State polling of an :class:`~drivers.elfin.driver.ElfinArm` (see the module docstring)."""

    # ------------------------------------------------------------------ polling
    def _poll_once(self) -> PolledSample:
        exchanges = [self._request(r) for r in self.dialect.poll_requests()]
        state = self.dialect.parse_poll([e.reply for e in exchanges], device=str(self))
        first, pose = exchanges[0], exchanges[self.dialect.pose_index]
        newly_latched = None
        with self._cv:
            sample = ArmStateSample(
                t_device_ns=(pose.t_send_ns + pose.t_recv_ns) // 2,
                t_host_ns=exchanges[-1].t_recv_ns,
                seq=self._seq,
                joints_deg=state.joints_deg,
                pose=state.pose,
                fsm=state.fsm,
                moving=state.moving,
                error=state.error,
                estop=state.estop,
                error_code=state.error_code,
            )
            self._seq += 1
            if (state.estop or state.error) and self._latch is None and first.epoch >= self._latch_from_epoch:
                kind = "estop" if state.estop else "error"
                newly_latched = kind, f"{kind} seen (FSM {state.fsm}, error code {state.error_code})"
                self._latch = newly_latched[1]
            poll = PolledSample(sample, state, first.epoch)
            self._latest = poll
            self._cv.notify_all()
        self._emit(sample)
        if newly_latched:
            self._event(newly_latched[0], f"{newly_latched[1]}; motion blocked until reset()")
        return poll

    def _latest_state_ready(self) -> bool:
        latest = self._latest
        return latest is not None and latest.state.ready

    def _wait_state(
        self, pred: Callable[[PolledState], bool], timeout_s: float, what: str, *, fail_on_latch: bool
    ) -> PolledState:
        """Wait for a poll sent after the last acknowledged command that satisfies ``pred``."""
        epoch = self._epoch
        deadline = time.monotonic() + timeout_s
        period = 1.0 / self.config.poll_rate_hz
        while True:
            if self.status is DeviceStatus.RUNNING:
                with self._cv:
                    self._cv.wait_for(
                        lambda: self._fresh(epoch, pred, fail_on_latch),
                        timeout=max(0.0, deadline - time.monotonic()),
                    )
            else:
                self._poll_once()
            latest = self._latest
            if fail_on_latch and self._latch is not None:
                raise ElfinMotionBlockedError(str(self), f"waiting for {what}", self._latch)
            if latest is not None and latest.epoch >= epoch and pred(latest.state):
                return latest.state
            if time.monotonic() >= deadline:
                state = f"FSM {latest.state.fsm}" if latest else "no state"
                raise DeviceTimeoutError(
                    f"{self}: gave up waiting for {what} after {timeout_s:g} s ({state})"
                )
            if self.status is not DeviceStatus.RUNNING:
                time.sleep(period)

    def _fresh(self, epoch: int, pred: Callable[[PolledState], bool], fail_on_latch: bool) -> bool:
        if fail_on_latch and self._latch is not None:
            return True
        latest = self._latest
        return latest is not None and latest.epoch >= epoch and pred(latest.state)

    def _poll_loop(self) -> None:
        period = 1.0 / self.config.poll_rate_hz
        next_t = time.monotonic()
        while not self._stop_poll.is_set():
            try:
                self._poll_once()
                self._last_poll_error = ""
            except DriverError as exc:
                self.poll_errors += 1
                if self._link_up and str(exc) != self._last_poll_error:  # link faults have their own events
                    self._last_poll_error = str(exc)
                    self._event("poll_error", str(exc))
                if not self._link_up:
                    self._stop_poll.wait(self.config.reconnect_interval_s)
                    next_t = time.monotonic()
                    continue
            next_t += period
            delay = next_t - time.monotonic()
            if delay < 0:  # overran: skip the missed slots rather than bunching up
                next_t, delay = time.monotonic(), 0.0
            self._stop_poll.wait(delay)
