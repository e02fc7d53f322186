"""Run a protocol on the bench: sim twins (free-running, deterministic) or real drivers (monotonic time).

One MCAP per session: protocol and parameters in the metadata, phase boundaries as ``phase`` events,
the safety supervisor checking every control period, pumping for the whole session when enabled.
Abort (Ctrl-C, :meth:`SessionRunner.request_abort`) vents, lifts the tool to the hover height and
goes home; a safety trip stops everything where it is and stays latched.

>>> import tempfile
>>> from rig.protocol import load_protocol
>>> out = tempfile.mkdtemp()
>>> result = run_protocol(load_protocol("natural_motion").quick(), None, out, seed=1, camera=False,
...                       phantom_overrides={"cellcount": (4, 4, 1)})
>>> result.status, [p.name for p in result.phases], result.path.name
('completed', ['rest'], 'natural_motion_s1_001.mcap')
"""

from __future__ import annotations

import contextlib
import json
import math
import platform
import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from drivers.base import DeviceTimeoutError, DriverError, NotConnectedError, SafetyError
from drivers.clock import MONOTONIC
from rig.bench_config import BenchConfig, build_devices, load_bench_config
from rig.errors import UserError
from rig.protocol import Protocol, ProtocolError, PushMode, Trial, load_protocol
from rig.recorder import Recorder, TimeAnchor
from rig.safety import GuardedArm, GuardedRegulator, SafetySupervisor, SafetyTicker, SafetyTripError, Trip

__all__ = ["PhaseRecord", "Progress", "PushResult", "SessionResult", "SessionRunner", "run_protocol"]


@dataclass(frozen=True, kw_only=True)
class PhaseRecord:
    """One phase of a session: name, trial index (None outside trials), start and end in session seconds."""

    name: str
    trial: int | None
    t_start_s: float
    t_end_s: float


@dataclass(frozen=True, kw_only=True)
class PushResult:
    """How a push ended.

    :param force_n: mean Fz over the last 0.1 s of the push; ``lock_force_n`` the mean over the lock.
    :param depth_mm: flange depth below the rest-surface contact height at the end of the push.
    :param settled: force pushes: within tolerance for ``settle_s``; depth pushes: the depth was reached.
    """

    trial: int
    mode: PushMode
    target: float
    force_n: float
    depth_mm: float
    settled: bool
    duration_s: float
    lock_force_n: float | None = None


@dataclass(frozen=True, kw_only=True)
class SessionResult:
    """What a session did and where it is: ``status`` is completed, aborted, tripped or error."""

    path: Path
    protocol: str
    status: str
    trip: Trip | None
    phases: tuple[PhaseRecord, ...]
    pushes: tuple[PushResult, ...]
    backend: str
    seed: int
    session_s: float
    wall_s: float
    counts: dict[str, int]
    dropped: dict[str, int]

    @property
    def ok(self) -> bool:
        return self.status == "completed"


@dataclass(frozen=True, kw_only=True)
class Progress:
    """What the terminal shows; ``paused``: a pause is requested, ``holding``: the session is holding for it."""

    phase: str
    trial: int | None
    n_trials: int
    t_s: float
    total_s: float
    fz_n: float
    pressure_bar: float
    paused: bool
    holding: bool = False


class _Aborted(Exception):
    pass


class _Tripped(Exception):
    pass


def _versions() -> dict[str, str]:
    import mcap
    import numpy

    from rig import __version__

    out = {
        "surgebench": __version__,
        "mcap": mcap.__version__,
        "numpy": numpy.__version__,
        "python": platform.python_version(),
    }
    with contextlib.suppress(ImportError):
        import mujoco

        out["mujoco"] = mujoco.__version__
    return out


class SessionRunner:
    """Executes one protocol on one bench; ``open() → run() → close()`` (or a ``with`` block and ``run()``).

    :param protocol: what to do; ``bench``: on which devices (``sim=True`` swaps every role for its twin).
    :param out_dir: where the session file goes; ``name``: its stem (default ``<protocol>_s<seed>_<n>``).
    :param seed: seed of the sim twins' noise.
    :param phantom_overrides: PhantomConfig fields on top of the bench's ``[sim] phantom`` table.
    :param camera: record the camera role (False skips it, e.g. for fast tests).
    :param faults: sim faults to inject (:class:`sim.faults.Fault`).
    :param progress: called with a :class:`Progress` at every phase change and every 0.1 s of session time.
    :param tags: extra key → value pairs recorded in the parameters (e.g. ``environment``).
    """

    def __init__(
        self,
        protocol: Protocol,
        bench: BenchConfig,
        out_dir: str | Path,
        *,
        sim: bool = True,
        seed: int = 0,
        phantom_overrides: Mapping[str, Any] | None = None,
        camera: bool = True,
        faults: Sequence[Any] = (),
        progress: Callable[[Progress], None] | None = None,
        tags: Mapping[str, Any] | None = None,
        name: str | None = None,
    ):
        self.protocol = protocol
        self.bench = bench.simulated() if sim else bench
        self.sim = self.bench.all_sim
        self.seed, self.camera, self.faults = int(seed), camera, list(faults)
        self.phantom_overrides = dict(phantom_overrides or {})
        self.progress_fn, self.tags = progress, dict(tags or {})
        self.out_dir = Path(out_dir)
        if not self.out_dir.is_dir():
            raise UserError(f"{self.out_dir}: output directory does not exist")
        if self.faults and not self.sim:
            raise UserError("faults can only be injected when every role is simulated (--sim)")
        self.path = self.out_dir / f"{name or self._free_name()}.mcap"
        self.period_s = 1.0 / self.bench.control_rate_hz
        self._period_ns = round(self.period_s * 1e9)
        geo = self.bench.geometry
        self.contact_z = geo.contact_flange_z_mm
        self.hover_z = self.contact_z + protocol.motion.hover_mm
        self.home = tuple(geo.home_pose)
        self._preflight()
        self.world: Any = None
        self.devices: dict[str, Any] = {}
        self.rec: Recorder | None = None
        self._ticker: SafetyTicker | None = None
        self._pump: Any = None
        self._pump_on = False
        self._abort_reason: str | None = None
        self._in_abort = False
        self._pause = threading.Event()
        self._phases: list[tuple[str, int | None, int]] = []
        self._pushes: list[PushResult] = []
        self._phase_name, self._trial = "start", None
        self._fz_log: list[float] = []
        self._timed_faults: list[tuple[int, Any]] = []
        self._phase_counts: dict[str, int] = {}
        self._last_report_ns = -(10**18)
        self._opened = False
        self._holding = False
        self.finishing = False
        self.servo_skipped = 0

    # ------------------------------------------------------------------ setup
    def _free_name(self) -> str:
        for n in range(1, 100000):
            stem = f"{self.protocol.name}_s{self.seed}_{n:03d}"
            if not (self.out_dir / f"{stem}.mcap").exists():
                return stem
        raise UserError(f"{self.out_dir}: no free session name left for {self.protocol.name}")

    def _preflight(self) -> None:
        """Check every target of the protocol against this bench before anything moves."""
        p, b = self.protocol, self.bench

        def fail(key: str, expected: str, got: Any) -> ProtocolError:
            return ProtocolError(p.source, key, expected, got)

        if p.pumping.enabled and p.pumping.max_bar > b.limits.max_pressure_bar:
            raise fail("pumping.amplitude_bar", f"offset + amplitude <= the bench's max_pressure_bar = "
                       f"{b.limits.max_pressure_bar:g} bar", p.pumping.amplitude_bar)  # fmt: skip
        for key in ("approach_speed_mm_s", "push_speed_mm_s", "release_speed_mm_s", "retract_speed_mm_s"):
            if getattr(p.motion, key) > b.max_speed_mm_s:
                raise fail(f"motion.{key}", f"at most the bench's max_speed_mm_s = {b.max_speed_mm_s:g}",
                           getattr(p.motion, key))  # fmt: skip
        if p.motion.acc_mm_s2 > b.max_acc_mm_s2:
            raise fail(
                "motion.acc_mm_s2",
                f"at most the bench's max_acc_mm_s2 = {b.max_acc_mm_s2:g}",
                p.motion.acc_mm_s2,
            )
        x0, x1, y0, y1 = b.geometry.contact_region_mm
        limits = b.motion_limits()
        for i, t in enumerate(p.trials):
            if t.force_n is not None and t.force_n >= 0.8 * b.limits.max_force_n:
                raise fail(f"trials[{i}].force_n", f"below 80 % of the bench's max_force_n = "
                           f"{b.limits.max_force_n:g} N", t.force_n)  # fmt: skip
            points = [("point_mm", t.point_mm)] + (
                [("shear", t.shear.end_point(t.point_mm))] if t.shear else []
            )
            deepest = self.contact_z - (
                t.depth_mm if t.depth_mm is not None else p.force_control.max_depth_mm
            )
            for key, (x, y) in points:
                if not (x0 <= x <= x1 and y0 <= y <= y1):
                    raise fail(f"trials[{i}].{key}", f"a contact point inside the bench's contact region "
                               f"x [{x0:g}, {x1:g}], y [{y0:g}, {y1:g}] mm", [round(x, 3), round(y, 3)])  # fmt: skip
                for z in (self.hover_z, deepest):
                    try:
                        limits.check_pose((x, y, z, *self.home[3:]), what="pose")
                    except SafetyError as exc:
                        raise fail(
                            f"trials[{i}].{key}", f"poses inside the bench workspace ({exc})", [x, y]
                        ) from None

    def open(self) -> SessionRunner:
        """Build and start the devices, the supervisor and the recorder."""
        try:
            self._open()
        except BaseException:
            self.close()
            raise
        self._opened = True
        return self

    def _open(self) -> None:
        b = self.bench
        render = self.camera and "camera" in b.devices and b.devices["camera"].is_sim
        if b.any_sim:
            from sim.world import SimWorld

            self.phantom_config = b.phantom_config(self.phantom_overrides)
            self.world = SimWorld(self.phantom_config, render=render)
        else:
            self.phantom_config = None
        self.clock = self.world.clock if self.sim else MONOTONIC
        self.devices = build_devices(self.bench, self.world, seed=self.seed, camera=self.camera)
        raw_arm, raw_reg = self.devices["arm"], self.devices["regulator"]
        self.supervisor = SafetySupervisor(
            arm=raw_arm, regulator=raw_reg, limits=b.limits, clock=self.clock, on_event=self._safety_event
        )
        self.arm = GuardedArm(raw_arm, self.supervisor)
        self.regulator = GuardedRegulator(raw_reg, self.supervisor)
        anchor = TimeAnchor(monotonic_ns=0, utc_ns=time.time_ns()) if self.sim else TimeAnchor.now()
        self.rec = Recorder(self.path, metadata=self._metadata(), anchor=anchor, block_when_full=self.sim)
        self.rec.open()
        self._attach_files()
        for dev in self.devices.values():
            self.rec.attach(dev)
        for role in ("ft", "arm", "regulator"):
            self.supervisor.watch(self.devices[role], role)
        failures: dict[str, BaseException] = {}
        for role, dev in self.devices.items():
            try:
                dev.connect()
                dev.configure()
            except Exception as exc:  # noqa: BLE001 - report every device at once
                failures[role] = exc
        if failures:
            raise NotConnectedError(failures)
        if self.world is not None and not self.sim:
            self.world.start_paced()  # before the twins schedule their tasks on the world's timeline
        for dev in self.devices.values():
            dev.start()
        self.t0_ns = self._next_ns = self.clock.now_ns()
        self.supervisor.arm_checks()
        self._timed_faults = [
            (self.t0_ns + round(f.at_s * 1e9), f) for f in self.faults if f.at_s is not None
        ]
        if self.sim:
            self.world.add_task("safety", b.control_rate_hz, self.supervisor.check)
        else:
            self._ticker = SafetyTicker(self.supervisor, self.period_s, self.clock)
            self._ticker.start()
        self.supervisor.stoppers.append(self._stop_pump)

    def _attach_files(self) -> None:
        """The protocol and bench files and the calibration bundle travel with the session."""
        assert self.rec is not None
        for name, text in (
            ("protocol.toml", self.protocol.source_text),
            ("bench.toml", self.bench.source_text),
        ):
            if text:
                self.rec.add_attachment(name, text.encode("utf-8"), "application/toml")
        bundle = self.bench.calibration
        if bundle is not None:
            files = [bundle] if bundle.is_file() else sorted(f for f in bundle.iterdir() if f.is_file())
            for f in files:
                self.rec.add_attachment(f"calibration/{f.name}", f.read_bytes())

    def _metadata(self) -> dict[str, dict[str, Any]]:
        p = self.protocol
        backend = "sim" if self.sim else ("mixed" if self.bench.any_sim else "real")
        params: dict[str, Any] = {"protocol": p.name, "seed": self.seed, "backend": backend, **p.parameters()}
        if self.phantom_config is not None:
            params.update({f"phantom.{k}": v for k, v in asdict(self.phantom_config).items() if k != "extra"})
        params.update({f"tag.{k}": v for k, v in self.tags.items()})
        if self.faults:
            params["faults"] = [f"{f.kind.value}@{f.phase or f.at_s}" for f in self.faults]
        self.backend = backend
        return {
            "protocol": {
                "name": p.name,
                "experiment": p.experiment.value,
                "summary": p.summary(),
                "source": p.source,
                "mapping": json.dumps(p.to_mapping(), sort_keys=True),
                "toml": p.source_text or "",
            },
            "parameters": params,
            "session": {
                "backend": backend,
                "seed": self.seed,
                "bench": json.dumps(self.bench.to_mapping(), default=str),
                "control_rate_hz": self.bench.control_rate_hz,
                "tags": json.dumps(self.tags, default=str),
            },
            "versions": _versions(),
        }

    # ------------------------------------------------------------------ control API (thread-safe)
    def request_abort(self, reason: str = "operator abort") -> None:
        """Ask the session to stop cleanly at the next control period (vent, lift, go home)."""
        self._abort_reason = self._abort_reason or reason

    def pause(self) -> None:
        """Hold at the next phase boundary (streams keep recording, safety keeps checking)."""
        self._pause.set()

    def resume(self) -> None:
        self._pause.clear()

    @property
    def abort_requested(self) -> bool:
        return self._abort_reason is not None

    @property
    def paused(self) -> bool:
        return self._pause.is_set()

    # ------------------------------------------------------------------ loop primitives
    def _now_s(self, now_ns: int | None = None) -> float:
        return ((self.clock.now_ns() if now_ns is None else now_ns) - self.t0_ns) / 1e9

    def _tick(self, *, raising: bool = True) -> int:
        """Wait one control period, then pump, faults, progress; raise on a trip or an abort request."""
        self._next_ns += self._period_ns
        self.clock.sleep_until_ns(self._next_ns)
        now = self.clock.now_ns()
        if now - self._next_ns > self._period_ns:  # fell behind (real time): do not try to catch up
            self._next_ns = now
        self.supervisor.heartbeat(now)
        if self._timed_faults:
            self._apply_due_faults(now)
            now = self.clock.now_ns()
        self._update_pump(now)
        wrench = self.supervisor.wrench()
        self._fz_log.append(wrench.force_n[2] if wrench is not None else 0.0)
        self._report(now)
        if raising:
            if self.supervisor.tripped is not None:
                raise _Tripped
            if self._abort_reason is not None and not self._in_abort:
                raise _Aborted
        return now

    def _fz(self) -> float:
        w = self.supervisor.wrench()
        return w.force_n[2] if w is not None else 0.0

    def _pose(self) -> tuple[float, ...]:
        s = self.supervisor.arm_state()
        return tuple(s.pose) if s is not None else self.home

    def _phase(self, name: str, trial: int | None = None) -> None:
        if self._pause.is_set() and not self._in_abort:
            self._event("pause", f"before {name}")
            self._holding = True
            self._report(self.clock.now_ns(), force=True)
            while self._pause.is_set():
                self._tick()
            self._holding = False
            self._event("resume", f"before {name}")
        now = self.clock.now_ns()
        self._phases.append((name, trial, now))
        self._phase_name, self._trial = name, trial
        self._event("phase", name, now)
        self._report(now, force=True)
        count = self._phase_counts.get(name, 0)
        self._phase_counts[name] = count + 1
        for fault in self.faults:
            if fault.phase == name and fault.occurrence == count:
                self._timed_faults.append((now + round(fault.after_s * 1e9), fault))

    def _event(
        self, kind: str, detail: str = "", t_ns: int | None = None, *, source: str = "session"
    ) -> None:
        if self.rec is not None:
            self.rec.event(
                kind, detail, source=source, t_host_ns=self.clock.now_ns() if t_ns is None else t_ns
            )

    def _safety_event(self, kind: str, detail: str, t_ns: int) -> None:
        self._event(kind, detail, t_ns, source="safety")

    def _report(self, now: int, *, force: bool = False) -> None:
        if self.progress_fn is None or (not force and now - self._last_report_ns < 100_000_000):
            return
        self._last_report_ns = now
        p = self.supervisor.pressure()
        self.progress_fn(
            Progress(
                phase=self._phase_name,
                trial=self._trial,
                n_trials=self.protocol.n_trials,
                t_s=self._now_s(now),
                total_s=self.protocol.estimated_duration_s(),
                fz_n=self._fz(),
                pressure_bar=p.pressure_bar if p is not None else 0.0,
                paused=self.paused,
                holding=self._holding,
            )
        )

    # ------------------------------------------------------------------ faults and pumping
    def _apply_due_faults(self, now: int) -> None:
        due = [f for t, f in self._timed_faults if now >= t]
        if not due:
            return
        from sim.faults import FaultKind, inject

        self._timed_faults = [(t, f) for t, f in self._timed_faults if now < t]
        for fault in due:
            if fault.kind is FaultKind.LOOP_STALL:
                self._event(
                    "fault_injected",
                    f"loop_stall: control loop silent for {fault.duration_s:g} s",
                    source="sim",
                )
                self.clock.sleep_until_ns(now + round(fault.duration_s * 1e9))
            else:
                d = self.devices
                detail = inject(fault, ft=d["ft"], arm=d["arm"], regulator=d["regulator"])
                self._event("fault_injected", f"{fault.kind.value}: {detail}", source="sim")

    def _start_pump(self) -> None:
        pumping = self.protocol.pumping
        if not pumping.enabled:
            return
        waveform = pumping.make_waveform()
        if self.sim:
            self._pump_wave, self._pump_t0_ns, self._pump_next_s = waveform, self.clock.now_ns(), 0.0
        else:
            from drivers.pump import Pump

            self._pump = Pump(self.regulator, waveform, self.clock)
            self._pump.start()
        self._pump_on = True
        self._event(
            "pump", f"start {pumping.waveform.value} {pumping.freq_hz:g} Hz {pumping.amplitude_bar:g} bar"
        )

    def _update_pump(self, now: int) -> None:
        if not self._pump_on or self._pump is not None:
            return
        t_s = (now - self._pump_t0_ns) / 1e9
        changes = self._pump_wave.changes(self._pump_next_s, t_s + 1e-9)
        self._pump_next_s = t_s + 1e-9
        if changes:
            try:
                self.regulator.set_pressure(changes[-1].pressure_bar)
            except SafetyError:
                self._pump_on = False

    def _stop_pump(self) -> None:
        if self._pump_on:
            self._pump_on = False
            if self._pump is not None:
                self._pump.stop()
                self._pump = None

    # ------------------------------------------------------------------ motion
    def _wait_for(
        self, target: tuple[float, ...], timeout_s: float, what: str, *, raising: bool = True
    ) -> None:
        t_end = self.clock.now_ns() + round(timeout_s * 1e9)
        while True:
            now = self._tick(raising=raising)
            s = self.supervisor.arm_state()
            if s is not None and not s.moving and math.dist(s.pose[:3], target[:3]) < 0.5:
                return
            if now > t_end:
                raise DeviceTimeoutError(
                    f"{self.arm}: {what} did not reach {tuple(round(v, 1) for v in target)} "
                    f"within {timeout_s:.1f} s"
                )

    def _move(self, target: tuple[float, ...], speed: float, what: str, *, raising: bool = True) -> None:
        """A straight move at ``speed``, supervised every control period until the arm is there."""
        start = self._pose()
        acc = self.protocol.motion.acc_mm_s2
        self.arm.move_linear(target, speed_mm_s=speed, acc_mm_s2=acc)
        self._cmd = tuple(target)
        duration = math.dist(start[:3], target[:3]) / speed + speed / acc
        self._wait_for(target, 1.5 * duration + 1.0, what, raising=raising)

    def _servo(self, pose: tuple[float, ...]) -> None:
        """Send one control set-point: streamed when the arm can, else a short move once the last one is done.

        Without ``servo_pose`` (a controller that refuses moves while moving, like the Elfin's
        WayPoint), a period whose arm state still shows motion sends nothing, and a refused step is
        skipped: the loop simply sends the accumulated set-point a period later.
        """
        if self.arm.can_servo:
            self.arm.servo_pose(pose, period_s=self.period_s)
            self._cmd = tuple(pose)
            return
        state = self.supervisor.arm_state()
        if state is not None and state.moving:
            return
        step = math.dist(self._cmd[:3], pose[:3]) / self.period_s
        try:
            self.arm.move_linear(pose, speed_mm_s=min(self.bench.max_speed_mm_s, max(0.5, 1.5 * step)),
                                 acc_mm_s2=self.bench.max_acc_mm_s2)  # fmt: skip
        except SafetyTripError:
            raise
        except DriverError:
            self.servo_skipped += 1
            return
        self._cmd = tuple(pose)

    def _hold(self, seconds: float) -> None:
        t_end = self.clock.now_ns() + round(seconds * 1e9)
        while self.clock.now_ns() + self._period_ns // 2 < t_end:
            self._tick()

    def _force_loop(
        self,
        target_n: float,
        *,
        duration_s: float | None = None,
        path: Callable[[float], tuple[float, float]] | None = None,
    ) -> bool:
        """PI admittance on Fz at the control rate; until settled (``duration_s`` None) or for ``duration_s``.

        Returns whether the force settled within tolerance (always True for timed runs).
        """
        fc, v_max = self.protocol.force_control, self.protocol.motion.push_speed_mm_s
        x, y, z, *rot = self._cmd
        floor = self.contact_z - fc.max_depth_mm
        integral, settled_since, t0 = 0.0, None, self.clock.now_ns()
        while True:
            now = self._tick()
            t = (now - t0) / 1e9
            fz = self._fz()
            error = target_n - fz
            u = fc.kp_mm_s_per_n * error + fc.ki_mm_s2_per_n * integral
            if fz > fc.contact_n and abs(u) < v_max:
                integral += error * self.period_s
            v = max(-v_max, min(v_max, u))
            z = min(self.hover_z, max(floor, z - v * self.period_s))
            if path is not None:
                x, y = path(t + self.period_s)
            self._servo((x, y, z, *rot))
            if duration_s is not None:
                if t + self.period_s / 2 >= duration_s:
                    return True
                continue
            if abs(error) <= fc.tolerance * target_n:
                settled_since = now if settled_since is None else settled_since
                if (now - settled_since) / 1e9 >= fc.settle_s:
                    return True
            else:
                settled_since = None
            if t >= fc.timeout_s:
                self._event("push_timeout", f"Fz {fz:.2f} N, target {target_n:g} N after {t:.1f} s")
                return False

    # ------------------------------------------------------------------ the session
    def _run_trial(self, index: int, trial: Trial) -> None:
        p, m = self.protocol, self.protocol.motion
        x, y = trial.point_mm
        rot = self.home[3:]
        self._event(
            "trial", json.dumps({"index": index, "mode": trial.push_mode.value, **trial.to_mapping()})
        )
        self._phase("approach", index)
        self._move((x, y, self.hover_z, *rot), m.approach_speed_mm_s, "approach")
        self._phase("push", index)
        t_push = self.clock.now_ns()
        if trial.push_mode is PushMode.FORCE:
            settled = self._force_loop(float(trial.force_n))
        else:
            target = (x, y, self.contact_z - float(trial.depth_mm), *rot)
            self._move(target, m.push_speed_mm_s, "push")
            settled = True
        n_tail = max(1, round(0.1 / self.period_s))
        push_force = sum(self._fz_log[-n_tail:]) / len(self._fz_log[-n_tail:])
        push_s = (self.clock.now_ns() - t_push) / 1e9
        depth = self.contact_z - self._pose()[2]
        self._phase("lock", index)
        n0 = len(self._fz_log)
        if trial.hold.value == "force":
            self._force_loop(float(trial.force_n), duration_s=trial.lock_s)
        else:
            self._hold(trial.lock_s)
        lock_fz = self._fz_log[n0:]
        self._pushes.append(
            PushResult(
                trial=index,
                mode=trial.push_mode,
                target=trial.target,
                force_n=push_force,
                depth_mm=depth,
                settled=settled,
                duration_s=push_s,
                lock_force_n=sum(lock_fz) / len(lock_fz) if lock_fz else None,
            )
        )
        self._event("push_result", json.dumps(asdict(self._pushes[-1]) | {"mode": trial.push_mode.value}))
        if trial.shear is not None:
            self._phase("shear", index)
            strokes = [(trial.point_mm, trial.shear.end_point(trial.point_mm))]
            if trial.shear.return_stroke:
                strokes.append((strokes[0][1], strokes[0][0]))
            for a, b in strokes:
                self._stroke(trial, a, b)
        self._phase("release", index)
        cx, cy = self._cmd[:2]
        self._move((cx, cy, self.hover_z, *rot), m.release_speed_mm_s, "release")
        self._phase("retract", index)
        self._move(self.home, m.retract_speed_mm_s, "retract")
        self._phase("rest", index)
        self._hold(p.rest_s)

    def _stroke(self, trial: Trial, a: tuple[float, float], b: tuple[float, float]) -> None:
        from sim.trajectory import TrapezoidalMove

        s = trial.shear
        assert s is not None
        if trial.push_mode is PushMode.DEPTH:
            self._move((b[0], b[1], self._cmd[2], *self._cmd[3:]), s.speed_mm_s, "shear stroke")
            return
        move = TrapezoidalMove(
            start=(*a, 0, 0, 0, 0),
            end=(*b, 0, 0, 0, 0),
            speed=s.speed_mm_s,
            acc=self.protocol.motion.acc_mm_s2,
            t0_s=0.0,
        )
        self._force_loop(float(trial.force_n), duration_s=move.duration_s, path=lambda t: move.pose_at(t)[:2])

    def _execute(self) -> None:
        p = self.protocol
        if math.dist(self._pose()[:3], self.home[:3]) > 1.0:
            self._phase("retract")
            self._move(self.home, p.motion.retract_speed_mm_s, "move home")
        self._cmd = self.home
        self.devices["ft"].tare()
        self._start_pump()
        self._phase("rest")
        self._hold(p.lead_in_s)
        for index, _rep, trial in p.iter_trials():
            self._run_trial(index, trial)

    def _abort_retract(self) -> None:
        self._in_abort = True
        self._event("abort", self._abort_reason or "interrupted")
        self.arm.stop_motion()
        self._stop_pump()
        self.regulator.vent()
        if self.supervisor.tripped is not None:
            return
        x, y, z, *_ = self._pose()
        self._cmd = self._pose()
        m = self.protocol.motion
        if z < self.hover_z - 0.5:
            self._phase("release", self._trial)
            self._move((x, y, self.hover_z, *self.home[3:]), m.release_speed_mm_s, "abort release")
        self._phase("retract", self._trial)
        self._move(self.home, m.retract_speed_mm_s, "abort retract")

    def run(self) -> SessionResult:
        """Execute the protocol; returns once the session is over (the devices stay open until close())."""
        if not self._opened:
            self.open()
        wall0 = time.perf_counter()
        status, error = "completed", None
        try:
            try:
                self._execute()
            except (_Aborted, KeyboardInterrupt):
                self._abort_reason = self._abort_reason or "keyboard interrupt"
                status = "aborted"
                self._abort_retract()
        except KeyboardInterrupt:
            status = "aborted"
            self._emergency("second interrupt: stopped where it was")
        except _Tripped:
            status = "tripped"
        except Exception as exc:  # noqa: BLE001 - stop, vent, record, then re-raise below
            status, error = "error", exc
            self._emergency(f"{type(exc).__name__}: {exc}")
        if self.supervisor.tripped is not None:
            status = "tripped"
        result = self._finish(status, time.perf_counter() - wall0)
        if error is not None:
            raise error
        return result

    def _emergency(self, detail: str) -> None:
        self._event("error" if not detail.startswith("second") else "abort", detail)
        for action in (self.arm.stop_motion, self._stop_pump, self.regulator.vent):
            with contextlib.suppress(Exception):
                action()

    def _finish(self, status: str, wall_s: float) -> SessionResult:
        self.finishing = True
        self._stop_pump()
        with contextlib.suppress(Exception):
            self.regulator.vent()
        t_vent = self.clock.now_ns()
        with contextlib.suppress(Exception):  # let the vent show in the recorded pressure
            while self.clock.now_ns() - t_vent < 1_000_000_000:
                self._tick(raising=False)
                p = self.supervisor.pressure()
                if self.clock.now_ns() - t_vent >= 200_000_000 and (p is None or p.pressure_bar < 0.005):
                    break
        end = self.clock.now_ns()
        trip = self.supervisor.tripped
        self._event("session_end", status if trip is None else f"{status}: {trip}", end)
        phases = tuple(
            PhaseRecord(
                name=n,
                trial=tr,
                t_start_s=(t - self.t0_ns) / 1e9,
                t_end_s=((self._phases[i + 1][2] if i + 1 < len(self._phases) else end) - self.t0_ns) / 1e9,
            )
            for i, (n, tr, t) in enumerate(self._phases)
        )
        assert self.rec is not None
        self.rec.add_metadata("session_result", {
            "status": status, "trip": str(trip) if trip else "", "session_s": (end - self.t0_ns) / 1e9,
            "phases": json.dumps([asdict(ph) for ph in phases]),
            "pushes": json.dumps([asdict(pu) | {"mode": pu.mode.value} for pu in self._pushes]),
        })  # fmt: skip
        self.result = SessionResult(
            path=self.path,
            protocol=self.protocol.name,
            status=status,
            trip=trip,
            phases=phases,
            pushes=tuple(self._pushes),
            backend=self.backend,
            seed=self.seed,
            session_s=(end - self.t0_ns) / 1e9,
            wall_s=wall_s,
            counts={},
            dropped={},
        )
        return self.result

    def close(self) -> None:
        """Stop the streams, close the devices and the file (safe to call more than once)."""
        if self._ticker is not None:
            self._ticker.stop()
            self._ticker = None
        if self.world is not None:
            self.world.remove_task("safety")
        for dev in self.devices.values():
            with contextlib.suppress(Exception):
                dev.stop()
        for dev in self.devices.values():
            with contextlib.suppress(Exception):
                dev.close()
        self.devices = {}
        if self.rec is not None:
            rec, self.rec = self.rec, None
            rec.close()
            if hasattr(self, "result"):
                self.result = replace(self.result, counts=dict(rec.counts), dropped=dict(rec.dropped))
        if self.world is not None:
            self.world.close()
            self.world = None

    def __enter__(self) -> SessionRunner:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_protocol(
    protocol: Protocol | str | Path,
    bench_config: BenchConfig | str | Path | None,
    out_dir: str | Path,
    *,
    sim: bool = True,
    seed: int = 0,
    phantom_overrides: Mapping[str, Any] | None = None,
    camera: bool = True,
    faults: Sequence[Any] = (),
    progress: Callable[[Progress], None] | None = None,
    tags: Mapping[str, Any] | None = None,
    name: str | None = None,
    handle_signals: bool = False,
) -> SessionResult:
    """Run one session and close it; the Python entry point for scripts and dataset generators.

    ``protocol`` and ``bench_config`` may be objects, shipped names / paths, or None for the default
    bench. With ``handle_signals`` (main thread only) the first Ctrl-C aborts cleanly, a second one
    stops at once, and Ctrl-Z (SIGTSTP) toggles pause instead of suspending the process.
    """
    proto = protocol if isinstance(protocol, Protocol) else load_protocol(protocol)
    bench = bench_config if isinstance(bench_config, BenchConfig) else load_bench_config(bench_config)
    runner = SessionRunner(
        proto,
        bench,
        out_dir,
        sim=sim,
        seed=seed,
        phantom_overrides=phantom_overrides,
        camera=camera,
        faults=faults,
        progress=progress,
        tags=tags,
        name=name,
    )
    previous: dict[int, Any] = {}
    if handle_signals and threading.current_thread() is threading.main_thread():

        def on_sigint(_sig: int, _frame: Any) -> None:
            if runner.finishing:
                return  # already venting and closing: let it finish
            if runner.abort_requested:
                raise KeyboardInterrupt
            runner.request_abort("keyboard interrupt (Ctrl-C)")

        def on_sigtstp(_sig: int, _frame: Any) -> None:
            runner.resume() if runner.paused else runner.pause()

        previous[signal.SIGINT] = signal.signal(signal.SIGINT, on_sigint)
        if hasattr(signal, "SIGTSTP"):
            previous[signal.SIGTSTP] = signal.signal(signal.SIGTSTP, on_sigtstp)
    try:
        with runner:
            runner.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return runner.result
