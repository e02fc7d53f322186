"""Live clock model of one device: a lower-envelope line over the recent past, its length chosen from the data.

The recorder needs a capture time for every sample as it arrives, so it cannot wait for the offline
piecewise fit. It fits the lower-envelope line over windows ending at the newest pair (``min_pairs``,
twice that, … up to everything kept) and maps with the longest window whose prediction for *now* agrees
with the next two shorter ones within their noise ``lam · δ / n`` (δ: median delay above the shortest
fit). A steady clock therefore uses all it has kept (least noise); a warming crystal, whose rate bends
the long windows away from the recent pairs, gets a window short enough to follow it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import replace

import numpy as np

from rig.record.clockmodel import DEFAULT_JUMP_NS, ClockFit, fit_lower_envelope

#: agreement threshold for the window choice, in units of δ/n: the line's value at the newest pair is an
#: extrapolation, about twice as noisy as the middle of an offline piece
ONLINE_LAM = 30.0
#: shortest window, device seconds
MIN_WINDOW_S = 2.0
#: a fitted rate error beyond this (1000 ppm) is no crystal but a window swamped by a burst
MAX_DRIFT = 1e-3


def choose_window(
    d: np.ndarray, h: np.ndarray, *, min_pairs: int, min_s: float = MIN_WINDOW_S, lam: float = ONLINE_LAM
) -> ClockFit:
    """The lower-envelope line over the most recent pairs, window length by the rule of the module.

    :param d, h: device and host times (ns), shape (N,), in arrival order, newest last.
    :param min_pairs, min_s: the shortest window has at least this many pairs and device seconds (a
        stalled link delivers a burst of pairs at one host time: a short window can be all burst).
    """
    n = d.size
    span_s = max(float(d.max() - d.min()) / 1e9, 1e-9)
    k = max(min_pairs, int(np.ceil(min_s * n / span_s)))
    sizes = []
    while k < n:
        sizes.append(k)
        k *= 2
    sizes.append(n)
    fits = [fit_lower_envelope(d[-k:], h[-k:], residuals=False) for k in sizes]
    sane = [i for i, f in enumerate(fits) if abs(f.drift) <= MAX_DRIFT]
    if len(sane) <= 1:
        return fits[sane[0] if sane else -1]
    now = int(d[-1])
    at_now = [float(f.to_host(now)) for f in fits]
    longest = fits[sane[-1]]  # the least disturbed by a burst
    delta = max(float(np.median(h[-longest.n :] - longest.to_host(d[-longest.n :]))), 1.0)
    for pos in range(len(sane) - 1, 0, -1):
        j, shorter = sane[pos], sane[max(0, pos - 2) : pos]
        if all(abs(at_now[j] - at_now[i]) <= lam * delta / sizes[i] for i in shorter):
            return fits[j]
    return fits[sane[0]]


class OnlineClock:
    """Live clock model of one device: refits the lower envelope over a window chosen from the data.

    :param name: device name (for events).
    :param window: most pairs kept (the longest window).
    :param min_pairs: shortest window tried.
    :param refit_every: refit after this many new pairs (every pair while the window is young) …
    :param refit_s: … and at least this many device seconds after the last fit.
    :param latency_ns: known constant transport latency, subtracted from mapped times.
    :param jump_ns: threshold for a clock jump.
    """

    def __init__(
        self,
        name: str,
        *,
        window: int = 16384,
        min_pairs: int = 128,
        refit_every: int = 100,
        refit_s: float = 0.5,
        latency_ns: int = 0,
        jump_ns: int = DEFAULT_JUMP_NS,
    ):
        self.name = name
        self.latency_ns = latency_ns
        self.jump_ns = jump_ns
        self._refit_every = refit_every
        self._refit_ns = round(refit_s * 1e9)
        self._min_pairs = min_pairs
        self._d: deque[int] = deque(maxlen=window)
        self._h: deque[int] = deque(maxlen=window)
        self._recent_offsets: deque[int] = deque(maxlen=20)
        self._max_device = -(2**62)
        self._behind: list[tuple[int, int]] = []  # pairs far behind the running maximum (reset?)
        self.confirm = 3
        self._since_fit = 0
        self._fit_device_ns = 0
        self._n_at_fit = 0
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
        # at high rates refit at most every refit_s, except while the kept history is still doubling
        due = self._since_fit >= self._refit_every and (
            device_ns - self._fit_device_ns >= self._refit_ns or len(self._d) >= 2 * self._n_at_fit
        )
        if self.fit is None or due or len(self._d) < 20:
            fit = choose_window(
                np.fromiter(self._d, np.int64, len(self._d)),
                np.fromiter(self._h, np.int64, len(self._h)),
                min_pairs=self._min_pairs,
            )
            self.fit = replace(fit, segment=self.segment)
            self._since_fit = 0
            self._fit_device_ns = device_ns
            self._n_at_fit = len(self._d)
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
        self._n_at_fit = 0
