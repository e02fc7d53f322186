"""One clock abstraction for the whole bench: host monotonic time and sleeping until a deadline.

Real drivers and protocol-level simulators use :class:`MonotonicClock` (paced to the wall clock).
The in-process simulation provides a clock of the same shape that free-runs in sim time.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """Source of host time in ns (``CLOCK_MONOTONIC`` or simulated)."""

    def now_ns(self) -> int:
        """Current host time in ns."""
        ...

    def sleep_until_ns(self, t_ns: int) -> None:
        """Block until host time reaches ``t_ns`` (absolute deadline, so no drift accumulates)."""
        ...


class MonotonicClock:
    """The host's ``CLOCK_MONOTONIC``; sleeps with absolute deadlines."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until_ns(self, t_ns: int) -> None:
        while True:
            remaining = t_ns - time.monotonic_ns()
            if remaining <= 0:
                return
            # sleep most of the way, then spin the last 0.5 ms for sub-ms edges
            if remaining > 1_500_000:
                time.sleep((remaining - 1_000_000) / 1e9)
            elif remaining > 500_000:
                time.sleep(0.0002)


MONOTONIC = MonotonicClock()
