"""Clocks that wander: the piecewise lower envelope on constructed pairs against known truth.

Each case builds a device clock whose rate follows a known law, one-sided receive delays (exponential,
plus stalls that hold a run of samples), and checks the capture-time error of the offline fit, beside
the single line that the fit must match when the rate holds.
"""

import numpy as np
import pytest

from rig.record.clockmodel import fit_lower_envelope, fit_wandering, map_offline
from rig.record.clockonline import OnlineClock

RATE_HZ = 30.0


def _pairs(minutes, rate_ppm, *, delay_ms=2.0, stall_p=0.01, seed=0, offset_s=5.0):
    """(true ns, device ns, host ns) for a clock whose rate error (ppm) is ``rate_ppm(t_s)``."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(minutes * 60 * RATE_HZ)) / RATE_HZ
    gained = (
        np.concatenate([[0.0], np.cumsum(np.diff(t) * 0.5 * (rate_ppm(t[1:]) + rate_ppm(t[:-1])))]) * 1e-6
    )
    true = np.round(t * 1e9).astype(np.int64)
    dev = np.round((offset_s + t + gained) * 1e9).astype(np.int64)
    arrive = t + rng.exponential(delay_ms * 1e-3, t.size)
    stall_end = np.maximum.accumulate(
        np.where(rng.random(t.size) < stall_p, t + rng.uniform(0.02, 0.08, t.size), -1)
    )
    arrive = np.where(t < stall_end, np.maximum(arrive, stall_end), arrive)
    return true, dev, np.round(arrive * 1e9).astype(np.int64)


def _p99_us(mapped, true):
    return float(np.percentile(np.abs(mapped - true), 99)) / 1e3


def test_constant_rate_keeps_exactly_the_single_line():
    true, dev, host = _pairs(20, lambda t: np.full_like(t, 40.0))
    fit = fit_wandering(dev, host)
    line = fit_lower_envelope(dev, host)
    assert fit.knots_device_ns == () and fit == line  # one piece: no worse than the line, by construction
    mapped, _, _ = map_offline(dev, host)
    assert _p99_us(mapped, true) < 20


def test_short_constant_rate_session_is_as_good_as_before():
    true, dev, host = _pairs(1, lambda t: np.full_like(t, -100.0), seed=3)
    mapped, fits, _ = map_offline(dev, host)
    line, _, _ = map_offline(dev, host, wander=False)
    np.testing.assert_array_equal(mapped, line)
    assert _p99_us(mapped, true) < 20


def test_rate_ramp_is_followed_where_one_line_is_off_by_a_millisecond():
    true, dev, host = _pairs(20, lambda t: 20.0 + 10.0 * t / 1200.0)
    mapped, fits, _ = map_offline(dev, host)
    line, _, _ = map_offline(dev, host, wander=False)
    assert _p99_us(line, true) > 300
    assert _p99_us(mapped, true) < 50
    assert len(fits) == 1 and len(fits[0].knots_device_ns) > 3
    assert fits[0].drift_change * 1e6 == pytest.approx(10.0, abs=2.0)  # the rate moved by 10 ppm
    assert np.all(host - fits[0].to_host(dev) >= -1)  # still under every pair (1 ns rounding)


def test_step_in_rate_gets_short_pieces_around_the_step_only():
    step_s = 430.0
    true, dev, host = _pairs(20, lambda t: np.where(t < step_s, 30.0, 36.0), seed=1)
    mapped, fits, _ = map_offline(dev, host)
    assert _p99_us(map_offline(dev, host, wander=False)[0], true) > 300
    assert _p99_us(mapped, true) < 60
    knots_s = (np.asarray(fits[0].knots_device_ns) - dev[0]) / 1e9
    widths = np.diff(knots_s)
    around = np.abs(0.5 * (knots_s[1:] + knots_s[:-1]) - step_s) < 60
    assert widths[around].max() < widths[~around].max() / 2  # the window follows the data, not a constant


def test_reset_splits_a_warming_clock_into_segments_each_followed():
    true, dev, host = _pairs(20, lambda t: 40.0 - 10.0 * np.exp(-t / 300.0), seed=2)
    dev = dev.copy()
    half = dev.size // 2
    dev[half:] = dev[half:] - dev[half] + 1_000  # the device clock resets to ~0
    mapped, fits, seg = map_offline(dev, host)
    assert [f.segment for f in fits] == [0, 1] and seg[half - 1] == 0 and seg[half] == 1
    assert all(len(f.knots_device_ns) > 2 for f in fits[:1])  # the warm-up half needs pieces
    assert _p99_us(mapped, true) < 50


def test_online_clock_follows_a_warm_up_and_never_maps_after_arrival():
    true, dev, host = _pairs(10, lambda t: 40.0 - 10.0 * np.exp(-t / 300.0), seed=4)
    clock = OnlineClock("cam", latency_ns=0)
    mapped = np.array([clock.update(int(d), int(h))[0] for d, h in zip(dev, host, strict=True)])
    assert np.all(mapped <= host)
    assert _p99_us(mapped[300:], true[300:]) < 100
    assert clock.resets == 0
