"""Scores of a predicted force against a sensor force, as in the paper's §4.1 (estimator.md §6).

* The sensor is resampled to the frame times **by timestamps**: a zero-phase low-pass below the
  frame Nyquist rate (anti-aliasing), then linear interpolation at each frame's capture time
  (never scipy.signal.resample, which assumes a periodic, uniformly sampled signal).
* Both signals are z-scored with the population standard deviation (ddof = 0).
* NCC(τ) = Σ_n za[n+τ]·zb[n] / sqrt(Σza² · Σzb²) (a = prediction, b = sensor), maximised over a
  bounded lag window |τ| ≤ max_lag. Sign convention: at the best lag τ*, pred[n + τ*] ≈ sensor[n],
  so τ* > 0 means the prediction lags the sensor by τ* frames.
* Cosine similarity, RMSE and MAE are computed on the z-scored signals over the non-circular
  overlap at τ* (samples that exist in both; never np.roll).

>>> import numpy as np
>>> s = np.sin(np.linspace(0, 6, 200))
>>> m = compare(s, s, fps=30.0)
>>> round(m.ncc, 6), m.lag_frames, round(m.rmse, 6)
(1.0, 0, 0.0)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.signal import butter, correlate, correlation_lags, sosfiltfilt

from surgemod.errors import EstimatorError

__all__ = [
    "ForceMetrics",
    "zscore",
    "ncc_lags",
    "compare",
    "compare_components",
    "resample_to_frames",
    "MetricsError",
]


class MetricsError(EstimatorError):
    """Signals that cannot be compared (length mismatch, NaNs, no overlap)."""


def zscore(x: np.ndarray) -> np.ndarray:
    """(x − mean) / std with the population std (ddof = 0); a constant signal gives zeros."""
    x = np.asarray(x, np.float64)
    sd = x.std()
    if not np.isfinite(sd) or sd <= 1e-15 * max(1.0, float(np.abs(x).max(initial=0.0))):
        return np.zeros_like(x)
    return (x - x.mean()) / sd


def ncc_lags(pred: np.ndarray, sensor: np.ndarray, *, max_lag: int) -> tuple[np.ndarray, np.ndarray]:
    """NCC(τ) for τ in −max_lag..max_lag (both inputs z-scored here): (lags, ncc)."""
    za, zb = zscore(pred), zscore(sensor)
    den = np.sqrt(np.sum(za**2) * np.sum(zb**2))
    c = correlate(za, zb, mode="full", method="auto")  # c[τ] = Σ_n za[n+τ] zb[n]
    lags = correlation_lags(len(za), len(zb), mode="full")
    keep = np.abs(lags) <= max_lag
    ncc = c[keep] / den if den > 0 else np.zeros(int(keep.sum()))
    return lags[keep], ncc


@dataclass(frozen=True, kw_only=True)
class ForceMetrics:
    """Scores of one signal pair.

    :param ncc: max NCC over the lag window. :param lag_frames: τ* (pred[n+τ*] ≈ sensor[n]).
    :param lag_s: τ*/fps. :param cosine, rmse, mae: on the z-scored overlap at τ*.
    :param n_overlap: samples in that overlap.
    """

    ncc: float
    lag_frames: int
    lag_s: float
    cosine: float
    rmse: float
    mae: float
    n_overlap: int

    def as_dict(self) -> dict[str, float | int]:
        """Plain dict (for JSON)."""
        return asdict(self)


def _check_pair(pred: np.ndarray, sensor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(pred, np.float64).ravel(), np.asarray(sensor, np.float64).ravel()
    if len(a) != len(b):
        raise MetricsError(
            f"prediction has {len(a)} samples, sensor {len(b)}: resample the sensor to the frames first"
        )
    if len(a) < 2:
        raise MetricsError(f"need at least 2 samples, got {len(a)}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise MetricsError("signals contain NaN or inf (frames outside the sensor's time span?)")
    return a, b


def compare(pred: np.ndarray, sensor: np.ndarray, *, fps: float, max_lag_s: float = 1.0) -> ForceMetrics:
    """Max NCC over |τ| ≤ max_lag_s·fps frames, its lag, and cosine/RMSE/MAE on the overlap at τ*."""
    a, b = _check_pair(pred, sensor)
    n = len(a)
    max_lag = int(min(round(max_lag_s * fps), n - 1))
    lags, ncc = ncc_lags(a, b, max_lag=max_lag)
    best = int(np.argmax(ncc))
    tau = int(lags[best])
    za, zb = zscore(a), zscore(b)
    # overlap: n with 0 <= n < N and 0 <= n + τ < N
    lo, hi = max(0, -tau), min(n, n - tau)
    pa, sb = za[lo + tau : hi + tau], zb[lo:hi]
    norms = np.linalg.norm(pa) * np.linalg.norm(sb)
    return ForceMetrics(
        ncc=float(ncc[best]),
        lag_frames=tau,
        lag_s=tau / fps,
        cosine=float(pa @ sb / norms) if norms > 0 else 0.0,
        rmse=float(np.sqrt(np.mean((pa - sb) ** 2))),
        mae=float(np.mean(np.abs(pa - sb))),
        n_overlap=int(hi - lo),
    )


def compare_components(
    pred_uv: np.ndarray, sensor_uv: np.ndarray, *, fps: float, max_lag_s: float = 1.0
) -> dict[str, ForceMetrics]:
    """Scores for the norm, u and v of (T, 2) image-space forces (u right, v up); of (T, 3) ones (u, v, n:
    an RGB-D estimate and the sensor projected along the ray too) also n and norm3 = |(u, v, n)|."""
    p, s = np.asarray(pred_uv, np.float64), np.asarray(sensor_uv, np.float64)
    if p.ndim != 2 or p.shape[1] not in (2, 3) or p.shape != s.shape:
        raise MetricsError(f"need two (T, 2) or (T, 3) arrays of equal shape, got {p.shape} and {s.shape}")
    out = {
        "norm": compare(np.hypot(p[:, 0], p[:, 1]), np.hypot(s[:, 0], s[:, 1]), fps=fps, max_lag_s=max_lag_s),
        "u": compare(p[:, 0], s[:, 0], fps=fps, max_lag_s=max_lag_s),
        "v": compare(p[:, 1], s[:, 1], fps=fps, max_lag_s=max_lag_s),
    }
    if p.shape[1] == 3:
        out["n"] = compare(p[:, 2], s[:, 2], fps=fps, max_lag_s=max_lag_s)
        out["norm3"] = compare(np.linalg.norm(p, axis=1), np.linalg.norm(s, axis=1), fps=fps, max_lag_s=max_lag_s)
    return out


def resample_to_frames(
    t_sensor_ns: np.ndarray,
    values: np.ndarray,
    t_frames_ns: np.ndarray,
    *,
    fps: float,
    cutoff_ratio: float = 0.4,
    max_gap_s: float | None = None,
) -> np.ndarray:
    """Sensor samples at the frame capture times, anti-aliased; NaN outside the sensor's span.

    The sensor is put on a uniform grid at its median rate (linear interpolation by timestamp),
    low-passed with a zero-phase 4th-order Butterworth at cutoff_ratio·fps (< fps/2) when its rate
    is above that, then interpolated at the frame times.

    :param t_sensor_ns: ndarray, shape (S,), int64, ascending.
    :param values: ndarray, shape (S,) or (S, C).
    :param t_frames_ns: ndarray, shape (T,), int64, same clock as t_sensor_ns.
    :param max_gap_s: frames whose nearest sensor sample is further away than this become NaN.
    :returns: ndarray, shape (T,) or (T, C), float64.
    """
    ts = np.asarray(t_sensor_ns, np.int64)
    y = np.asarray(values, np.float64)
    squeeze = y.ndim == 1
    y = y[:, None] if squeeze else y
    if len(ts) != len(y) or len(ts) < 2:
        raise MetricsError(f"{len(ts)} sensor times for {len(y)} samples (need at least 2)")
    if np.any(np.diff(ts) <= 0):
        raise MetricsError("sensor times must increase strictly")
    t0 = ts[0]
    xs = (ts - t0) / 1e9
    xf = (np.asarray(t_frames_ns, np.int64) - t0) / 1e9
    rate = 1.0 / float(np.median(np.diff(xs)))
    grid = np.arange(0.0, xs[-1] + 0.5 / rate, 1.0 / rate)
    yg = np.stack([np.interp(grid, xs, y[:, c]) for c in range(y.shape[1])], axis=1)
    cutoff = cutoff_ratio * fps
    if rate > 2.0 * cutoff * 1.05 and len(grid) > 27:
        sos = butter(4, cutoff, btype="low", fs=rate, output="sos")
        yg = sosfiltfilt(sos, yg, axis=0)
    out = np.stack(
        [np.interp(xf, grid, yg[:, c], left=np.nan, right=np.nan) for c in range(y.shape[1])], axis=1
    )
    out[(xf < xs[0]) | (xf > xs[-1])] = np.nan
    if max_gap_s is not None:
        pos = np.clip(np.searchsorted(xs, xf), 1, len(xs) - 1)
        gap = np.minimum(np.abs(xf - xs[pos - 1]), np.abs(xs[pos] - xf))
        out[gap > max_gap_s] = np.nan
    return out[:, 0] if squeeze else out
