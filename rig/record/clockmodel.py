"""Per-device clock models: map device time to host time, host ≈ a + b·device, robustly.

Receive delays are one-sided (a sample never arrives before it was captured), so the host stamps
lie *above* the true line by the transport delay. Least squares would put the line through the
middle of the delay distribution; we fit the **lower envelope** instead: the line under every
point that minimises the total residual (a small linear programme whose optimum is the edge of the
lower convex hull that spans the mean device time). See ../shared/specs/recording.md.

A constant transport latency cannot be observed from one-way stamps; give it per device
(``latency_ns``) and it is subtracted from the mapped time.

Clock resets and jumps (device time going back, or advancing inconsistently with host time) split
the pairs into segments, each fitted on its own.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

#: device and host time disagreeing by more than this between consecutive samples is a clock jump
DEFAULT_JUMP_NS = 50_000_000


@dataclass(frozen=True, kw_only=True)
class ClockFit:
    """host_ns = h0 + (device_ns − d0)·(1 + drift) for device times in one segment.

    :param d0, h0: a point on the line (device ns, host ns).
    :param drift: fractional rate error of the device clock (1e-6 = 1 ppm).
    :param n: pairs the fit used.
    :param residual_p50_ns, residual_p99_ns: receive delay above the line (≥ 0).
    :param segment: index of the clock segment (increments at each reset/jump).
    """

    d0: int
    h0: int
    drift: float
    n: int
    residual_p50_ns: float = 0.0
    residual_p99_ns: float = 0.0
    segment: int = 0

    def to_host(self, device_ns: np.ndarray | int) -> np.ndarray | int:
        """Map device times (ns) to host times (ns) on this line."""
        if isinstance(device_ns, np.ndarray):
            dd = (device_ns.astype(np.int64) - self.d0).astype(np.float64)
            return self.h0 + np.round(dd * (1.0 + self.drift)).astype(np.int64)
        return self.h0 + round((int(device_ns) - self.d0) * (1.0 + self.drift))

    @property
    def offset_ns(self) -> float:
        """Host time of device time zero (a in host = a + b·device)."""
        return self.h0 - self.d0 * (1.0 + self.drift)


def _lower_hull(x: np.ndarray, y: np.ndarray) -> list[int]:
    """Indices of the lower convex hull of points sorted by x (Andrew's monotone chain)."""
    hull: list[int] = []
    for i in range(len(x)):
        while len(hull) >= 2:
            o, a = hull[-2], hull[-1]
            cross = (x[a] - x[o]) * (y[i] - y[o]) - (y[a] - y[o]) * (x[i] - x[o])
            if cross <= 0:
                hull.pop()
            else:
                break
        hull.append(i)
    return hull


def fit_lower_envelope(device_ns: np.ndarray, host_ns: np.ndarray, *, segment: int = 0) -> ClockFit:
    """Fit the line under all (device, host) pairs with the least total residual.

    Works in offsets o = host − device relative to the first pair, so the numbers stay small.
    """
    d = np.asarray(device_ns, dtype=np.int64)
    h = np.asarray(host_ns, dtype=np.int64)
    if d.size == 0:
        raise ValueError("no clock pairs to fit")
    order = np.argsort(d, kind="stable")
    d, h = d[order], h[order]
    d0, o0 = int(d[0]), int(h[0] - d[0])
    x = (d - d0).astype(np.float64)
    y = ((h - d) - o0).astype(np.float64)
    if d.size == 1 or x[-1] <= 0:
        k = int(np.argmin(y))
        return ClockFit(d0=int(d[k]), h0=int(h[k]), drift=0.0, n=int(d.size), segment=segment)
    hull = _lower_hull(x, y)
    mean_x = float(x.mean())
    slope, ax, ay = 0.0, x[hull[0]], y[hull[0]]
    for a, b in zip(hull, hull[1:], strict=False):
        if x[a] <= mean_x <= x[b] and x[b] > x[a]:
            slope = (y[b] - y[a]) / (x[b] - x[a])
            ax, ay = x[a], y[a]
            break
    # host = d + o0 + ay + slope·(x − ax)  ⇒  with D = d − d0: host = (d0 + ax) + o0 + ay + (1 + slope)·(D − ax)
    d_ref = d0 + int(round(ax))
    h_ref = d_ref + o0 + int(round(ay))
    fit = ClockFit(d0=d_ref, h0=h_ref, drift=float(slope), n=int(d.size), segment=segment)
    residuals = (h - fit.to_host(d)).astype(np.float64)
    return ClockFit(d0=d_ref, h0=h_ref, drift=float(slope), n=int(d.size),
                    residual_p50_ns=float(np.percentile(residuals, 50)),
                    residual_p99_ns=float(np.percentile(residuals, 99)), segment=segment)


def split_segments(device_ns: np.ndarray, host_ns: np.ndarray, *, jump_ns: int = DEFAULT_JUMP_NS,
                   window: int = 20, confirm: int = 3) -> np.ndarray:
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
            ahead = d[i:i + confirm]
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


def fit_offline(device_ns: np.ndarray, host_ns: np.ndarray, *,
                jump_ns: int = DEFAULT_JUMP_NS) -> tuple[list[ClockFit], np.ndarray]:
    """Fit every clock segment of a whole session; returns the fits and each pair's segment index."""
    seg = split_segments(device_ns, host_ns, jump_ns=jump_ns)
    d = np.asarray(device_ns, dtype=np.int64)
    h = np.asarray(host_ns, dtype=np.int64)
    fits = [fit_lower_envelope(d[seg == s], h[seg == s], segment=int(s)) for s in range(int(seg.max()) + 1)
            if np.any(seg == s)]
    return fits, seg


def map_offline(device_ns: np.ndarray, host_ns: np.ndarray, *, latency_ns: int = 0,
                jump_ns: int = DEFAULT_JUMP_NS) -> tuple[np.ndarray, list[ClockFit], np.ndarray]:
    """Capture times in host ns for every pair, from an offline fit of all of them."""
    fits, seg = fit_offline(device_ns, host_ns, jump_ns=jump_ns)
    d = np.asarray(device_ns, dtype=np.int64)
    out = np.empty(d.size, dtype=np.int64)
    by_segment = {f.segment: f for f in fits}
    for s, fit in by_segment.items():
        mask = seg == s
        out[mask] = fit.to_host(d[mask]) - latency_ns
    return out, fits, seg


class OnlineClock:
    """Live clock model of one device: refits the lower envelope over a sliding window.

    :param name: device name (for events).
    :param window: pairs kept for the fit.
    :param refit_every: refit after this many new pairs (every pair while the window is young).
    :param latency_ns: known constant transport latency, subtracted from mapped times.
    :param jump_ns: threshold for a clock jump.
    """

    def __init__(self, name: str, *, window: int = 1000, refit_every: int = 100, latency_ns: int = 0,
                 jump_ns: int = DEFAULT_JUMP_NS):
        self.name = name
        self.latency_ns = latency_ns
        self.jump_ns = jump_ns
        self._refit_every = refit_every
        self._d: deque[int] = deque(maxlen=window)
        self._h: deque[int] = deque(maxlen=window)
        self._recent_offsets: deque[int] = deque(maxlen=20)
        self._max_device = -(2**62)
        self._behind: list[tuple[int, int]] = []  # pairs far behind the running maximum (reset?)
        self.confirm = 3
        self._since_fit = 0
        self.segment = 0
        self.fit: ClockFit | None = None
        self.resets = 0

    def update(self, device_ns: int, host_ns: int) -> tuple[int, bool]:
        """Add a pair; returns (capture time in host ns, whether a reset/jump was detected)."""
        reset = False
        offset = host_ns - device_ns
        if self._d:
            # the same two tests as split_segments
            if device_ns < self._max_device - self.jump_ns:
                self._behind.append((device_ns, host_ns))
                if len(self._behind) < self.confirm:
                    return host_ns - self.latency_ns, False  # a straggler, or the start of a reset
                pairs, self._behind = self._behind, []
                self._restart()
                for d, h in pairs[:-1]:
                    self._d.append(d)
                    self._h.append(h)
                    self._recent_offsets.append(h - d)
                reset = True
            else:
                self._behind.clear()
                if offset < min(self._recent_offsets) - self.jump_ns:
                    self._restart()
                    reset = True
        self._max_device = max(device_ns, *self._d) if reset and self._d else max(self._max_device, device_ns)
        self._d.append(device_ns)
        self._h.append(host_ns)
        self._recent_offsets.append(offset)
        self._since_fit += 1
        if self.fit is None or self._since_fit >= self._refit_every or len(self._d) < 20:
            self.fit = fit_lower_envelope(np.fromiter(self._d, np.int64, len(self._d)),
                                          np.fromiter(self._h, np.int64, len(self._h)), segment=self.segment)
            self._since_fit = 0
        # the newest pair may lie below a stale line: never map above its own receive time
        mapped = min(int(self.fit.to_host(device_ns)), host_ns) - self.latency_ns
        return mapped, reset

    def _restart(self) -> None:
        self._d.clear()
        self._h.clear()
        self._recent_offsets.clear()
        self.segment += 1
        self.resets += 1
        self.fit = None
