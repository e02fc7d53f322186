"""Run a protocol on the bench: sim twins (free-running, deterministic) or real drivers (monotonic time).

One MCAP per session: protocol and parameters in the metadata, phase boundaries as ``phase`` events,
the safety supervisor checking every control period, pumping for the whole session when enabled.
Abort (Ctrl-C, :meth:`SessionRunner.request_abort`) vents, lifts the tool to the hover height and
goes home; a safety trip stops everything where it is and stays latched.

The runner owns the devices, the file and the control period; the moves and the force loop are in
:mod:`rig.protocol.motion`, pumping in :mod:`rig.protocol.pumping`, the file's metadata in
:mod:`rig.session.metadata`, what a session reports in :mod:`rig.protocol.results`, the
script and CLI entry point (signals) in :mod:`rig.protocol.run` and the protocol-against-bench check in :mod:`rig.protocol.preflight`.
"""

from __future__ import annotations

import contextlib
import json
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from drivers.base import NotConnectedError
from drivers.clock import MONOTONIC
from drivers.heap import freeze_startup_heap
from rig.bench_config import BenchConfig, build_devices
from rig.errors import UserError
from rig.outputs import out_dir as out_dir_checked
from rig.protocol.fault_schedule import FaultSchedule
from rig.protocol.motion import FzLog, SessionMotion
from rig.protocol.preflight import check_protocol_fits
from rig.protocol.pumping import SessionPump
from rig.protocol.results import Progress, SessionResult, phase_records
from rig.protocol.safety import GuardedArm, GuardedRegulator, SafetySupervisor, SafetyTicker, tare_paused
from rig.protocol.spec import Protocol
from rig.record.frames import bench_static_transforms, write_static_transforms
from rig.record.recorder import Recorder, TimeAnchor
from rig.session.metadata import attach_session_files, package_versions, session_metadata

__all__ = ["SessionRunner"]


class _Aborted(Exception):
    pass


class _Tripped(Exception):
    pass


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
    :param live: a live view (:class:`rig.live.LiveServer`) the recorder feeds as it writes.
    :param anchor_utc_ns: sim only: the UTC time (ns) of simulated time 0 (default: now). A dataset
        passes a fixed epoch so that a session's bytes depend only on its protocol and seed.
    """

    def __init__(self, protocol: Protocol, bench: BenchConfig, out_dir: str | Path, *, sim: bool = True,
                 seed: int = 0, phantom_overrides: Mapping[str, Any] | None = None, camera: bool = True,
                 faults: Sequence[Any] = (), progress: Callable[[Progress], None] | None = None,
                 tags: Mapping[str, Any] | None = None, name: str | None = None, live: Any = None,
                 anchor_utc_ns: int | None = None):  # fmt: skip
        self.protocol = protocol
        self.live = live
        self.anchor_utc_ns = anchor_utc_ns
        self.bench = bench.simulated() if sim else bench
        self.sim = self.bench.all_sim
        self.seed, self.camera, self.faults = int(seed), camera, list(faults)
        self.phantom_overrides = dict(phantom_overrides or {})
        self.progress_fn, self.tags = progress, dict(tags or {})
        self.out_dir = Path(out_dir)
        out_dir_checked(str(self.out_dir))  # created with its parents if missing
        if self.faults and not self.sim:
            raise UserError("faults can only be injected when every role is simulated (--sim)")
        self.path = self.out_dir / f"{name or self._free_name()}.mcap"
        self.period_s = 1.0 / self.bench.control_rate_hz
        self._period_ns = round(self.period_s * 1e9)
        geo = self.bench.geometry
        self.contact_z = geo.contact_flange_z_mm
        self.hover_z = self.contact_z + protocol.motion.hover_mm
        self.home = tuple(geo.home_pose)
        check_protocol_fits(
            protocol, self.bench, contact_z=self.contact_z, hover_z=self.hover_z, home=self.home
        )
        self.world: Any = None
        self.devices: dict[str, Any] = {}
        self.rec: Recorder | None = None
        self._ticker: SafetyTicker | None = None
        self._abort_reason: str | None = None
        self._in_abort = False
        self._pause = threading.Event()
        self._phases: list[tuple[str, int | None, int]] = []
        self._phase_name, self._trial = "start", None
        longest_lock_s = max((t.lock_s for t in protocol.trials), default=0.0)
        self._fz_log = FzLog(maxlen=math.ceil((longest_lock_s + 1.0) / self.period_s))
        self._faults = FaultSchedule(self.faults)
        self._last_report_ns = -(10**18)
        self._opened = False
        self._holding = False
        self.finishing = False

    # ------------------------------------------------------------------ setup
    def _free_name(self) -> str:
        for n in range(1, 100000):
            stem = f"{self.protocol.name}_s{self.seed}_{n:03d}"
            if not (self.out_dir / f"{stem}.mcap").exists():
                return stem
        raise UserError(f"{self.out_dir}: no free session name left for {self.protocol.name}")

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
        self.pump = SessionPump(
            self.protocol.pumping, self.regulator, self.clock, stepped=self.sim, event=self._event
        )
        self.motion = SessionMotion(
            self.protocol,
            b,
            arm=self.arm,
            supervisor=self.supervisor,
            clock=self.clock,
            period_s=self.period_s,
            contact_z=self.contact_z,
            hover_z=self.hover_z,
            home=self.home,
            tick=self._tick,
            phase=self._phase,
            event=self._event,
            fz_log=self._fz_log,
        )
        utc0 = time.time_ns() if self.anchor_utc_ns is None else self.anchor_utc_ns
        anchor = TimeAnchor(monotonic_ns=0, utc_ns=utc0) if self.sim else TimeAnchor.now()
        self.backend = "sim" if self.sim else ("mixed" if b.any_sim else "real")
        metadata = session_metadata(
            self.protocol,
            b,
            backend=self.backend,
            seed=self.seed,
            phantom_config=self.phantom_config,
            tags=self.tags,
            faults=self.faults,
            versions=package_versions(),
        )
        self.rec = Recorder(
            self.path, metadata=metadata, anchor=anchor, block_when_full=self.sim, live=self.live
        )
        self.rec.open()
        attach_session_files(self.rec, self.protocol, b)
        write_static_transforms(
            self.rec, bench_static_transforms(b, self.world), t_host_ns=self.clock.now_ns()
        )
        for dev in self.devices.values():
            self.rec.attach(dev)
        for role in ("ft", "arm", "regulator"):
            self.supervisor.watch(self.devices[role], role)
        if not self.sim:  # real time from here: later full collections walk only the session's objects
            freeze_startup_heap()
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
        self._faults.start(self.t0_ns)
        if self.sim:
            self.world.add_task("safety", b.control_rate_hz, self.supervisor.check)
        else:
            self._ticker = SafetyTicker(self.supervisor, self.period_s, self.clock)
            self._ticker.start()
        self.supervisor.stoppers.append(self.pump.stop)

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

    @property
    def servo_skipped(self) -> int:
        """Set-points the arm refused or lost (skipped; the next period sends the next one)."""
        motion: SessionMotion | None = getattr(self, "motion", None)  # built with the devices in open()
        return motion.servo_skipped if motion is not None else 0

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
        if self._faults.pending:
            self._faults.apply_due(
                now, devices=self.devices, sleep_until_ns=self.clock.sleep_until_ns, event=self._event
            )
            now = self.clock.now_ns()
        self.pump.update(now)
        wrench = self.supervisor.wrench()
        self._fz_log.append(wrench.force_n[2] if wrench is not None else 0.0)
        self._report(now)
        if raising:
            if self.supervisor.tripped is not None:
                raise _Tripped
            if self._abort_reason is not None and not self._in_abort:
                raise _Aborted
        return now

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
        self._faults.phase_started(name, now)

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
                fz_n=self.motion.fz(),
                pressure_bar=p.pressure_bar if p is not None else 0.0,
                paused=self.paused,
                holding=self._holding,
            )
        )

    # ------------------------------------------------------------------ the session
    def _execute(self) -> None:
        p, motion = self.protocol, self.motion
        motion.go_home()
        tare_paused(self.devices["ft"], self.supervisor)
        self.pump.start()
        self._phase("rest")
        motion.hold(p.lead_in_s)
        for index, _rep, trial in p.iter_trials():
            motion.run_trial(index, trial)

    def _abort_retract(self) -> None:
        self._in_abort = True
        self._event("abort", self._abort_reason or "interrupted")
        self.arm.stop_motion()
        self.pump.stop()
        self.regulator.vent()
        if self.supervisor.tripped is not None:
            return
        self.motion.retract_after_abort(self._trial)

    def run(self) -> SessionResult:
        """Execute the protocol; returns once the session is over (the devices stay open until close()).

        A bare Ctrl-C (no handler asked for an abort: a script, a dataset) aborts safely, finishes the
        file (:attr:`result`), then raises ``KeyboardInterrupt`` again, so the caller stops too.
        """
        if not self._opened:
            self.open()
        wall0 = time.perf_counter()
        status, error, interrupted = "completed", None, False
        try:
            try:
                self._execute()
            except (_Aborted, KeyboardInterrupt) as exc:
                interrupted = isinstance(exc, KeyboardInterrupt) and self._abort_reason is None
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
        if interrupted:
            raise KeyboardInterrupt
        return result

    def _emergency(self, detail: str) -> None:
        self._event("error" if not detail.startswith("second") else "abort", detail)
        for action in (self.arm.stop_motion, self.pump.stop, self.regulator.vent):
            with contextlib.suppress(Exception):
                action()

    def _finish(self, status: str, wall_s: float) -> SessionResult:
        self.finishing = True
        self.pump.stop()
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
        phases = phase_records(self._phases, self.t0_ns, end)
        assert self.rec is not None
        pushes = tuple(self.motion.pushes)
        self.rec.add_metadata("session_result", {
            "status": status, "trip": str(trip) if trip else "", "session_s": (end - self.t0_ns) / 1e9,
            "phases": json.dumps([asdict(ph) for ph in phases]),
            "pushes": json.dumps([asdict(pu) | {"mode": pu.mode.value} for pu in pushes]),
            # a paced phantom too slow for this host jumps its time to the clock (sim.world.MAX_PACED_LAG_S)
            "sim_time_skipped_s": f"{(self.world.skipped_ns if self.world is not None else 0) / 1e9:.3f}",
        })  # fmt: skip
        self.result = SessionResult(
            path=self.path,
            protocol=self.protocol.name,
            status=status,
            trip=trip,
            phases=phases,
            pushes=pushes,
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
