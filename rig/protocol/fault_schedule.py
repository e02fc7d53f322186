"""When a session's injected sim faults fire: at a session time, or some time after a phase starts.

The runner asks :meth:`FaultSchedule.due` every control period; only simulated benches take faults
(:mod:`sim.faults`), so the simulator is imported only when one fires.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

__all__ = ["FaultSchedule"]


class FaultSchedule:
    """The pending faults of one session, each with its firing time in clock ns.

    :param faults: :class:`sim.faults.Fault` objects (``at_s`` after the start, or ``phase`` +
        ``occurrence`` + ``after_s``).
    """

    def __init__(self, faults: Sequence[Any]):
        self.faults = list(faults)
        self._timed: list[tuple[int, Any]] = []
        self._phase_counts: dict[str, int] = {}

    def start(self, t0_ns: int) -> None:
        """Schedule the faults given at a session time."""
        self._timed = [(t0_ns + round(f.at_s * 1e9), f) for f in self.faults if f.at_s is not None]

    @property
    def pending(self) -> bool:
        return bool(self._timed)

    def phase_started(self, name: str, now_ns: int) -> None:
        """Schedule the faults tied to this occurrence of phase ``name``."""
        count = self._phase_counts.get(name, 0)
        self._phase_counts[name] = count + 1
        for fault in self.faults:
            if fault.phase == name and fault.occurrence == count:
                self._timed.append((now_ns + round(fault.after_s * 1e9), fault))

    def apply_due(
        self,
        now_ns: int,
        *,
        devices: Mapping[str, Any],
        sleep_until_ns: Callable[[int], None],
        event: Callable[..., None],
    ) -> None:
        """Inject every fault whose time has come, recording a ``fault_injected`` event for each."""
        due = [f for t, f in self._timed if now_ns >= t]
        if not due:
            return
        from sim.faults import FaultKind, inject

        self._timed = [(t, f) for t, f in self._timed if now_ns < t]
        for fault in due:
            if fault.kind is FaultKind.LOOP_STALL:
                event(
                    "fault_injected",
                    f"loop_stall: control loop silent for {fault.duration_s:g} s",
                    source="sim",
                )
                sleep_until_ns(now_ns + round(fault.duration_s * 1e9))
            else:
                d = devices
                detail = inject(fault, ft=d["ft"], arm=d["arm"], regulator=d["regulator"])
                event("fault_injected", f"{fault.kind.value}: {detail}", source="sim")
