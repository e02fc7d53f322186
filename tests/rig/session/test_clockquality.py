"""Doctor's clock quality: the rate change a fit follows, and the delay floors no fit explains."""

import numpy as np
import pytest

from rig.record.clockmodel import fit_offline
from rig.session.clockquality import clock_quality, is_unexplained
from sim.timing import TimingModel, stamp_array

LIMIT_MS = 0.5  # the doctor's default max_clock_unexplained_ms


def _pairs(minutes, **timing):
    model = TimingModel(offset_s=5.0, jitter_s=0.002, burst_probability=0.01, seed=11, **timing)
    true = np.round(np.arange(int(minutes * 60 * 30)) * 1e9 / 30).astype(np.int64)
    dev, host, _ = stamp_array(model, true)
    return true, dev, host


def _quality(dev, host, *, wander=True):
    fits, seg = fit_offline(dev, host, wander=wander)
    return clock_quality(dev, host, fits, seg)


def test_a_warming_clock_reports_its_rate_change_and_nothing_unexplained():
    _, dev, host = _pairs(20, drift_ppm=40.0, warmup_ppm=10.0, warmup_tau_s=300.0)
    q = _quality(dev, host)
    assert q.drift_change_ppm == pytest.approx(10.0, abs=2.0)
    assert not is_unexplained(q.unexplained_ms, q.noise_ms, LIMIT_MS), q


def test_one_line_leaves_the_warm_up_unexplained():
    _, dev, host = _pairs(20, drift_ppm=40.0, warmup_ppm=10.0, warmup_tau_s=300.0)
    q = _quality(dev, host, wander=False)
    assert q.drift_change_ppm == 0.0
    assert q.unexplained_ms > 1.0 and is_unexplained(q.unexplained_ms, q.noise_ms, LIMIT_MS)


def test_an_offset_step_below_the_jump_threshold_is_flagged_where_it_happens():
    _, dev, host = _pairs(15, drift_ppm=-20.0)
    host = np.where(dev - dev[0] > 430e9, host + 5_000_000, host)  # 5 ms: far below the 50 ms jump test
    fits, _ = fit_offline(dev, host)
    assert len(fits) == 1
    q = _quality(dev, host)
    assert is_unexplained(q.unexplained_ms, q.noise_ms, LIMIT_MS)
    assert q.unexplained_at_s == pytest.approx(430.0, abs=15.0)


def test_a_jittery_link_alone_is_not_flagged():
    model = TimingModel(offset_s=1.0, drift_ppm=80.0, jitter_s=0.010, seed=12)  # 10 ms exponential delays
    true = np.round(np.arange(10 * 60 * 30) * 1e9 / 30).astype(np.int64)
    dev, host, _ = stamp_array(model, true)
    q = _quality(dev, host)
    assert q.unexplained_ms > LIMIT_MS  # the floors themselves are high …
    assert not is_unexplained(q.unexplained_ms, q.noise_ms, LIMIT_MS)  # … but no higher than the delays give
