"""SRI M8128 frame decoder throughput, as frames/s and as a multiple of what the link can carry.

Run: ``.venv/bin/python bench/bench_sri_decoder.py [--frames N]``. Every case runs in this one process,
best of three, so the ratios compare like with like. Link limits are 8N1 arithmetic: 31-byte SUM frames
x 10 bit -> 371.6 frames/s at 115200 baud, 2972.9 at 921600 (34-byte CRC32 frames: 338.8, 2710.6).
"""

from __future__ import annotations

import argparse
import random
import time
from collections.abc import Callable

from drivers.sri.codec import CheckMode, Frame, max_frame_rate_hz
from drivers.sri.decoder import FrameDecoder


def make_stream(n: int, check: CheckMode, damage_p: float, seed: int = 0) -> bytes:
    """``n`` consecutive frames; with probability ``damage_p`` a frame gets a flipped bit or a garbage burst."""
    rng = random.Random(seed)
    parts = []
    for k in range(n):
        values = [rng.uniform(-50, 50) for _ in range(3)] + [rng.uniform(-1, 1) for _ in range(3)]
        raw = bytearray(
            Frame(package=k % 65536, force_n=tuple(values[:3]), torque_nm=tuple(values[3:])).encode(check)
        )
        if rng.random() < damage_p:
            if rng.random() < 0.5:
                raw[rng.randrange(len(raw))] ^= 1 << rng.randrange(8)
            else:
                raw += rng.randbytes(rng.randint(1, 40))
        parts.append(bytes(raw))
    return b"".join(parts)


def best_of(runs: int, fn: Callable[[], int]) -> tuple[float, int]:
    best, count = float("inf"), 0
    for _ in range(runs):
        t0 = time.perf_counter()
        count = fn()
        best = min(best, time.perf_counter() - t0)
    return best, count


def streaming(data: bytes, check: CheckMode, chunk: int) -> Callable[[], int]:
    def run() -> int:
        dec = FrameDecoder(check)
        n = 0
        for i in range(0, len(data), chunk):
            n += len(dec.feed_timed(data[i : i + chunk], i))
        return n + len(dec.flush())

    return run


def strict(data: bytes, check: CheckMode) -> Callable[[], int]:
    size = check.frame_size

    def run() -> int:
        return sum(1 for i in range(0, len(data), size) if Frame.decode(data[i : i + size], check))

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000, help="frames per case (default: %(default)s)")
    args = parser.parse_args()
    print(f"{'case':46s} {'frames/s':>11s} {'x 115200':>9s} {'x 921600':>9s} {'vs strict':>9s}")
    for check in CheckMode:
        slow, fast = max_frame_rate_hz(115200, check), max_frame_rate_hz(921600, check)
        print(f"{check.value} link limits: {slow:.1f} frames/s at 115200 baud, {fast:.1f} at 921600 baud")
        clean = make_stream(args.frames, check, 0.0)
        noisy = make_stream(args.frames, check, 0.01, seed=1)
        t_ref, n_ref = best_of(3, strict(clean, check))
        ref_rate = n_ref / t_ref
        cases = [
            (f"{check.value}: strict Frame.decode per frame (reference)", t_ref, n_ref),
            (f"{check.value}: FrameDecoder, 4096-byte reads", *best_of(3, streaming(clean, check, 4096))),
            (
                f"{check.value}: FrameDecoder, one frame per read",
                *best_of(3, streaming(clean, check, check.frame_size)),
            ),
            (f"{check.value}: FrameDecoder, 7-byte reads", *best_of(3, streaming(clean, check, 7))),
            (
                f"{check.value}: FrameDecoder, 1% damaged, 4096-byte reads",
                *best_of(3, streaming(noisy, check, 4096)),
            ),
        ]
        for name, seconds, count in cases:
            rate = count / seconds
            print(f"{name:46s} {rate:11.0f} {rate / slow:9.0f} {rate / fast:9.0f} {rate / ref_rate:9.2f}")


if __name__ == "__main__":
    main()
