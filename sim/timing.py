"""Timing-realistic stamps for sim twins: device clock offset, drift, resets; transport latency, jitter, drops.

The device clock's rate may change: a warm-up after power-on (an exponential approach to ``drift_ppm``)
and a slow temperature wander (a sinusoid), as crystals do. The link may stall: a stall holds every
sample captured during it until it ends, then delivers them at once (a delay burst).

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
    :param drift_ppm: device clock rate error (device runs fast for > 0), once warmed up.
    :param warmup_ppm, warmup_tau_s: the rate error starts ``warmup_ppm`` below ``drift_ppm`` and
        approaches it exponentially with this time constant (e.g. 10 ppm, 300 s: from 30 to 40 ppm).
    :param wander_ppm, wander_period_s: amplitude and period of a sinusoidal rate wander (room temperature).
    :param latency_s: constant transport latency (true capture → host receive).
    :param jitter_s: scale of the extra, one-sided receive delay.
    :param jitter: distribution of that delay: exponential (mean jitter_s), uniform [0, jitter_s],
        or half-normal (sigma jitter_s).
    :param drop_probability: chance that a sample never arrives (its sequence number is skipped).
    :param drop_burst_at_s, drop_burst_s: a burst of lost samples starting at that true time.
    :param burst_probability: chance, per sample, that the link stalls from that sample's capture on …
    :param burst_s: … for a time drawn uniformly from this range (s); samples captured meanwhile arrive at its end.
    :param reset_at_s: true time at which the device clock resets to zero (None: never).
    :param seed: seed of the generator behind jitter and drops.
    """

    offset_s: float = 0.0
    drift_ppm: float = 0.0
    warmup_ppm: float = 0.0
    warmup_tau_s: float = 300.0
    wander_ppm: float = 0.0
    wander_period_s: float = 1200.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    jitter: Literal["exponential", "uniform", "halfnormal"] = "exponential"
    drop_probability: float = 0.0
    drop_burst_at_s: float | None = None
    drop_burst_s: float = 0.0
    burst_probability: float = 0.0
    burst_s: tuple[float, float] = (0.02, 0.08)
    reset_at_s: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if self.jitter not in ("exponential", "uniform", "halfnormal"):
            raise ValueError(f"jitter must be exponential, uniform or halfnormal, got {self.jitter!r}")
        if not 0.0 <= self.drop_probability < 1.0:
            raise ValueError(f"drop_probability must be in [0, 1), got {self.drop_probability}")
        if self.latency_s < 0 or self.jitter_s < 0:
            raise ValueError("latency_s and jitter_s must be ≥ 0")
        if not 0.0 <= self.burst_probability < 1.0:
            raise ValueError(f"burst_probability must be in [0, 1), got {self.burst_probability}")
        if not 0.0 <= self.burst_s[0] <= self.burst_s[1]:
            raise ValueError(f"burst_s must be (low, high) with 0 ≤ low ≤ high, got {self.burst_s}")
        if self.warmup_tau_s <= 0 or self.wander_period_s <= 0:
            raise ValueError("warmup_tau_s and wander_period_s must be > 0")

    @property
    def latency_ns(self) -> int:
        return round(self.latency_s * 1e9)

    def rate_error_ppm(self, t_s: np.ndarray | float) -> np.ndarray | float:
        """Device clock rate error at true time ``t_s`` (ppm): warm-up plus wander around ``drift_ppm``."""
        return (
            self.drift_ppm
            - self.warmup_ppm * np.exp(-np.asarray(t_s) / self.warmup_tau_s)
            + self.wander_ppm * np.sin(2 * np.pi * np.asarray(t_s) / self.wander_period_s)
        )

    def _gained_s(self, t_s: np.ndarray | float) -> np.ndarray:
        """∫₀ᵗ rate error dt: how far the device clock has run ahead of true time by ``t_s`` (s)."""
        t = np.asarray(t_s, dtype=np.float64)
        warm = self.warmup_ppm * self.warmup_tau_s * (1.0 - np.exp(-t / self.warmup_tau_s))
        w = 2 * np.pi / self.wander_period_s
        wander = self.wander_ppm / w * (1.0 - np.cos(w * t))
        return 1e-6 * (self.drift_ppm * t - warm + wander)

    def device_time_ns(self, true_ns: np.ndarray | int) -> np.ndarray | int:
        """Device clock reading (ns) at true times (ns): offset, rate error integrated, reset to zero."""
        t = np.asarray(true_ns, dtype=np.float64) / 1e9
        reading = self.offset_s + t + self._gained_s(t)
        if self.reset_at_s is not None:
            r = self.reset_at_s
            reading = np.where(t >= r, (t - r) + (self._gained_s(t) - self._gained_s(r)), reading)
        out = np.round(reading * 1e9).astype(np.int64)
        return out if isinstance(true_ns, np.ndarray) else int(out)


def stamp_array(model: TimingModel, true_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Array twin of :class:`TimingStamper` for long sessions: (device ns, host receive ns, delivered mask).

    Same model, vectorised (an hour of 30 Hz pairs in milliseconds, for benchmarks); the random draws
    differ from the per-sample stamper's, their distributions do not.

    :param true_ns: true capture times, ns, increasing, shape (N,).
    """
    t_ns = np.asarray(true_ns, dtype=np.int64)
    n = t_ns.size
    rng = np.random.default_rng(model.seed)
    if model.jitter_s == 0:
        extra = np.zeros(n)
    elif model.jitter == "exponential":
        extra = rng.exponential(model.jitter_s, n)
    elif model.jitter == "uniform":
        extra = rng.uniform(0.0, model.jitter_s, n)
    else:
        extra = np.abs(rng.normal(0.0, model.jitter_s, n))
    host = t_ns + np.round((model.latency_s + extra) * 1e9).astype(np.int64)
    if model.burst_probability > 0:
        starts = rng.random(n) < model.burst_probability
        ends = np.where(starts, t_ns + np.round(rng.uniform(*model.burst_s, n) * 1e9).astype(np.int64), -1)
        stall_until = np.maximum.accumulate(ends)  # the latest stall begun at or before each sample
        host = np.where(t_ns < stall_until, np.maximum(host, stall_until), host)
    delivered = rng.random(n) >= model.drop_probability
    if model.drop_burst_at_s is not None:
        t = t_ns / 1e9
        delivered &= ~((t >= model.drop_burst_at_s) & (t < model.drop_burst_at_s + model.drop_burst_s))
    return model.device_time_ns(t_ns), host, delivered


class TimingStamper:
    """Applies a :class:`TimingModel` to true capture times, one sample at a time."""

    def __init__(self, model: TimingModel):
        self.model = model
        self._rng = np.random.default_rng(model.seed)
        self.truth: list[tuple[int, int]] = []  # (seq, true capture host ns) of every delivered sample
        self._stall_until_ns = -1

    def device_time_ns(self, true_ns: int) -> int:
        return int(self.model.device_time_ns(int(true_ns)))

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
        if m.burst_probability > 0 and self._rng.random() < m.burst_probability:
            self._stall_until_ns = max(
                self._stall_until_ns, true_ns + round(self._rng.uniform(*m.burst_s) * 1e9)
            )
        if true_ns < self._stall_until_ns:
            delay = max(delay, self._stall_until_ns - true_ns)
        dropped = self._rng.random() < m.drop_probability
        if m.drop_burst_at_s is not None and m.drop_burst_at_s <= t < m.drop_burst_at_s + m.drop_burst_s:
            dropped = True
        if dropped:
            return None
        self.truth.append((seq, true_ns))
        return self.device_time_ns(true_ns), true_ns + delay
