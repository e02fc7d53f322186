"""Pressure waveforms for the pumping heart: square, sine and a user table, as pure functions of time.

Every waveform spans ``[offset_bar, offset_bar + amplitude_bar]`` (amplitude is peak to peak), so the
default square wave goes 0 → 0.15 bar → 0 at 2 Hz. Each one answers two questions:

- :meth:`value`: the setpoint at time ``t_s`` after the start (for plots and checks);
- :meth:`changes`: the times in ``[t0_s, t1_s)`` at which a scheduler should write a new setpoint, and
  the setpoint to write. Square and step-table waves change only at their edges; sine and linear
  tables are sampled on a grid at ``update_rate_hz``. Times come from integer indices (k × period),
  never from summing intervals, so schedules do not drift.

>>> wave = SquareWave()
>>> [(c.t_s, c.pressure_bar) for c in wave.changes(0.0, 0.6)]
[(0.0, 0.15), (0.25, 0.0), (0.5, 0.15)]
>>> wave.value(0.3)
0.0
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, NamedTuple, Protocol

import numpy as np

__all__ = ["SetpointChange", "SineWave", "SquareWave", "TableWave", "Waveform", "load_table_csv"]


class SetpointChange(NamedTuple):
    """Write ``pressure_bar`` at ``t_s`` seconds after the waveform's start."""

    t_s: float
    pressure_bar: float


class Waveform(Protocol):
    """What the pump scheduler needs from a waveform."""

    @property
    def max_bar(self) -> float:
        """Highest setpoint the waveform ever asks for."""
        ...

    @property
    def min_bar(self) -> float:
        """Lowest setpoint the waveform ever asks for."""
        ...

    def value(self, t_s: float) -> float:
        """Setpoint at ``t_s`` seconds after the start, bar."""
        ...

    def changes(self, t0_s: float, t1_s: float) -> list[SetpointChange]:
        """Setpoint writes due in ``[t0_s, t1_s)``, in time order."""
        ...


def _check_positive(owner: str, name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{owner}.{name}: expected a finite number > 0, got {value!r}")


def _check_finite(owner: str, name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{owner}.{name}: expected a finite number, got {value!r}")


def _grid(t0_s: float, t1_s: float, rate_hz: float) -> range:
    """Indices k with t0 <= k / rate < t1."""
    return range(max(0, math.ceil(t0_s * rate_hz - 1e-9)), max(0, math.ceil(t1_s * rate_hz - 1e-9)))


@dataclass(frozen=True, kw_only=True)
class SquareWave:
    """High (offset + amplitude) for the first ``duty`` of each period, low (offset) for the rest.

    :param freq_hz: repetition rate; ``duty``: high fraction of the period, in (0, 1).
    """

    freq_hz: float = 2.0
    amplitude_bar: float = 0.15
    duty: float = 0.5
    offset_bar: float = 0.0

    def __post_init__(self) -> None:
        _check_positive("SquareWave", "freq_hz", self.freq_hz)
        _check_finite("SquareWave", "amplitude_bar", self.amplitude_bar)
        _check_finite("SquareWave", "offset_bar", self.offset_bar)
        if not 0.0 < self.duty < 1.0:
            raise ValueError(f"SquareWave.duty: expected a fraction in (0, 1), got {self.duty!r}")

    @property
    def max_bar(self) -> float:
        return max(self.offset_bar, self.offset_bar + self.amplitude_bar)

    @property
    def min_bar(self) -> float:
        return min(self.offset_bar, self.offset_bar + self.amplitude_bar)

    def value(self, t_s: float) -> float:
        phase = (t_s * self.freq_hz) % 1.0
        return self.offset_bar + (self.amplitude_bar if phase < self.duty else 0.0)

    def changes(self, t0_s: float, t1_s: float) -> list[SetpointChange]:
        period = 1.0 / self.freq_hz
        high, low = self.offset_bar + self.amplitude_bar, self.offset_bar
        out: list[SetpointChange] = []
        for k in range(max(0, math.floor(t0_s * self.freq_hz) - 1), math.ceil(t1_s * self.freq_hz) + 1):
            for t, p in ((k * period, high), ((k + self.duty) * period, low)):
                if t0_s <= t < t1_s:
                    out.append(SetpointChange(t, p))
        return out


@dataclass(frozen=True, kw_only=True)
class SineWave:
    """``offset + amplitude × (1 − cos 2πft) / 2``: starts at the low value, sampled at ``update_rate_hz``."""

    freq_hz: float = 2.0
    amplitude_bar: float = 0.15
    offset_bar: float = 0.0
    update_rate_hz: float = 50.0

    def __post_init__(self) -> None:
        _check_positive("SineWave", "freq_hz", self.freq_hz)
        _check_positive("SineWave", "update_rate_hz", self.update_rate_hz)
        _check_finite("SineWave", "amplitude_bar", self.amplitude_bar)
        _check_finite("SineWave", "offset_bar", self.offset_bar)

    @property
    def max_bar(self) -> float:
        return max(self.offset_bar, self.offset_bar + self.amplitude_bar)

    @property
    def min_bar(self) -> float:
        return min(self.offset_bar, self.offset_bar + self.amplitude_bar)

    def value(self, t_s: float) -> float:
        return (
            self.offset_bar + self.amplitude_bar * (1.0 - math.cos(2.0 * math.pi * self.freq_hz * t_s)) / 2.0
        )

    def changes(self, t0_s: float, t1_s: float) -> list[SetpointChange]:
        rate = self.update_rate_hz
        return [SetpointChange(k / rate, self.value(k / rate)) for k in _grid(t0_s, t1_s, rate)]


@dataclass(frozen=True, kw_only=True)
class TableWave:
    """A user table of (time, pressure) points, held as steps or linearly interpolated.

    :param times_s: strictly increasing, starting at 0.
    :param pressures_bar: one pressure per time.
    :param period_s: repeat the table every ``period_s`` (> last time); None: hold the last value.
    :param interpolation: ``"step"`` writes at the table times; ``"linear"`` samples at ``update_rate_hz``.
    """

    times_s: tuple[float, ...]
    pressures_bar: tuple[float, ...]
    period_s: float | None = None
    interpolation: Literal["step", "linear"] = "step"
    update_rate_hz: float = 50.0

    def __post_init__(self) -> None:
        n = len(self.times_s)
        if n == 0 or n != len(self.pressures_bar):
            raise ValueError(
                f"TableWave: expected as many pressures as times (at least one), got {n} times and "
                f"{len(self.pressures_bar)} pressures"
            )
        if self.times_s[0] != 0.0:
            raise ValueError(f"TableWave.times_s: expected the first time to be 0, got {self.times_s[0]!r}")
        for a, b in zip(self.times_s, self.times_s[1:], strict=False):
            if not b > a:
                raise ValueError(
                    f"TableWave.times_s: expected strictly increasing times, got {a!r} then {b!r}"
                )
        for p in self.pressures_bar:
            _check_finite("TableWave", "pressures_bar", p)
        if self.period_s is not None and not (
            math.isfinite(self.period_s) and self.period_s > self.times_s[-1]
        ):
            raise ValueError(
                f"TableWave.period_s: expected a period longer than the last time {self.times_s[-1]}, "
                f"got {self.period_s!r}"
            )
        if self.interpolation not in ("step", "linear"):
            raise ValueError(
                f"TableWave.interpolation: expected 'step' or 'linear', got {self.interpolation!r}"
            )
        _check_positive("TableWave", "update_rate_hz", self.update_rate_hz)

    @property
    def max_bar(self) -> float:
        return max(self.pressures_bar)

    @property
    def min_bar(self) -> float:
        return min(self.pressures_bar)

    def value(self, t_s: float) -> float:
        if self.period_s is not None:
            t_s = t_s % self.period_s
        times, pressures = np.asarray(self.times_s), np.asarray(self.pressures_bar)
        if self.interpolation == "linear":
            if self.period_s is not None:  # wrap the last segment back to the first point
                times = np.append(times, self.period_s)
                pressures = np.append(pressures, pressures[0])
            return float(np.interp(t_s, times, pressures))
        i = int(np.searchsorted(times, t_s, side="right")) - 1
        return float(pressures[max(i, 0)])

    def changes(self, t0_s: float, t1_s: float) -> list[SetpointChange]:
        if self.interpolation == "linear":
            rate = self.update_rate_hz
            return [SetpointChange(k / rate, self.value(k / rate)) for k in _grid(t0_s, t1_s, rate)]
        if self.period_s is None:
            return [
                SetpointChange(t, p)
                for t, p in zip(self.times_s, self.pressures_bar, strict=True)
                if t0_s <= t < t1_s
            ]
        out: list[SetpointChange] = []
        for k in range(max(0, math.floor(t0_s / self.period_s)), math.ceil(t1_s / self.period_s) + 1):
            for t, p in zip(self.times_s, self.pressures_bar, strict=True):
                tk = k * self.period_s + t
                if t0_s <= tk < t1_s:
                    out.append(SetpointChange(tk, p))
        return out


def load_table_csv(path: str | Path, **options: object) -> TableWave:
    """A :class:`TableWave` from a two-column CSV ``t_s,pressure_bar`` (a header line is allowed)."""
    times: list[float] = []
    pressures: list[float] = []
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8") as f:
            for lineno, row in enumerate(csv.reader(f), start=1):
                if not row or row[0].strip().startswith("#"):
                    continue
                try:
                    t, p = float(row[0]), float(row[1])
                except (ValueError, IndexError):
                    if lineno == 1 and not times:
                        continue  # header
                    raise ValueError(
                        f"{path}:{lineno}: expected two numbers 't_s,pressure_bar', got {row!r}"
                    ) from None
                times.append(t)
                pressures.append(p)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the waveform table ({exc.strerror or exc})") from None
    return TableWave(times_s=tuple(times), pressures_bar=tuple(pressures), **options)  # type: ignore[arg-type]
