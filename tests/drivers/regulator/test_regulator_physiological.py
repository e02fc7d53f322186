"""The physiological pump wave: seeded, beats that vary in length and size, breathing, bounded setpoints."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.regulator.physiological import PhysiologicalWave
from rig.protocol.files import load_protocol
from rig.protocol.spec import ProtocolError


def rising_edges(wave: PhysiologicalWave, t1_s: float, rate_hz: float = 1000.0) -> np.ndarray:
    t = np.arange(0, t1_s, 1 / rate_hz)
    high = np.array([wave.value(x) for x in t]) > wave.offset_bar + wave.breathing_bar + 0.5 * wave.amplitude_bar * 0.6
    return t[1:][high[1:] & ~high[:-1]]


def test_beats_vary_in_length_and_size_and_the_seed_repeats_them() -> None:
    wave = PhysiologicalWave(breathing_bar=0.0, seed=3)
    again = PhysiologicalWave(breathing_bar=0.0, seed=3)
    other = PhysiologicalWave(breathing_bar=0.0, seed=4)
    t = np.arange(0, 30, 0.01)
    a, b, c = (np.array([w.value(x) for x in t]) for w in (wave, again, other))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    periods = np.diff(rising_edges(wave, 30.0))
    assert periods.mean() == pytest.approx(0.5, rel=0.03)  # 2 Hz on average
    assert 0.02 < periods.std() / periods.mean() < 0.08  # σ 5 % beat to beat
    peaks = a[a > 0.05]
    assert 0.05 < np.std(np.unique(np.round(peaks, 6))) / 0.15 < 0.15  # σ 10 % in size
    assert a.max() <= wave.max_bar and a.min() >= wave.min_bar


def test_breathing_adds_a_slow_swell_and_writes_follow_the_setpoint() -> None:
    wave = PhysiologicalWave(rate_jitter=0.0, amplitude_jitter=0.0, breathing_bar=0.03, breathing_hz=0.25)
    lows = np.array([wave.value(k * 0.5 + 0.4) for k in range(16)])  # the low half of each beat: breathing only
    spectrum = np.abs(np.fft.rfft(lows - lows.mean()))
    assert np.argmax(spectrum) == 2 and np.ptp(lows) == pytest.approx(0.03, abs=0.005)  # 2 cycles in 8 s
    changes = wave.changes(0.0, 2.0)
    assert changes[0].t_s == 0.0 and all(b.t_s > a.t_s for a, b in zip(changes, changes[1:], strict=False))
    assert all(c.pressure_bar == pytest.approx(wave.value(c.t_s)) for c in changes)
    assert [c.t_s for c in wave.changes(0.0, 1.0)] + [c.t_s for c in wave.changes(1.0, 2.0)] == [c.t_s for c in changes]


def test_protocols_take_the_variability_and_check_it() -> None:
    p = load_protocol("natural_motion", overrides=["pumping.rate_jitter=0.05", "pumping.breathing_bar=0.03",
                                                   "pumping.seed=7"])  # fmt: skip
    wave = p.pumping.make_waveform()
    assert isinstance(wave, PhysiologicalWave) and wave.seed == 7 and p.pumping.max_bar == wave.max_bar
    assert not isinstance(load_protocol("natural_motion").pumping.make_waveform(), PhysiologicalWave)
    with pytest.raises(ProtocolError, match="pumping.amplitude_jitter: expected a relative σ in"):
        load_protocol("natural_motion", overrides=["pumping.amplitude_jitter=0.4"])
    with pytest.raises(ProtocolError, match="pumping.seed: expected an integer >= 0"):
        load_protocol("natural_motion", overrides=["pumping.seed=-1"])
