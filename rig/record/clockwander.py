"""Clock models whose rate wanders: a continuous piecewise-linear lower envelope, windows chosen from the data.

A device crystal does not keep one rate: it drifts by several ppm as it warms up after power-on and as the
room changes, so one straight line per clock segment is off by milliseconds after an hour (see issue 21 and
``../shared/specs/recording.md``, "Clock rates wander"). This module fits host ≈ f(device) with f
piecewise linear and continuous, lying under every (device, host) pair and minimising the total residual
(the same linear programme as the single line, with one unknown per knot).

How long should a piece be? Long enough to average the receive delays out, short enough to follow the rate.
Both sides are measured on the data, with Lepski's rule (Lepski, Mammen & Spokoiny 1997, Ann. Stat. 25(3)):
the segment is fitted on dyadic windows (the whole segment, halves, quarters, … down to ``min_window_s`` and
``min_window_pairs``); a window is kept when its fit agrees with every finer fit inside it within the finer
fit's own noise, ``lam · δ / n`` (δ: median receive delay above the finest fit, n: pairs per finer window),
and split in two otherwise. A constant rate therefore keeps the whole segment as one piece (exactly the
single-line fit), and a warm-up gets short pieces where the rate moves and long ones where it settles.
"""

from __future__ import annotations

import numpy as np

#: shortest piece, in device seconds and in pairs (the larger wins)
MIN_WINDOW_S = 10.0
MIN_WINDOW_PAIRS = 200
#: agreement threshold of Lepski's rule, in units of δ/n (calibrated on exponential, uniform and
#: half-normal delays: a constant rate keeps one piece over an hour)
LAM = 14.0
#: pairs are thinned to the lowest residual per bin of this many device seconds before the window search
BIN_S = 0.25
MAX_LEVELS = 9


def _weights(x: np.ndarray, knots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Piece index and position within the piece (0..1) of each x."""
    k = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, knots.size - 2)
    w = (x - knots[k]) / (knots[k + 1] - knots[k])
    return k, w


def _solve(
    x: np.ndarray, r: np.ndarray, knots: np.ndarray, rows: np.ndarray, *, exact: bool
) -> np.ndarray | None:
    """Knot values v of the continuous piecewise-linear f under the pairs that maximises Σ f(x_i).

    :param x: device time of every pair (s from the segment start), sorted.
    :param r: host time above the pilot line (µs), same shape.
    :param knots: piece edges (s), increasing, first ≤ x[0], last ≥ x[-1].
    :param rows: indices of the pairs used as constraints; with ``exact`` the violated ones are added and
        the programme solved again until f lies under every pair.
    :return: v (µs), or None when the solver fails (the caller falls back to the single line).
    """
    from scipy import sparse
    from scipy.optimize import linprog

    k, w = _weights(x, knots)
    m = knots.size
    c = -(np.bincount(k, 1 - w, m) + np.bincount(k + 1, w, m))  # −Σ f(x_i) as a function of v
    idx = rows
    for _ in range(20):
        ki, wi = k[idx], w[idx]
        a = sparse.csr_matrix(
            (
                np.stack([1 - wi, wi], 1).ravel(),
                (np.repeat(np.arange(idx.size), 2), np.stack([ki, ki + 1], 1).ravel()),
            ),
            shape=(idx.size, m),
        )
        res = linprog(c, A_ub=a, b_ub=r[idx], bounds=(None, None), method="highs")
        if res.status != 0:
            return None
        v = np.asarray(res.x)
        if not exact:
            return v
        excess = v[k] * (1 - w) + v[k + 1] * w - r
        over = np.flatnonzero(excess > 1e-3)  # above a pair by more than 1 ns
        if over.size == 0:
            return v
        worst = over[_bin_argmin(-excess[over], _bins(x, BIN_S)[over])]  # the worst pair of each bin
        idx = np.union1d(idx, worst)
    return v


def _bin_argmin(values: np.ndarray, bins: np.ndarray) -> np.ndarray:
    """Index of the smallest value in each run of equal ``bins`` (non-decreasing), first one on ties."""
    starts = np.flatnonzero(np.r_[True, bins[1:] != bins[:-1]])
    lows = np.repeat(np.minimum.reduceat(values, starts), np.diff(np.r_[starts, values.size]))
    hits = np.flatnonzero(values == lows)
    return hits[np.r_[True, bins[hits][1:] != bins[hits][:-1]]]


def _bins(x: np.ndarray, bin_s: float) -> np.ndarray:
    return ((x - x[0]) / bin_s).astype(np.int64)


def _thin(x: np.ndarray, r: np.ndarray, bin_s: float) -> np.ndarray:
    """Index of the lowest residual in each bin of ``bin_s`` (the only pairs a short piece is likely to touch)."""
    return _bin_argmin(r, _bins(x, bin_s))


def _merge_sparse(x: np.ndarray, knots: np.ndarray, min_pairs: int) -> np.ndarray:
    """Drop interior knots next to pieces with fewer than ``min_pairs`` pairs (gaps in the data)."""
    while knots.size > 2:
        counts = np.diff(np.searchsorted(x, knots, side="left"))
        counts[-1] += int(np.sum(x >= knots[-1]))
        thin = np.flatnonzero(counts < min_pairs)
        if thin.size == 0:
            break
        p = int(thin[0])
        knots = np.delete(knots, p + 1 if p + 1 < knots.size - 1 else p)
    return knots


def choose_knots(
    x: np.ndarray,
    r: np.ndarray,
    *,
    min_window_s: float = MIN_WINDOW_S,
    min_window_pairs: int = MIN_WINDOW_PAIRS,
    lam: float = LAM,
) -> np.ndarray:
    """Piece edges (s) for the pairs ``(x, r)``, by Lepski's rule over dyadic windows (see the module).

    :param x: device time of each pair, s from the segment start, sorted, shape (N,).
    :param r: host time above a pilot line, µs, shape (N,).
    :return: knots, s, shape (K + 1,): ``[x[0], …, x[-1]]``; two knots mean one straight line.
    """
    span = float(x[-1] - x[0])
    if span <= 0:
        return np.array([x[0], x[-1]], dtype=np.float64)
    min_l = max(min_window_s, min_window_pairs * span / x.size)
    levels = 0
    while levels < MAX_LEVELS and span / 2 ** (levels + 1) >= min_l:
        levels += 1
    if levels == 0:
        return np.array([x[0], x[-1]], dtype=np.float64)
    rows = _thin(x, r, min(BIN_S, min_l / 20))
    fits: list[tuple[np.ndarray, np.ndarray]] = []
    for j in range(levels + 1):
        knots = x[0] + np.linspace(0.0, span, 2**j + 1)
        v = _solve(x, r, knots, rows, exact=False)
        if v is None:
            return np.array([x[0], x[-1]], dtype=np.float64)
        fits.append((knots, v))
    finest_k, finest_v = fits[-1]
    delta = float(np.median(r - np.interp(x, finest_k, finest_v)))  # the delay scale δ, µs
    grid = x[0] + (np.arange(2**levels) + 0.5) * span / 2**levels  # midpoints of the finest windows
    values = [np.interp(grid, k, v) for k, v in fits]

    def noise(j: int) -> float:
        return lam * max(delta, 1e-3) / (x.size / 2**j)

    def agrees(j: int, m: int) -> bool:
        lo, hi = x[0] + span * m / 2**j, x[0] + span * (m + 1) / 2**j
        sel = (grid >= lo) & (grid <= hi)
        return all(
            float(np.max(np.abs(values[j][sel] - values[i][sel]))) <= noise(i)
            for i in range(j + 1, levels + 1)
        )

    edges = [float(x[0])]

    def walk(j: int, m: int) -> None:
        if j == levels or agrees(j, m):
            edges.append(float(x[0] + span * (m + 1) / 2**j))
        else:
            walk(j + 1, 2 * m)
            walk(j + 1, 2 * m + 1)

    walk(0, 0)
    knots = np.array(edges)
    knots[-1] = x[-1]
    return _merge_sparse(x, knots, max(2, min_window_pairs // 10))


def fit_pieces(x: np.ndarray, r: np.ndarray, knots: np.ndarray) -> np.ndarray | None:
    """Knot values (µs above the pilot line) of the exact lower envelope on ``knots``; None if unsolved."""
    if knots.size == 2:
        return None
    rows = _thin(x, r, BIN_S)
    return _solve(x, r, knots, rows, exact=True)
