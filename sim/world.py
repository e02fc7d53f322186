"""One shared simulated bench: the phantom stepping in sim time, and periodic device tasks.

Two ways to run, behind one clock shape (``now_ns`` / ``sleep_until_ns``):

* **free-running** (only in-process twins): the caller advances the world with :meth:`run_until`;
  time is sim time, faster than real time and deterministic.
* **paced** (real drivers or protocol-level simulators take part): a background thread steps the
  world so sim time follows ``CLOCK_MONOTONIC``; other threads command it under a lock.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from drivers.threads import join_started
from sim.phantom import HOME_POSE, Phantom, PhantomConfig
from sim.trajectory import TrapezoidalMove

#: how far a paced world's sim time may fall behind CLOCK_MONOTONIC (s). On a host too slow for the
#: physics (a 2-core machine with both cores busy: the test suite's real-time tests) the twins'
#: samples, stamped with sim time, fell 1.5 s behind the clock and the recorder closed before
#: the last ones were made; the supervisor's staleness checks look at host time, so 50 ms is well
#: inside a real bench's 0.1 s.
MAX_PACED_LAG_S = 0.05


@dataclass
class _Task:
    name: str
    period_ns: int
    next_ns: int
    callback: Callable[[int], None]


class SimClock:
    """The free-running clock of a :class:`SimWorld`: now is sim time; sleeping advances the world."""

    def __init__(self, world: SimWorld):
        self._world = world

    def now_ns(self) -> int:
        return self._world.now_ns()

    def sleep_until_ns(self, t_ns: int) -> None:
        self._world.run_until_ns(t_ns)


class SimWorld:
    """The phantom plus everything scheduled on sim time.

    :param config: phantom parameters.
    :param render: build the renderer (cameras need it).
    :param t0_ns: host time of sim time zero (free-running: 0; paced: monotonic at start).
    """

    def __init__(self, config: PhantomConfig | None = None, *, render: bool = True, t0_ns: int = 0):
        self.phantom = Phantom(config, render=render)
        self.dt_ns = round(self.phantom.config.timestep_s * 1e9)
        self.t0_ns = t0_ns
        self._steps = 0
        self._tasks: list[_Task] = []
        self._move: TrapezoidalMove | None = None
        self._hold_pose: tuple[float, ...] = HOME_POSE
        self.lock = threading.RLock()
        self.clock = SimClock(self)
        self._pacer: threading.Thread | None = None
        self._pacing = threading.Event()
        #: paced mode: how far sim time may fall behind the clock before it jumps ahead (the phantom's
        #: response then slows, but what the twins stamp stays the host's time); how much it skipped
        self.max_lag_s = MAX_PACED_LAG_S
        self.skipped_ns = 0
        self.skips = 0
        self.phantom.set_flange_pose(HOME_POSE)
        self.step_hooks: list[Callable[[SimWorld], None]] = []

    # ------------------------------------------------------------------ time
    def now_ns(self) -> int:
        """Host time of the current sim state, ns."""
        return self.t0_ns + self._steps * self.dt_ns

    @property
    def time_s(self) -> float:
        return self._steps * self.dt_ns / 1e9

    def add_task(self, name: str, rate_hz: float, callback: Callable[[int], None], *, offset_s: float = 0.0) -> None:
        """Call ``callback(t_host_ns)`` whenever sim time crosses k/rate_hz (+ offset)."""
        if rate_hz <= 0:
            raise ValueError(f"{name}: rate_hz must be > 0, got {rate_hz}")
        period = round(1e9 / rate_hz)
        with self.lock:
            start = self.now_ns() + round(offset_s * 1e9)
            self._tasks.append(_Task(name, period, start, callback))

    def remove_task(self, name: str) -> None:
        with self.lock:
            self._tasks = [t for t in self._tasks if t.name != name]

    def run_until_ns(self, t_ns: int) -> None:
        """Step the physics until host time ``t_ns``, firing due tasks (free-running mode)."""
        while self.now_ns() < t_ns:
            self.step()

    def run_for(self, seconds: float) -> None:
        self.run_until_ns(self.now_ns() + round(seconds * 1e9))

    def step(self) -> None:
        """One physics step, then every task whose time has come."""
        with self.lock:
            self._fire_due()
            t_next_s = (self._steps + 1) * self.dt_ns / 1e9
            if self._move is not None:
                self.phantom.set_flange_pose(self._move.pose_at(t_next_s))
                if self._move.done(t_next_s):
                    self._hold_pose = self._move.end
                    self._move = None
            self.phantom.step()
            self._steps += 1
            for hook in self.step_hooks:
                hook(self)

    def _fire_due(self) -> None:
        now = self.now_ns()
        for task in self._tasks:
            # tasks fire at the first step at or after their due time; sample times are step times
            if now >= task.next_ns - self.dt_ns // 2:
                task.callback(now)
                task.next_ns += task.period_ns
                while task.next_ns <= now - self.dt_ns // 2:  # never bunch up after a pause
                    task.next_ns += task.period_ns

    # ------------------------------------------------------------------ flange motion
    def move_flange(self, target: tuple[float, ...], *, speed: float, acc: float) -> TrapezoidalMove:
        """Start a trapezoidal move of the flange from where it is now."""
        with self.lock:
            start = self.commanded_pose()
            move = TrapezoidalMove(start=start, end=tuple(target), speed=speed, acc=acc, t0_s=self.time_s)
            self._move = move
            return move

    def stop_flange(self) -> None:
        """Stop the flange where it is now."""
        with self.lock:
            self._hold_pose = self.commanded_pose()
            self._move = None

    def set_flange(self, pose: tuple[float, ...]) -> None:
        """Put the flange at ``pose`` directly (protocol-level simulators drive it this way)."""
        with self.lock:
            self._move = None
            self._hold_pose = tuple(pose)
            self.phantom.set_flange_pose(self._hold_pose)

    def commanded_pose(self) -> tuple[float, ...]:
        if self._move is not None:
            return self._move.pose_at(self.time_s)
        return self._hold_pose

    def moving(self) -> bool:
        return self._move is not None

    # ------------------------------------------------------------------ paced mode
    def start_paced(self) -> None:
        """Step in a background thread so sim time tracks CLOCK_MONOTONIC from now on."""
        if self._pacer is not None:
            return
        with self.lock:
            new_t0 = time.monotonic_ns() - self._steps * self.dt_ns
            for task in self._tasks:  # keep each task's phase in sim time
                task.next_ns += new_t0 - self.t0_ns
            self.t0_ns = new_t0
        self._pacing.set()
        self._pacer = threading.Thread(target=self._pace, name="sim-world", daemon=True)
        self._pacer.start()

    def _pace(self) -> None:
        max_lag_ns = round(self.max_lag_s * 1e9)
        while self._pacing.is_set():
            target = time.monotonic_ns()
            behind = target - self.now_ns()  # only this thread steps, so it holds until the jump
            # the host cannot keep up: sim time jumps to the clock rather than drift behind it
            if behind > max_lag_ns:
                with self.lock:
                    skip = behind // self.dt_ns * self.dt_ns
                    self.t0_ns += skip
                    self.skipped_ns += skip
                    self.skips += 1
            if self.now_ns() + self.dt_ns <= target:
                self.step()
                time.sleep(0)  # catching up: let threads waiting for the lock (the simulators) in
            else:
                time.sleep(max(0.0, (self.now_ns() + self.dt_ns - target) / 1e9))

    def stop_paced(self) -> None:
        self._pacing.clear()
        if self._pacer is not None:
            join_started(self._pacer)
            self._pacer = None

    def close(self) -> None:
        self.stop_paced()
        self.phantom.close()
