"""Timing twins: device clocks that warm up and wander, links that stall, per sample and as arrays."""

import numpy as np
import pytest

from sim.timing import TimingModel, TimingStamper, stamp_array

WARM = TimingModel(offset_s=5.0, drift_ppm=40.0, warmup_ppm=10.0, warmup_tau_s=300.0, jitter_s=0.002, seed=7)


def _rate_ppm(model, t0_s, t1_s):
    """Mean rate error of the device clock between two true times, from its readings."""
    d0, d1 = model.device_time_ns(round(t0_s * 1e9)), model.device_time_ns(round(t1_s * 1e9))
    return ((d1 - d0) / ((t1_s - t0_s) * 1e9) - 1.0) * 1e6


def test_warm_up_takes_the_rate_from_30_to_40_ppm_with_its_time_constant():
    assert _rate_ppm(WARM, 0.0, 1.0) == pytest.approx(30.0, abs=0.05)
    assert _rate_ppm(WARM, 299.5, 300.5) == pytest.approx(40.0 - 10.0 / np.e, abs=0.05)
    assert _rate_ppm(WARM, 3599.0, 3600.0) == pytest.approx(40.0, abs=0.05)
    assert WARM.device_time_ns(0) == 5_000_000_000


def test_wander_is_a_slow_sinusoid_in_rate():
    m = TimingModel(drift_ppm=-20.0, wander_ppm=3.0, wander_period_s=1200.0)
    assert _rate_ppm(m, 299.5, 300.5) == pytest.approx(-17.0, abs=0.01)  # a quarter period: +3 ppm
    assert _rate_ppm(m, 899.5, 900.5) == pytest.approx(-23.0, abs=0.01)
    assert _rate_ppm(m, 0.0, 1200.0) == pytest.approx(-20.0, abs=1e-3)  # a whole period averages out


def test_reset_restarts_the_reading_at_zero_and_keeps_the_warming_rate():
    m = TimingModel(offset_s=5.0, drift_ppm=40.0, warmup_ppm=10.0, reset_at_s=600.0)
    assert m.device_time_ns(600_000_000_000) == 0
    assert _rate_ppm(m, 600.0, 601.0) == pytest.approx(40.0 - 10.0 * np.exp(-2.0), abs=0.05)


def test_a_stalled_link_delivers_what_it_held_at_once_when_it_resumes():
    m = TimingModel(jitter_s=0.0005, burst_probability=0.02, burst_s=(0.02, 0.08), seed=3)
    stamper = TimingStamper(m)
    true = np.arange(30_000) * 1_000_000  # 1 kHz for 30 s
    host = np.array([stamper.stamp(int(t), i)[1] for i, t in enumerate(true)])
    delay = (host - true) / 1e6
    assert delay.min() >= 0 and delay.max() <= 80 + 5  # a stall, plus the jitter drawn for that sample
    held = delay > 5
    assert 0.3 < held.mean() < 0.7  # 2 % of samples start a 20–80 ms stall: about half are held
    # samples held by one stall arrive together: many share a host time
    assert np.sum(np.diff(host[held]) == 0) > 0.5 * held.sum()


def test_array_twin_matches_the_per_sample_stamper_in_clock_and_in_distribution():
    m = TimingModel(
        offset_s=5.0,
        drift_ppm=40.0,
        warmup_ppm=10.0,
        jitter_s=0.002,
        burst_probability=0.01,
        drop_probability=0.01,
    )
    true = np.round(np.arange(18_000) * 1e9 / 30).astype(np.int64)
    dev, host, ok = stamp_array(m, true)
    stamper = TimingStamper(m)
    rows = [stamper.stamp(int(t), i) for i, t in enumerate(true)]
    kept = [i for i, r in enumerate(rows) if r is not None]
    np.testing.assert_array_equal(dev[kept], np.array([rows[i][0] for i in kept]))
    one = np.array([rows[i][1] for i in kept]) - true[kept]
    arr = (host - true)[ok]
    assert np.median(arr) == pytest.approx(np.median(one), rel=0.1)  # same delays, different draws
    assert ok.mean() == pytest.approx(len(kept) / true.size, abs=0.005)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"burst_probability": 1.5}, "burst_probability"),
        ({"burst_s": (0.08, 0.02)}, "burst_s"),
        ({"warmup_tau_s": 0.0}, "warmup_tau_s"),
    ],
)
def test_bad_timing_parameters_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TimingModel(**kwargs)
