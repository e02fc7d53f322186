"""Python's garbage-collector pauses, timed: when each collection ran, which generation, how long.

The soak uses it to ask whether a reply logged late coincides with a collection (a full one holds
the GIL for as long as it walks every tracked object, so every thread of the process waits).
"""

from __future__ import annotations

import gc
import time
from dataclasses import dataclass, field


@dataclass
class GcPauses:
    """Installs a ``gc.callbacks`` hook; ``pauses`` holds (start monotonic ns, generation, seconds) of every
    collection of ``min_generation`` or older, and of any younger one that lasted ``long_s`` or more."""

    min_generation: int = 2
    long_s: float = 0.005
    pauses: list[tuple[int, int, float]] = field(default_factory=list)
    _t0: int = 0

    def _hook(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.monotonic_ns()
        elif self._t0:
            seconds = (time.monotonic_ns() - self._t0) / 1e9
            if info["generation"] >= self.min_generation or seconds >= self.long_s:
                self.pauses.append((self._t0, info["generation"], seconds))
            self._t0 = 0

    def install(self) -> GcPauses:
        gc.callbacks.append(self._hook)
        return self


def near(pauses: list[tuple[int, int, float]], t_ns: int, *, before_ns: int, after_ns: int) -> bool:
    """Whether a pause overlaps [t - before, t + after] (monotonic ns)."""
    return any(s - after_ns <= t_ns and t_ns - before_ns <= s + round(d * 1e9) for s, _g, d in pauses)
