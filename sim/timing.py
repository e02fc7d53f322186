"""Timing-realistic stamps for sim twins: device clock offset, drift, resets; transport latency, jitter, drops.

Lets the whole time path (device stamps → clock models → aligned capture times) be tested against
known truth: the twin knows the true capture time of every sample it emits.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np


@dataclass(frozen=True, kw_only=True)
class TimingModel:
    """How a simulated device stamps and delivers its samples.

    :param offset_s: device clock reading at true time zero.
    :param drift_ppm: device clock rate error (device runs fast for > 0).
    :param latency_s: constant transport latency (true capture → host receive).
    :param jitter_s: scale of the extra, one-sided receive delay.
    :param jitter: distribution of that delay: exponential (mean jitter_s), uniform [0, jitter_s],
        or half-normal (sigma jitter_s).
    :param drop_probability: chance that a sample never arrives (its sequence number is skipped).
    :param drop_burst_at_s, drop_burst_s: a burst of lost samples starting at that true time.
    :param reset_at_s: true time at which the device clock resets to zero (None: never).
    :param seed: seed of the generator behind jitter and drops.
    """

    offset_s: float = 0.0
    drift_ppm: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    jitter: Literal["exponential", "uniform", "halfnormal"] = "exponential"
    drop_probability: float = 0.0
    drop_burst_at_s: float | None = None
    drop_burst_s: float = 0.0
    reset_at_s: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if self.jitter not in ("exponential", "uniform", "halfnormal"):
            raise ValueError(f"jitter must be exponential, uniform or halfnormal, got {self.jitter!r}")
        if not 0.0 <= self.drop_probability < 1.0:
            raise ValueError(f"drop_probability must be in [0, 1), got {self.drop_probability}")
        if self.latency_s < 0 or self.jitter_s < 0:
            raise ValueError("latency_s and jitter_s must be ≥ 0")

    @property
    def latency_ns(self) -> int:
        return round(self.latency_s * 1e9)


class TimingStamper:
    """Applies a :class:`TimingModel` to true capture times, one sample at a time."""

    def __init__(self, model: TimingModel):
        self.model = model
        self._rng = np.random.default_rng(model.seed)
        self.truth: list[tuple[int, int]] = []  # (seq, true capture host ns) of every delivered sample

    def device_time_ns(self, true_ns: int) -> int:
        m = self.model
        t = true_ns / 1e9
        if m.reset_at_s is not None and t >= m.reset_at_s:
            return round((t - m.reset_at_s) * (1 + m.drift_ppm * 1e-6) * 1e9)
        return round((m.offset_s + t * (1 + m.drift_ppm * 1e-6)) * 1e9)

    def _delay_ns(self) -> int:
        m = self.model
        if m.jitter_s == 0:
            extra = 0.0
        elif m.jitter == "exponential":
            extra = self._rng.exponential(m.jitter_s)
        elif m.jitter == "uniform":
            extra = self._rng.uniform(0.0, m.jitter_s)
        else:
            extra = abs(self._rng.normal(0.0, m.jitter_s))
        return round((m.latency_s + extra) * 1e9)

    def stamp(self, true_ns: int, seq: int) -> tuple[int, int] | None:
        """(device time, host receive time) in ns for a sample captured at ``true_ns``; None if dropped."""
        m = self.model
        t = true_ns / 1e9
        delay = self._delay_ns()
        dropped = self._rng.random() < m.drop_probability
        if m.drop_burst_at_s is not None and m.drop_burst_at_s <= t < m.drop_burst_at_s + m.drop_burst_s:
            dropped = True
        if dropped:
            return None
        self.truth.append((seq, true_ns))
        return self.device_time_ns(true_ns), true_ns + delay
