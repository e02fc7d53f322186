"""The walking-skeleton session on the in-process sim: 2 Hz square-wave pumping plus one poke.

rest → approach → push (to a depth) → lock (hold) → release → rest, all on sim time, recorded to one
MCAP file. Deterministic for a given config: the world free-runs and the recorder never drops.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from rig.errors import UserError
from rig.record.frames import static_transforms, world_camera_pose, write_static_transforms
from rig.record.live_tee import LiveSink
from rig.record.recorder import Recorder, TimeAnchor
from rig.session.metadata import package_versions
from sim.phantom import HOME_POSE, SLAB_TOP_M, TOOL_LENGTH_M, PhantomConfig
from sim.timing import TimingModel
from sim.twins import SimArm, SimCamera, SimForceTorque, SimRegulator
from sim.world import SimWorld


@dataclass(frozen=True, kw_only=True)
class PokeSessionConfig:
    """What the skeleton session does.

    :param seconds: total length of the session.
    :param depth_mm: indentation below the rest surface at the end of the push.
    :param rest_s: rest before the approach starts.
    :param lock_s: how long the push is held.
    :param push_speed_mm_s: speed of the push and release.
    :param pump_freq_hz, pump_amplitude_bar: the square wave (50 % duty, 0 offset).
    :param fps: camera rate.
    :param ft_rate_hz, arm_rate_hz, pressure_rate_hz: stream rates.
    :param phantom: phantom parameters (size of the images, material, texture).
    :param seed: noise seed of the F/T twin.
    :param camera_depth: the camera also records depth aligned to colour (``/camera/depth``, an L515's).
    :param timing: device name → timing model (clock offset, drift, latency, jitter, drops, reset)
        for timing-realistic twins; the models' constant latencies are handed to the recorder as known.
    """

    seconds: float = 10.0
    depth_mm: float = 4.0
    rest_s: float = 2.0
    lock_s: float = 2.0
    push_speed_mm_s: float = 5.0
    approach_speed_mm_s: float = 20.0
    pump_freq_hz: float = 2.0
    pump_amplitude_bar: float = 0.15
    pump: bool = True
    fps: float = 30.0
    ft_rate_hz: float = 300.0
    arm_rate_hz: float = 100.0
    pressure_rate_hz: float = 50.0
    poke: bool = True
    seed: int = 0
    camera_depth: bool = True
    phantom: PhantomConfig = field(default_factory=PhantomConfig)
    timing: dict[str, TimingModel] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.seconds <= 0:
            raise UserError(f"seconds must be > 0, got {self.seconds}")
        if not 0 <= self.depth_mm <= 10:
            raise UserError(f"depth_mm must be within [0, 10] mm, got {self.depth_mm}")
        if self.pump_amplitude_bar < 0 or self.pump_amplitude_bar > 0.5:
            raise UserError(f"pump_amplitude_bar must be within [0, 0.5] bar, got {self.pump_amplitude_bar}")


@dataclass(frozen=True)
class SessionSummary:
    """What a finished session wrote."""

    path: Path
    sim_seconds: float
    wall_seconds: float
    counts: dict[str, int]
    dropped: dict[str, int]
    phases: list[tuple[float, str]]
    truth: dict[str, list[tuple[int, int]]]
    anchor: TimeAnchor


def _contact_flange_z_mm() -> float:
    return (SLAB_TOP_M + TOOL_LENGTH_M) * 1000.0


def run_poke_session(out: str | Path, config: PokeSessionConfig | None = None, *,
                     progress: Callable[[float, float, str], None] | None = None,
                     live: LiveSink | None = None) -> SessionSummary:
    """Run the skeleton session in sim and record it to ``out`` (an .mcap path); ``live`` watches it."""
    cfg = config or PokeSessionConfig()
    wall0 = time.perf_counter()
    world = SimWorld(cfg.phantom, render=True)
    timing = cfg.timing
    camera = SimCamera(world, fps=cfg.fps, timing=timing.get("camera"), depth=cfg.camera_depth)
    ft = SimForceTorque(world, rate_hz=cfg.ft_rate_hz, seed=cfg.seed, timing=timing.get("ft"))
    arm = SimArm(world, rate_hz=cfg.arm_rate_hz, timing=timing.get("arm"))
    regulator = SimRegulator(world, rate_hz=cfg.pressure_rate_hz, timing=timing.get("regulator"))
    devices = [camera, ft, arm, regulator]
    metadata = {
        "session": {"kind": "poke", "backend": "sim", "config": asdict(cfg)},
        "versions": package_versions(),
    }
    anchor = TimeAnchor(monotonic_ns=0, utc_ns=time.time_ns())
    phases: list[tuple[float, str]] = []
    rec = Recorder(out, metadata=metadata, anchor=anchor, block_when_full=True, live=live,
                   clock_latency_ns={name: model.latency_ns for name, model in timing.items()})
    rec.open()
    try:
        frames = static_transforms(tool_length_m=TOOL_LENGTH_M, t_base_cam=world_camera_pose(world))
        write_static_transforms(rec, frames, t_host_ns=world.now_ns())
        for device in devices:
            rec.attach(device)
            device.connect()
            device.configure()
        ft.tare()  # tool in free air: removes its weight
        for device in devices:
            device.start()

        def phase(name: str) -> None:
            phases.append((world.time_s, name))
            rec.event("phase", name, t_host_ns=world.now_ns())
            if progress:
                progress(world.time_s, cfg.seconds, name)

        if cfg.pump and cfg.pump_amplitude_bar > 0:
            state = {"high": False}

            def pump_edge(_t_ns: int) -> None:
                state["high"] = not state["high"]
                regulator.set_pressure(cfg.pump_amplitude_bar if state["high"] else 0.0)

            world.add_task("pump", 2.0 * cfg.pump_freq_hz, pump_edge)
        end_ns = round(cfg.seconds * 1e9)
        phase("rest")
        world.run_until_ns(min(end_ns, round(cfg.rest_s * 1e9)))
        if cfg.poke and world.now_ns() < end_ns:
            above = _contact_flange_z_mm() + 1.0
            x, y, _, rx, ry, rz = HOME_POSE
            phase("approach")
            arm.move_linear((x, y, above, rx, ry, rz), speed_mm_s=cfg.approach_speed_mm_s)
            _run_while_moving(world, end_ns)
            phase("push")
            arm.move_linear((x, y, _contact_flange_z_mm() - cfg.depth_mm, rx, ry, rz), speed_mm_s=cfg.push_speed_mm_s)
            _run_while_moving(world, end_ns)
            phase("lock")
            world.run_until_ns(min(end_ns, world.now_ns() + round(cfg.lock_s * 1e9)))
            phase("release")
            arm.move_linear(HOME_POSE, speed_mm_s=cfg.push_speed_mm_s * 2)
            _run_while_moving(world, end_ns)
            phase("rest")
        world.run_until_ns(end_ns)
        if progress:
            progress(world.time_s, cfg.seconds, "done")
    finally:
        world.remove_task("pump")
        try:
            regulator.vent()
        except Exception:  # noqa: BLE001 - venting must not hide the original error
            pass
        for device in devices:
            device.close()
        rec.close()
        world.close()
    return SessionSummary(path=Path(out), sim_seconds=world.time_s, wall_seconds=time.perf_counter() - wall0,
                          counts=dict(rec.counts), dropped=dict(rec.dropped), phases=phases,
                          truth={d.name: list(d.stamper.truth) for d in devices if d.stamper is not None},
                          anchor=anchor)


def _run_while_moving(world: SimWorld, end_ns: int) -> None:
    while world.moving() and world.now_ns() < end_ns:
        world.step()
