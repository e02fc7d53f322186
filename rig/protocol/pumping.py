"""The session's pumping (the phantom's "heartbeat"): the protocol's waveform on the regulator.

On a simulated session the control loop steps the waveform once per control period, so the
setpoints land on the world's deterministic timeline; on real time a :class:`drivers.regulator.pump.Pump`
thread writes them on absolute monotonic deadlines. A refused setpoint (a safety trip) ends pumping.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from drivers.base import PressureRegulator, SafetyError
from drivers.clock import Clock
from rig.protocol.spec import Pumping

__all__ = ["SessionPump"]


class SessionPump:
    """Pumps from :meth:`start` to :meth:`stop` (both safe to call when pumping is disabled or off).

    :param pumping: the protocol's waveform; ``regulator``: the (guarded) regulator it drives.
    :param stepped: True: :meth:`update` writes the setpoints from the control loop (sim);
        False: a pump thread does (real time, :meth:`update` does nothing).
    :param event: records a session event (``pump`` at the start).
    """

    def __init__(
        self,
        pumping: Pumping,
        regulator: PressureRegulator,
        clock: Clock,
        *,
        stepped: bool,
        event: Callable[[str, str], None],
    ):
        self.pumping, self.regulator, self.clock = pumping, regulator, clock
        self.stepped, self.event = stepped, event
        self._thread: Any = None
        self.on = False

    def start(self) -> None:
        """Start the waveform at t = 0 now; nothing when the protocol does not pump."""
        pumping = self.pumping
        if not pumping.enabled:
            return
        waveform = pumping.make_waveform()
        if self.stepped:
            self._wave, self._t0_ns, self._next_s = waveform, self.clock.now_ns(), 0.0
        else:
            from drivers.regulator.pump import Pump

            self._thread = Pump(self.regulator, waveform, self.clock)
            self._thread.start()
        self.on = True
        self.event(
            "pump", f"start {pumping.waveform.value} {pumping.freq_hz:g} Hz {pumping.amplitude_bar:g} bar"
        )

    def update(self, now: int) -> None:
        """Write the latest setpoint due by host time ``now`` (ns), if any (stepped pumping only)."""
        if not self.on or self._thread is not None:
            return
        t_s = (now - self._t0_ns) / 1e9
        changes = self._wave.changes(self._next_s, t_s + 1e-9)
        self._next_s = t_s + 1e-9
        if changes:
            try:
                self.regulator.set_pressure(changes[-1].pressure_bar)
            except SafetyError:
                self.on = False

    def stop(self) -> None:
        """Stop writing setpoints (a pump thread also vents the regulator as it stops)."""
        if self.on:
            self.on = False
            if self._thread is not None:
                self._thread.stop()
                self._thread = None
