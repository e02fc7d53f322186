"""A paced world on a host too slow for its physics: sim time keeps to the clock instead of drifting behind it.

The twins stamp their samples with the world's time; when it fell behind (both cores busy) a mixed
bench's force samples trailed the clock by 1.5 s and the session closed before the last ones existed.
"""

import time

from sim.phantom import PhantomConfig
from sim.world import SimWorld


def _slow_world() -> SimWorld:
    world = SimWorld(PhantomConfig(cellcount=(4, 4, 1)), render=False)
    step_s = 3 * world.dt_ns / 1e9  # every step takes three steps' worth of wall time
    world.step_hooks.append(lambda _w: time.sleep(step_s))
    return world


def _lag_after(world: SimWorld, seconds: float) -> float:
    """Pace ``world`` for ``seconds``, then how far its time trails CLOCK_MONOTONIC (s)."""
    world.start_paced()
    try:
        time.sleep(seconds)
        with world.lock:
            return (time.monotonic_ns() - world.now_ns()) / 1e9
    finally:
        world.close()


def test_a_paced_world_that_cannot_keep_up_jumps_to_the_clock_and_counts_what_it_skipped():
    world = _slow_world()
    stamps: list[int] = []
    world.add_task("sampler", 100.0, stamps.append)
    lag_s = _lag_after(world, 1.0)
    assert lag_s <= world.max_lag_s + 0.1, lag_s  # the jump waits for the step under way
    assert world.skips > 0 and world.skipped_ns / 1e9 > 0.3, (world.skips, world.skipped_ns)
    gaps = [(b - a) / 1e9 for a, b in zip(stamps, stamps[1:], strict=False)]
    assert stamps and max(gaps) <= world.max_lag_s + 0.1, max(gaps)  # samples go on, with short gaps


def test_without_the_jump_the_same_world_falls_behind():
    """The check above can fail: the same slow world allowed to lag drifts by most of the second."""
    world = _slow_world()
    world.max_lag_s = 1e9
    lag_s = _lag_after(world, 1.0)
    assert lag_s > 0.3 and world.skips == 0, lag_s
