"""Clock quality for the doctor: how far each device's rate wandered, and delays that no clock model explains.

The offline model (:func:`rig.record.clockmodel.fit_offline`) follows a rate that changes slowly. What it
cannot follow lifts the *floor* of the receive delays above the fit: when the fit is right, some pair of
every few dozen arrives almost at once, so the smallest delay of each block of pairs stays near the
noise floor of the link. The local floor here is the median, over ``FLOOR_SPAN_BLOCKS`` consecutive
blocks of ``FLOOR_BLOCK_PAIRS`` pairs, of each block's smallest delay (robust to one unlucky block).
A local floor well above what the delays alone give (measured from the spread inside each block, which
a slow misfit does not change) means the fit misses a structure there (a rate
change faster than its pieces, an offset step below the jump threshold, a lasting extra delay), and
capture times there may be off by as much.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.record.clockmodel import ClockFit

FLOOR_BLOCK_PAIRS = 20
FLOOR_SPAN_BLOCKS = 11
#: the delays alone can lift a local floor to about this many times (block spread / block size), where the
#: block spread is the median − minimum delay of a block (scale-free: exponential, uniform, half-normal)
NOISE_FACTOR = 4.0


@dataclass(frozen=True, kw_only=True)
class ClockQuality:
    """Wander and unexplained structure of one device's clock over a session.

    :param drift_change_ppm: largest change of the fitted rate within one clock segment (max − min), ppm.
    :param unexplained_ms: highest local floor of the delays above the fit, ms (near the link's own floor
        when the fit explains the pairs; see the module).
    :param unexplained_at_s: device time of that floor, s from its segment's start.
    :param noise_ms: the highest floor the delays alone would plausibly give, ms.
    """

    drift_change_ppm: float
    unexplained_ms: float
    unexplained_at_s: float
    noise_ms: float


def is_unexplained(unexplained_ms: float, noise_ms: float, limit_ms: float) -> bool:
    """Whether the highest local floor exceeds both ``limit_ms`` and what the link's own delays could give."""
    return unexplained_ms > max(limit_ms, noise_ms)


def local_floors(device_ns: np.ndarray, residual_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Local floors of one segment's delays above its fit, in device-time order, and their noise level.

    :param device_ns: device times of the segment's pairs, shape (N,), any order.
    :param residual_ns: host time above the fit of each pair, ns, shape (N,).
    :return: device ns at the middle of each run of ``FLOOR_SPAN_BLOCKS`` blocks, its floor (ns), both
        shape (B − span + 1,) for B = N // FLOOR_BLOCK_PAIRS blocks, and the noise level (ns) the delays
        alone give. Empty below three blocks: too few pairs to tell structure from noise.
    """
    order = np.argsort(device_ns, kind="stable")
    d = np.asarray(device_ns, dtype=np.int64)[order]
    r = np.asarray(residual_ns, dtype=np.float64)[order]
    blocks = d.size // FLOOR_BLOCK_PAIRS
    if blocks < 3:
        return np.zeros(0), np.zeros(0), 0.0
    cut = blocks * FLOOR_BLOCK_PAIRS
    block_r = r[:cut].reshape(blocks, FLOOR_BLOCK_PAIRS)
    mins = block_r.min(axis=1)
    spread = float(np.median(np.median(block_r, axis=1) - mins))
    middles = d[:cut].reshape(blocks, FLOOR_BLOCK_PAIRS)[:, FLOOR_BLOCK_PAIRS // 2].astype(np.float64)
    span = min(FLOOR_SPAN_BLOCKS, blocks)
    floors = np.median(np.lib.stride_tricks.sliding_window_view(mins, span), axis=1)
    return middles[span // 2 : span // 2 + floors.size], floors, NOISE_FACTOR * spread / FLOOR_BLOCK_PAIRS


def clock_quality(
    device_ns: np.ndarray, host_ns: np.ndarray, fits: list[ClockFit], segment: np.ndarray
) -> ClockQuality:
    """Rate wander and the highest local delay floor, from the raw pairs and their offline fits."""
    d = np.asarray(device_ns, dtype=np.int64)
    h = np.asarray(host_ns, dtype=np.int64)
    change = max((f.drift_change for f in fits), default=0.0)
    worst, worst_at, noise = 0.0, 0.0, 0.0
    for fit in fits:
        mask = segment == fit.segment
        middles, floors, seg_noise = local_floors(d[mask], h[mask] - fit.to_host(d[mask]))
        if floors.size == 0:
            continue
        noise = max(noise, seg_noise)
        k = int(np.argmax(floors))
        if floors[k] > worst:
            worst, worst_at = float(floors[k]), float(middles[k] - d[mask].min()) / 1e9
    return ClockQuality(
        drift_change_ppm=change * 1e6,
        unexplained_ms=worst / 1e6,
        unexplained_at_s=worst_at,
        noise_ms=noise / 1e6,
    )
