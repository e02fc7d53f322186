"""Clock models: lower-envelope fits, resets and jumps, online mapping, against known truth."""

import numpy as np
import pytest

from rig.record.clockmodel import fit_lower_envelope, map_offline, split_segments
from rig.record.clockonline import OnlineClock


def _pairs(n=6000, rate=300.0, offset_s=4.2, drift_ppm=100.0, latency_ms=2.0, jitter_ms=1.0, seed=0):
    rng = np.random.default_rng(seed)
    true = np.round(np.arange(n) * 1e9 / rate).astype(np.int64)
    dev = np.round((offset_s + true / 1e9 * (1 + drift_ppm * 1e-6)) * 1e9).astype(np.int64)
    host = true + round(latency_ms * 1e6) + np.round(rng.exponential(jitter_ms * 1e6, n)).astype(np.int64)
    return true, dev, host


def test_lower_envelope_recovers_offset_and_drift_where_least_squares_is_biased():
    true, dev, host = _pairs()
    fit = fit_lower_envelope(dev, host)
    assert fit.drift == pytest.approx(-100e-6 / (1 + 100e-6), abs=1e-7)
    err = fit.to_host(dev) - 2_000_000 - true
    assert np.percentile(np.abs(err), 99) < 20_000  # 20 µs
    # least squares would sit in the middle of the delay distribution: about 1 ms late
    slope, icpt = np.polyfit(dev.astype(float) - dev[0], host.astype(float), 1)
    ls_err = (icpt + slope * (dev - dev[0])) - 2_000_000 - true
    assert np.median(ls_err) > 500_000
    assert np.all(host - fit.to_host(dev) >= -1)  # the line lies under every pair


def test_reset_and_jump_split_into_segments_each_fitted():
    true, dev, host = _pairs(n=3000)
    dev2 = dev.copy()
    dev2[1500:] = dev[1500:] - dev[1500] + 1_000  # device clock resets to ~0
    dev2[2500:] += 400_000_000  # and later jumps forward 0.4 s
    seg = split_segments(dev2, host)
    assert seg[1499] == 0 and seg[1500] == 1 and seg[2499] == 1 and seg[2500] == 2
    mapped, fits, _ = map_offline(dev2, host, latency_ns=2_000_000)
    assert len(fits) == 3
    assert np.percentile(np.abs(mapped - true), 99) < 50_000


def test_reordered_arrivals_are_not_mistaken_for_resets():
    true, dev, host = _pairs(n=2000, jitter_ms=8.0)  # jitter longer than the 3.3 ms period
    order = np.argsort(host, kind="stable")
    assert np.any(np.diff(dev[order]) < 0)
    assert split_segments(dev[order], host[order]).max() == 0


def test_online_clock_converges_and_flags_a_reset():
    true, dev, host = _pairs(n=4000)
    clock = OnlineClock("ft", latency_ns=2_000_000)
    mapped = np.array([clock.update(int(d), int(h))[0] for d, h in zip(dev, host, strict=True)])
    assert np.percentile(np.abs(mapped[500:] - true[500:]), 99) < 100_000
    assert np.all(mapped <= host - 2_000_000)  # never later than arrival minus the latency
    # a reset is confirmed by three pairs in a row far behind the old maximum
    flags = [clock.update(k * 3_333_333, int(host[-1]) + (k + 1) * 3_333_333)[1] for k in range(3)]
    assert flags == [False, False, True] and clock.resets == 1


def test_fit_needs_pairs():
    with pytest.raises(ValueError, match="no clock pairs"):
        fit_lower_envelope(np.array([], dtype=np.int64), np.array([], dtype=np.int64))


def test_burst_after_a_stalled_link_is_not_a_reset():
    true, dev, host = _pairs(n=3000)
    stalled = (true > 3e9) & (true < 4e9)  # nothing arrives for a second, then everything at once
    host = host.copy()
    host[stalled] = int(4e9) + np.arange(stalled.sum()) * 1000
    assert split_segments(dev, host).max() == 0
    mapped, fits, _ = map_offline(dev, host, latency_ns=2_000_000)
    assert len(fits) == 1
    assert np.percentile(np.abs(mapped - true), 99) < 50_000


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bisection_finds_the_optimum_of_the_lower_envelope_programme(seed):
    from scipy.optimize import linprog

    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(0, 10e9, 400)).astype(np.int64)  # device ns
    host = x + round(3e9) + np.round(rng.exponential(2e6, x.size) + x * 50e-6).astype(np.int64)
    fit = fit_lower_envelope(x, host)
    # the programme itself: max Σ (a + b·x_i) subject to a + b·x_i ≤ host_i, in offsets from the first pair
    xs, ys = (x - x[0]) / 1e9, (host - x - (host[0] - x[0])) / 1e3
    res = linprog([-xs.size, -xs.sum()], A_ub=np.c_[np.ones_like(xs), xs], b_ub=ys, bounds=(None, None))
    best = -res.fun
    ours = float(((fit.to_host(x) - x - (host[0] - x[0])) / 1e3).sum())
    assert ours == pytest.approx(best, abs=1e-3 * xs.size)  # within 1 ns per pair
    assert np.all(host - fit.to_host(x) >= -1)
