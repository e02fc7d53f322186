"""Per-device clock models: map device time to host time, host ≈ f(device), robustly.

Receive delays are one-sided (a sample never arrives before it was captured), so the host stamps
lie *above* the true mapping by the transport delay. Least squares would put the line through the
middle of the delay distribution; we fit the **lower envelope** instead: the line under every
point that minimises the total residual (a small linear programme whose optimum is the edge of the
lower convex hull that spans the mean device time). See ../shared/specs/recording.md.

Crystals wander (warm-up, room temperature), so offline each clock segment is fitted with a
continuous piecewise-linear lower envelope whose pieces are as long as the data allow
(:mod:`rig.record.clockwander`); a segment with a steady rate keeps exactly one straight line.
The online model (:class:`OnlineClock`) picks its window length from the data the same way.

A constant transport latency cannot be observed from one-way stamps; give it per device
(``latency_ns``) and it is subtracted from the mapped time.

Clock resets and jumps (device time going back, or advancing inconsistently with host time) split
the pairs into segments, each fitted on its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.record.clockwander import MIN_WINDOW_PAIRS, choose_knots, fit_pieces

#: device and host time disagreeing by more than this between consecutive samples is a clock jump
DEFAULT_JUMP_NS = 50_000_000


@dataclass(frozen=True, kw_only=True)
class ClockFit:
    """host_ns = h0 + (device_ns − d0)·(1 + drift) for device times in one segment, or a chain of such lines.

    :param d0, h0: a point on the line (device ns, host ns).
    :param drift: fractional rate error of the device clock (1e-6 = 1 ppm); for a piecewise fit, the
        mean over the segment (first to last knot).
    :param n: pairs the fit used.
    :param residual_p50_ns, residual_p99_ns: receive delay above the fit (≥ 0).
    :param segment: index of the clock segment (increments at each reset/jump).
    :param knots_device_ns, knots_host_ns: corners of a continuous piecewise-linear fit (empty: one line);
        outside the first and last knot the end pieces are extended.

    >>> f = ClockFit(d0=0, h0=100, drift=0.001, n=3, knots_device_ns=(0, 1000, 2000), knots_host_ns=(100, 1100, 2102))
    >>> f.to_host(1500), f.to_host(np.array([0, 2000])).tolist()
    (1601, [100, 2102])
    >>> round(f.drift_change * 1e6)  # the second piece runs 2000 ppm faster than the first
    2000
    """

    d0: int
    h0: int
    drift: float
    n: int
    residual_p50_ns: float = 0.0
    residual_p99_ns: float = 0.0
    segment: int = 0
    knots_device_ns: tuple[int, ...] = ()
    knots_host_ns: tuple[int, ...] = ()

    def to_host(self, device_ns: np.ndarray | int) -> np.ndarray | int:
        """Map device times (ns) to host times (ns) on this fit."""
        if self.knots_device_ns:
            return self._to_host_pieces(device_ns)
        if isinstance(device_ns, np.ndarray):
            dd = (device_ns.astype(np.int64) - self.d0).astype(np.float64)
            return self.h0 + np.round(dd * (1.0 + self.drift)).astype(np.int64)
        return self.h0 + round((int(device_ns) - self.d0) * (1.0 + self.drift))

    def _to_host_pieces(self, device_ns: np.ndarray | int) -> np.ndarray | int:
        kd = np.asarray(self.knots_device_ns, dtype=np.int64)
        kh = np.asarray(self.knots_host_ns, dtype=np.int64)
        d = np.asarray(device_ns, dtype=np.int64)
        k = np.clip(np.searchsorted(kd, d, side="right") - 1, 0, kd.size - 2)
        dd = d - kd[k]
        out = kh[k] + dd + np.round(dd * self.piece_drifts[k]).astype(np.int64)
        return out if isinstance(device_ns, np.ndarray) else int(out)

    @property
    def piece_drifts(self) -> np.ndarray:
        """Fractional rate error of each piece, shape (K,) (one value for a straight line)."""
        if not self.knots_device_ns:
            return np.array([self.drift])
        kd = np.diff(np.asarray(self.knots_device_ns, dtype=np.int64))
        kh = np.diff(np.asarray(self.knots_host_ns, dtype=np.int64))
        return (kh - kd) / kd.astype(np.float64)

    @property
    def drift_change(self) -> float:
        """How far the rate wandered within the segment: max − min of the pieces' drifts (0 for a line)."""
        p = self.piece_drifts
        return float(p.max() - p.min())

    @property
    def offset_ns(self) -> float:
        """Host time of device time zero (a in host = a + b·device) on the line through (d0, h0)."""
        return self.h0 - self.d0 * (1.0 + self.drift)


def _envelope_edge(x: np.ndarray, y: np.ndarray) -> tuple[float, int]:
    """Slope and left end (index) of the lower-hull edge of (x, y) that spans mean(x).

    That edge is the optimum of the lower-envelope programme. It is found by bisection on the slope
    s: the point minimising y − s·x moves right as s grows, and the edge is found once the points
    for the two bracketing slopes are neighbours on the hull (numpy passes only, no loop per point).
    """
    xm = float(x.mean())
    spread = float(y.max() - y.min()) / float(x.max() - x.min()) + 1e-12

    def arg(s: float) -> int:
        return int(np.argmin(y - s * x))

    lo, hi = -4.0 * spread, 4.0 * spread
    a, b = arg(lo), arg(hi)
    while x[a] > xm:
        lo -= 2.0 * (hi - lo)
        a = arg(lo)
    while x[b] < xm:
        hi += 2.0 * (hi - lo)
        b = arg(hi)
    tol = 1e-9 * (float(np.abs(y).max()) + float(np.abs(x).max()) * max(abs(lo), abs(hi))) + 1e-9
    checked = (-1, -1)
    for _ in range(200):
        if x[b] > x[a] and (a, b) != checked:
            s = float((y[b] - y[a]) / (x[b] - x[a]))
            if float(np.min(y - y[a] - s * (x - x[a]))) >= -tol:
                return s, a  # no pair below the line through a and b: they are neighbours on the hull
            checked = (a, b)
        mid = 0.5 * (lo + hi)
        m = arg(mid)
        if x[m] <= xm:
            lo, a = mid, m
        else:
            hi, b = mid, m
    return 0.5 * (lo + hi), arg(0.5 * (lo + hi))


def _with_residuals(fit: ClockFit, d: np.ndarray, h: np.ndarray) -> ClockFit:
    residuals = (h - fit.to_host(d)).astype(np.float64)
    return ClockFit(
        d0=fit.d0,
        h0=fit.h0,
        drift=fit.drift,
        n=int(d.size),
        segment=fit.segment,
        residual_p50_ns=float(np.percentile(residuals, 50)),
        residual_p99_ns=float(np.percentile(residuals, 99)),
        knots_device_ns=fit.knots_device_ns,
        knots_host_ns=fit.knots_host_ns,
    )


def _line(d: np.ndarray, h: np.ndarray, segment: int) -> ClockFit:
    """The lower-envelope line of pairs sorted by device time, without its residual statistics."""
    d0, o0 = int(d[0]), int(h[0] - d[0])
    x = (d - d0).astype(np.float64)
    y = ((h - d) - o0).astype(np.float64)
    if d.size == 1 or x[-1] <= 0:
        k = int(np.argmin(y))
        return ClockFit(d0=int(d[k]), h0=int(h[k]), drift=0.0, n=int(d.size), segment=segment)
    slope, a = _envelope_edge(x, y)
    # host = d + o0 + y_a + slope·(x − x_a): the line passes through pair a itself
    return ClockFit(d0=int(d[a]), h0=int(h[a]), drift=slope, n=int(d.size), segment=segment)


def fit_lower_envelope(
    device_ns: np.ndarray, host_ns: np.ndarray, *, segment: int = 0, residuals: bool = True
) -> ClockFit:
    """Fit the line under all (device, host) pairs with the least total residual.

    Works in offsets o = host − device relative to the first pair, so the numbers stay small.

    :param residuals: also compute the residual percentiles (skip them where only the line is needed).
    """
    d = np.asarray(device_ns, dtype=np.int64)
    h = np.asarray(host_ns, dtype=np.int64)
    if d.size == 0:
        raise ValueError("no clock pairs to fit")
    order = np.argsort(d, kind="stable")
    d, h = d[order], h[order]
    fit = _line(d, h, segment)
    if not residuals or d[-1] == d[0]:
        return fit
    return _with_residuals(fit, d, h)


def fit_wandering(device_ns: np.ndarray, host_ns: np.ndarray, *, segment: int = 0) -> ClockFit:
    """Continuous piecewise-linear lower envelope of one clock segment (a line when the rate holds).

    The single line is the pilot: the pieces are fitted to the delays above it, in µs, so the
    programme's numbers stay small (see :mod:`rig.record.clockwander`).
    """
    line = fit_lower_envelope(device_ns, host_ns, segment=segment)
    d = np.asarray(device_ns, dtype=np.int64)
    h = np.asarray(host_ns, dtype=np.int64)
    order = np.argsort(d, kind="stable")
    d, h = d[order], h[order]
    if d.size < 2 * MIN_WINDOW_PAIRS:
        return line
    x = (d - d[0]) / 1e9
    r = (h - line.to_host(d)).astype(np.float64) / 1e3
    knots = choose_knots(x, r)
    v = fit_pieces(x, r, knots)
    if v is None:
        return line
    kd = d[0] + np.round(knots * 1e9).astype(np.int64)
    kh = line.to_host(kd) + np.round(v * 1e3).astype(np.int64)
    drift = float(((kh[-1] - kh[0]) - (kd[-1] - kd[0])) / (kd[-1] - kd[0]))
    fit = ClockFit(
        d0=int(kd[0]),
        h0=int(kh[0]),
        drift=drift,
        n=int(d.size),
        segment=segment,
        knots_device_ns=tuple(int(k) for k in kd),
        knots_host_ns=tuple(int(k) for k in kh),
    )
    return _with_residuals(fit, d, h)


def split_segments(
    device_ns: np.ndarray,
    host_ns: np.ndarray,
    *,
    jump_ns: int = DEFAULT_JUMP_NS,
    window: int = 20,
    confirm: int = 3,
) -> np.ndarray:
    """Segment index of each pair (in arrival order): a new segment starts at each reset or jump.

    Receive delays only ever *raise* the offset o = host − device, so the tests are safe against
    jitter, reordering and the bursts that follow a stalled link:

    * reset: the device time falls more than ``jump_ns`` below the segment's maximum and stays there
      for ``confirm`` pairs (one very late sample arriving out of order does not);
    * forward jump: o falls more than ``jump_ns`` below its minimum over the previous ``window`` pairs.
    """
    d = np.asarray(device_ns, dtype=np.int64)
    h = np.asarray(host_ns, dtype=np.int64)
    n = d.size
    boundary = np.zeros(n, dtype=bool)
    o = h - d
    start = 0
    seg_max = int(d[0]) if n else 0
    for i in range(1, n):
        if d[i] < seg_max - jump_ns:
            ahead = d[i : i + confirm]
            if ahead.size == min(confirm, n - i) and np.all(ahead < seg_max - jump_ns):
                boundary[i] = True
                start, seg_max = i, int(d[i])
            continue  # a straggler: not part of the running maximum
        lo = max(start, i - window)
        if o[i] < o[lo:i].min() - jump_ns:
            boundary[i] = True
            start = i
            seg_max = int(d[i])
        seg_max = max(seg_max, int(d[i]))
    return np.cumsum(boundary)


def fit_offline(
    device_ns: np.ndarray, host_ns: np.ndarray, *, jump_ns: int = DEFAULT_JUMP_NS, wander: bool = True
) -> tuple[list[ClockFit], np.ndarray]:
    """Fit every clock segment of a whole session; returns the fits and each pair's segment index.

    :param wander: fit a rate that may change slowly (:func:`fit_wandering`); False keeps one line per
        segment (:func:`fit_lower_envelope`, for comparison).
    """
    seg = split_segments(device_ns, host_ns, jump_ns=jump_ns)
    d = np.asarray(device_ns, dtype=np.int64)
    h = np.asarray(host_ns, dtype=np.int64)
    fit = fit_wandering if wander else fit_lower_envelope
    fits = [
        fit(d[seg == s], h[seg == s], segment=int(s)) for s in range(int(seg.max()) + 1) if np.any(seg == s)
    ]
    return fits, seg


def map_offline(
    device_ns: np.ndarray,
    host_ns: np.ndarray,
    *,
    latency_ns: int = 0,
    jump_ns: int = DEFAULT_JUMP_NS,
    wander: bool = True,
) -> tuple[np.ndarray, list[ClockFit], np.ndarray]:
    """Capture times in host ns for every pair, from an offline fit of all of them."""
    fits, seg = fit_offline(device_ns, host_ns, jump_ns=jump_ns, wander=wander)
    d = np.asarray(device_ns, dtype=np.int64)
    out = np.empty(d.size, dtype=np.int64)
    for fit in fits:
        mask = seg == fit.segment
        out[mask] = fit.to_host(d[mask]) - latency_ns
    return out, fits, seg
