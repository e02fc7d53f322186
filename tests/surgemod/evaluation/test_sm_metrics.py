"""Metrics against hand-computed cases (estimator.md §6)."""

from __future__ import annotations

import numpy as np
import pytest

from surgemod.evaluation.metrics import (
    MetricsError,
    compare,
    compare_components,
    ncc_lags,
    resample_to_frames,
    zscore,
)


def test_zscore_uses_population_std() -> None:
    z = zscore(np.array([1.0, 2.0, 3.0, 4.0]))
    sd = np.sqrt(1.25)  # population std of 1..4 (ddof = 0); the sample std would be sqrt(5/3)
    np.testing.assert_allclose(z, (np.array([1, 2, 3, 4]) - 2.5) / sd)
    assert np.all(zscore(np.full(5, 3.0)) == 0.0)


def test_signal_against_itself_scores_one() -> None:
    s = np.random.default_rng(0).standard_normal(300).cumsum()
    m = compare(s, s, fps=30.0)
    assert m.ncc == pytest.approx(1.0, abs=1e-12)
    assert m.lag_frames == 0 and m.lag_s == 0.0
    assert m.cosine == pytest.approx(1.0, abs=1e-12)
    assert m.rmse == pytest.approx(0.0, abs=1e-12) and m.mae == pytest.approx(0.0, abs=1e-12)
    assert m.n_overlap == 300


def test_hand_computed_ncc_and_lag_sign() -> None:
    sensor = np.array([0.0, 1.0, 0.0, 0.0, 0.0])
    pred = np.array([0.0, 0.0, 1.0, 0.0, 0.0])  # the prediction peaks one frame later: it lags
    # z = [-.5, -.5, 2, -.5, -.5] (mean .2, population std .4); Σz² = 5
    # NCC(1) = Σ za[n+1] zb[n] / 5 = (.25 + 4 + .25 + .25) / 5 = 0.95
    lags, ncc = ncc_lags(pred, sensor, max_lag=2)
    assert list(lags) == [-2, -1, 0, 1, 2]
    assert ncc[lags == 1][0] == pytest.approx(0.95)
    assert ncc[lags == 0][0] == pytest.approx((0.25 - 1.0 - 1.0 + 0.25 + 0.25) / 5)  # -0.25
    m = compare(pred, sensor, fps=10.0, max_lag_s=0.2)
    assert m.lag_frames == 1 and m.lag_s == pytest.approx(0.1)
    assert m.ncc == pytest.approx(0.95)
    assert compare(sensor, pred, fps=10.0, max_lag_s=0.2).lag_frames == -1


@pytest.mark.parametrize("lag", [7, -4])
def test_known_lag_is_recovered_with_its_sign(lag: int) -> None:
    rng = np.random.default_rng(1)
    base = np.convolve(rng.standard_normal(400), np.ones(9) / 9, mode="same")
    sensor = base[50:350]
    pred = base[50 - lag : 350 - lag]  # pred[n] = sensor[n − lag], so pred[n + lag] = sensor[n]
    m = compare(pred, sensor, fps=30.0)
    assert m.lag_frames == lag
    n = 300
    np.testing.assert_allclose(pred[max(0, lag) : n + min(0, lag)], sensor[max(0, -lag) : n - max(0, lag)])


def test_alignment_is_non_circular() -> None:
    rng = np.random.default_rng(2)
    n, lag = 200, 10
    sensor = rng.standard_normal(n)
    pred = np.concatenate([rng.standard_normal(lag), sensor[: n - lag]])  # fresh content in front, no wrap
    m = compare(pred, sensor, fps=30.0)
    assert m.lag_frames == lag
    assert m.n_overlap == n - lag
    za, zb = zscore(pred), zscore(sensor)
    pa, sb = za[lag:], zb[: n - lag]  # the overlap by hand: pred[n + τ] against sensor[n]
    assert m.rmse == pytest.approx(np.sqrt(np.mean((pa - sb) ** 2)))
    assert m.mae == pytest.approx(np.mean(np.abs(pa - sb)))
    assert m.cosine == pytest.approx(pa @ sb / np.linalg.norm(pa) / np.linalg.norm(sb))
    rolled = np.roll(za, -lag)  # circular alignment would also compare the wrapped tail: a different number
    assert abs(np.sqrt(np.mean((rolled - zb) ** 2)) - m.rmse) > 1e-3


def test_lag_window_is_bounded() -> None:
    rng = np.random.default_rng(3)
    base = np.convolve(rng.standard_normal(600), np.ones(5) / 5, mode="same")
    sensor, pred = base[100:400], base[40:340]  # true lag 60 frames = 2 s at 30 fps
    m = compare(pred, sensor, fps=30.0, max_lag_s=1.0)
    assert abs(m.lag_frames) <= 30
    assert compare(pred, sensor, fps=30.0, max_lag_s=2.5).lag_frames == 60


def test_components_and_errors() -> None:
    t = np.linspace(0, 4, 120)
    uv = np.stack([np.sin(t), np.cos(2 * t)], axis=1)
    out = compare_components(uv, uv, fps=30.0)
    assert set(out) == {"norm", "u", "v"}
    assert all(m.ncc == pytest.approx(1.0) for m in out.values())
    with pytest.raises(MetricsError, match="resample"):
        compare(np.zeros(10), np.zeros(11), fps=30.0)
    with pytest.raises(MetricsError, match="NaN"):
        compare(np.array([1.0, np.nan, 2.0]), np.array([1.0, 2.0, 3.0]), fps=30.0)


def test_resample_by_timestamps_is_anti_aliased() -> None:
    rng = np.random.default_rng(4)
    fs, fps = 1000.0, 30.0
    t_s = np.arange(0, 6, 1 / fs) + rng.uniform(0, 2e-4, 6000)  # jittered sensor clock
    slow = np.sin(2 * np.pi * 1.5 * t_s)
    fast = 0.5 * np.sin(2 * np.pi * 271.0 * t_s)  # far above fps/2: would alias if sampled directly
    t_ns = np.round(t_s * 1e9).astype(np.int64)
    frames_s = 0.5 + np.arange(120) / fps + rng.uniform(-2e-3, 2e-3, 120)
    frames_ns = np.round(frames_s * 1e9).astype(np.int64)
    out = resample_to_frames(t_ns, slow + fast, frames_ns, fps=fps)
    truth = np.sin(2 * np.pi * 1.5 * frames_s)
    assert np.max(np.abs(out - truth)) < 0.03  # units of the signal (amplitude 1)
    naive = np.interp(frames_s, t_s, slow + fast)
    assert np.max(np.abs(naive - truth)) > 0.2  # plain interpolation keeps the alias
    two = resample_to_frames(t_ns, np.stack([slow, -slow], axis=1), frames_ns, fps=fps)
    assert two.shape == (120, 2)
    np.testing.assert_allclose(two[:, 0], -two[:, 1])


def test_resample_marks_frames_outside_the_sensor_span() -> None:
    t_ns = np.arange(0, 1_000_000_000, 10_000_000, dtype=np.int64)
    frames = np.array([-5_000_000, 500_000_000, 1_200_000_000], dtype=np.int64)
    out = resample_to_frames(t_ns, np.ones(len(t_ns)), frames, fps=30.0)
    assert np.isnan(out[0]) and np.isnan(out[2]) and out[1] == pytest.approx(1.0)


def test_the_normal_gain_rescales_n_before_norm3_and_only_norm3() -> None:
    """An estimate whose n is 5× too large against u and v: norm3 at unit weight follows n, the sensor's
    follows its in-plane shear; the gain fitted on the calibration clip restores it on another clip."""
    from dataclasses import dataclass

    from surgemod.evaluation.normal_gain import calibrate_norm3

    t = np.arange(300) / 30.0
    push = np.clip(np.sin(2 * np.pi * 0.2 * t), 0, None)  # normal force
    drag = np.clip(np.sin(2 * np.pi * 0.5 * t + 1.0), 0, None) * 3.0  # a shear that comes and goes on its own
    sensor = {"cal": np.stack([0.3 * push, 0.0 * t, push], 1), "shear": np.stack([drag, 0 * t, push], 1)}
    series = {}
    for name, s in sensor.items():
        pred = s * [1.0, 1.0, 5.0]
        lines = ["t_s,pred_u,pred_v,pred_norm,sensor_u,sensor_v,sensor_norm,raw_u,raw_v,phase,pred_n,sensor_n"]
        lines += [f"{t[i]},{pred[i, 0]},{pred[i, 1]},0,{s[i, 0]},{s[i, 1]},0,0,0,push,{pred[i, 2]},{s[i, 2]}"
                  for i in range(len(t))]  # fmt: skip
        series[name] = "\n".join(lines) + "\n"

    @dataclass(frozen=True)
    class Score:
        clip_id: str
        environment: str
        variant: str
        force_type: str
        series: str
        metrics: dict

    def unit_norm3(name: str) -> float:
        p, s = sensor[name] * [1.0, 1.0, 5.0], sensor[name]
        return compare(np.linalg.norm(p, axis=1), np.linalg.norm(s, axis=1), fps=30.0).ncc

    scores = [Score(n, "phantom", "static", "normal" if n == "cal" else "shear", n,
                    {"n": {}, "norm3": {"ncc": unit_norm3(n)}}) for n in series]  # fmt: skip
    out, gains = calibrate_norm3(scores, series.__getitem__, fps_of=lambda s: 30.0, max_lag_s=1.0)
    assert gains == {"phantom": {"gain": pytest.approx(0.2, rel=1e-6), "clip": "cal"}}
    shear = out[1].metrics
    assert shear["norm3_raw"]["ncc"] < 0.95 and shear["norm3"]["ncc"] > 0.999  # the right weights: exact


def test_three_columns_add_n_and_norm3() -> None:
    rng = np.random.default_rng(2)
    s = rng.standard_normal((200, 3)).cumsum(axis=0)
    two, three = compare_components(s[:, :2], s[:, :2], fps=30.0), compare_components(s, s, fps=30.0)
    assert set(two) == {"norm", "u", "v"} and set(three) == {"norm", "u", "v", "n", "norm3"}
    assert three["n"].ncc == pytest.approx(1.0) and three["norm3"].ncc == pytest.approx(1.0)
    with pytest.raises(MetricsError, match=r"\(T, 2\) or \(T, 3\)"):
        compare_components(s[:, :1], s[:, :1], fps=30.0)
