"""A heartbeat that is not a metronome: a pump wave whose beats vary in rate and size, riding on breathing.

Real physiological motion is not exactly periodic: beat-to-beat intervals and strengths vary by a few
to ten percent, and breathing (~0.25 Hz) adds a slow swell. :class:`PhysiologicalWave` wraps a square
or sine pump wave: beat ``k`` lasts ``(1 + rate_jitter·n_k) / freq_hz`` and reaches ``(1 +
amplitude_jitter·m_k)`` of the amplitude (``n_k``, ``m_k`` seeded standard normals clipped at ±2.5σ),
and ``breathing_bar × (1 − cos 2π f_b t) / 2`` is added, its rate jittered per breath the same way.
The schedule is a pure function of the seed, sampled at ``update_rate_hz`` (a write only where the
setpoint changes).

>>> wave = PhysiologicalWave(rate_jitter=0.0, amplitude_jitter=0.0, breathing_bar=0.0)
>>> [round(wave.value(t), 3) for t in (0.1, 0.3, 0.6)]
[0.15, 0.0, 0.15]
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from drivers.regulator.waveform import SetpointChange, _check_finite, _check_positive, _grid

__all__ = ["PhysiologicalWave"]

_CLIP = 2.5  # jitter draws are clipped at ±2.5σ: no beat of zero length or negative pressure


@dataclass(frozen=True, kw_only=True)
class PhysiologicalWave:
    """A pump wave with beat-to-beat rate and amplitude variability, plus a breathing swell (see module doc).

    :param shape: "square" (``duty`` high) or "sine" within each beat.
    :param rate_jitter, amplitude_jitter: σ of the beat length and of the beat amplitude, relative.
    :param breathing_hz, breathing_bar: the breathing component (0 bar: none).
    """

    freq_hz: float = 2.0
    amplitude_bar: float = 0.15
    duty: float = 0.5
    offset_bar: float = 0.0
    shape: Literal["square", "sine"] = "square"
    rate_jitter: float = 0.05
    amplitude_jitter: float = 0.1
    breathing_hz: float = 0.25
    breathing_bar: float = 0.03
    seed: int = 0
    update_rate_hz: float = 50.0
    _beats: list[float] = field(default_factory=lambda: [0.0], init=False, repr=False, compare=False)
    _gains: list[float] = field(default_factory=list, init=False, repr=False, compare=False)
    _breaths: list[float] = field(default_factory=lambda: [0.0], init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("freq_hz", "breathing_hz", "update_rate_hz"):
            _check_positive("PhysiologicalWave", name, getattr(self, name))
        for name in ("amplitude_bar", "offset_bar", "breathing_bar", "rate_jitter", "amplitude_jitter"):
            _check_finite("PhysiologicalWave", name, getattr(self, name))
        if not (0 <= self.rate_jitter < 0.3 and 0 <= self.amplitude_jitter < 0.3 and self.breathing_bar >= 0):
            raise ValueError("PhysiologicalWave: expected rate_jitter and amplitude_jitter in [0, 0.3) and "
                             f"breathing_bar >= 0, got {self.rate_jitter}, {self.amplitude_jitter}, {self.breathing_bar}")  # fmt: skip
        if not 0.0 < self.duty < 1.0:
            raise ValueError(f"PhysiologicalWave.duty: expected a fraction in (0, 1), got {self.duty!r}")
        if self.shape not in ("square", "sine"):
            raise ValueError(f"PhysiologicalWave.shape: expected 'square' or 'sine', got {self.shape!r}")
        object.__setattr__(self, "_rng", np.random.default_rng([self.seed, 0xBEA7]))

    @property
    def max_bar(self) -> float:
        return self.offset_bar + self.amplitude_bar * (1 + _CLIP * self.amplitude_jitter) + self.breathing_bar

    @property
    def min_bar(self) -> float:
        return self.offset_bar

    def _draw(self) -> float:
        return float(np.clip(self._rng.standard_normal(), -_CLIP, _CLIP))  # type: ignore[attr-defined]

    def _extend(self, t_s: float) -> None:
        """Draw beats and breaths (in one seeded order) until both cover ``t_s``."""
        while self._beats[-1] <= t_s or self._breaths[-1] <= t_s:
            if self._beats[-1] <= t_s:
                self._beats.append(self._beats[-1] + (1 + self.rate_jitter * self._draw()) / self.freq_hz)
                self._gains.append(1 + self.amplitude_jitter * self._draw())
            if self._breaths[-1] <= t_s:
                self._breaths.append(self._breaths[-1] + (1 + self.rate_jitter * self._draw()) / self.breathing_hz)

    def value(self, t_s: float) -> float:
        t_s = max(t_s, 0.0)
        self._extend(t_s)
        k = bisect_right(self._beats, t_s) - 1
        start, end = self._beats[k], self._beats[k + 1]
        phase = (t_s - start) / (end - start)
        beat = (phase < self.duty) if self.shape == "square" else (1 - math.cos(2 * math.pi * phase)) / 2
        j = bisect_right(self._breaths, t_s) - 1
        b0, b1 = self._breaths[j], self._breaths[j + 1]
        breath = (1 - math.cos(2 * math.pi * (t_s - b0) / (b1 - b0))) / 2
        return self.offset_bar + self.amplitude_bar * self._gains[k] * float(beat) + self.breathing_bar * breath

    def changes(self, t0_s: float, t1_s: float) -> list[SetpointChange]:
        rate = self.update_rate_hz
        out = []
        for k in _grid(t0_s, t1_s, rate):
            p = self.value(k / rate)
            if k == 0 or p != self.value((k - 1) / rate):
                out.append(SetpointChange(k / rate, p))
        return out
