"""In-process sim twins of the four bench devices, all backed by one :class:`~sim.world.SimWorld`.

They implement the same role interfaces as the real drivers (``drivers.base``), so a session runs
unchanged on either. Samples are emitted from the world's step loop at the twin's rate.
"""

from __future__ import annotations

import math

import numpy as np

from drivers.base import (
    Arm,
    ArmStateSample,
    Camera,
    CommandRecord,
    DeviceEvent,
    DeviceStatus,
    ForceTorqueSensor,
    ImageSample,
    PressureRegulator,
    PressureSample,
    SafetyError,
    WrenchSample,
)
from drivers.elfin.kinematics import UnreachableError
from drivers.elfin.reach import READY_DEG, SIM_MOUNT, ArmMount
from drivers.limits import MotionLimits
from sim.camera_realism import CameraDegrader, CameraRealism
from sim.depth import DEPTH_PRESETS, DEPTH_SCALE_M, DepthDegrader, DepthRealism
from sim.highlights import WetHighlights
from sim.timing import TimingModel, TimingStamper
from sim.world import SimWorld

FSM_STANDBY = 33
FSM_MOVING = 25
FSM_ESTOP = 5


class _Twin:
    """Shared connect/close and time stamping for twins.

    Without a timing model the device clock is sim time and samples arrive at once; with one
    (``timing=TimingModel(...)``), stamps get offset, drift, latency, jitter, drops and resets.
    """

    world: SimWorld
    stamper: TimingStamper | None = None

    def _set_timing(self, timing: TimingModel | None) -> None:
        self.stamper = TimingStamper(timing) if timing is not None else None

    def _stamps(self, t_ns: int, seq: int) -> tuple[int, int] | None:
        """(t_device_ns, t_host_ns) for a sample captured now, or None if the model drops it."""
        if self.stamper is None:
            return t_ns - self.world.t0_ns, t_ns
        return self.stamper.stamp(t_ns, seq)

    def connect(self) -> None:  # type: ignore[misc]
        self.status = DeviceStatus.CONNECTED  # type: ignore[attr-defined]

    def close(self) -> None:  # type: ignore[misc]
        self.stop()  # type: ignore[attr-defined]
        self.world.remove_task(self.name)  # type: ignore[attr-defined]
        self.status = DeviceStatus.CLOSED  # type: ignore[attr-defined]


class SimCamera(_Twin, Camera):
    """Renders the phantom camera at sim times k/fps.

    :param world: the shared world.
    :param fps: frame rate.
    :param depth: also render depth aligned to colour (``meta["depth"]``, uint16 mm, 0: no return), an
        L515's; its noise and holes follow ``depth_realism`` (default: the counterpart of ``realism``).
    """

    def __init__(self, world: SimWorld, *, name: str = "camera", fps: float = 30.0,
                 timing: TimingModel | None = None, realism: CameraRealism | None = None, seed: int = 0,
                 depth: bool = False, depth_realism: DepthRealism | None = None):
        super().__init__(name)
        self.world = world
        self._set_timing(timing)
        self.fps = fps
        cfg = world.phantom.config
        self.width, self.height = cfg.width, cfg.height
        self.intrinsics = world.phantom.camera_matrix()
        self.realism = realism or CameraRealism()
        self._degrader = CameraDegrader(self.realism, self.intrinsics, (cfg.height, cfg.width), seed=seed)
        self.dist_coeffs = self._degrader.dist_coeffs()
        self._glints = WetHighlights(world.phantom, seed=seed, strength=self.realism.highlights) if self.realism.highlights else None
        self._exposure_start: np.ndarray | None = None
        self._seq = 0
        self.depth = depth
        if depth_realism is None:
            depth_realism = DEPTH_PRESETS["clean" if self.realism.is_clean else "realistic"]
        self._depth = DepthDegrader(depth_realism, seed=seed, warp=self._degrader.warp) if depth else None

    def start(self) -> None:
        super().start()
        self.world.add_task(self.name, self.fps, self._capture)
        if self.realism.exposure_s > 0:  # render the start of each exposure too: the frame averages both
            self.world.add_task(f"{self.name}.exposure", self.fps, self._open_shutter,
                                offset_s=-min(self.realism.exposure_s, 0.9 / self.fps))  # fmt: skip

    def stop(self) -> None:
        if self.status is DeviceStatus.RUNNING:
            self.world.remove_task(self.name)
            self.world.remove_task(f"{self.name}.exposure")
        super().stop()

    def _render(self) -> np.ndarray:
        image = self.world.phantom.render()
        return image if self._glints is None else self._glints(image)

    def _open_shutter(self, _t_ns: int) -> None:
        self._exposure_start = self._render()

    def _capture(self, t_ns: int) -> None:
        stamps = self._stamps(t_ns, self._seq)
        if stamps is not None:
            now = self._render()
            renders = [now] if self._exposure_start is None else [self._exposure_start, now]
            image = self._degrader.degrade(renders, self.world.time_s)
            meta = {"K": self.intrinsics, "sim_time_s": self.world.time_s}
            if self._depth is not None:  # same scene, same instant, same pixels: colour and depth share stamps
                meta.update(depth=self._depth.degrade(self.world.phantom.render_depth(), image),
                            depth_scale_m=DEPTH_SCALE_M, depth_aligned=True, depth_t_device_ns=stamps[0])  # fmt: skip
            if np.any(self.dist_coeffs):
                meta["D"] = [float(d) for d in self.dist_coeffs]
            self._emit(ImageSample(t_device_ns=stamps[0], t_host_ns=stamps[1], seq=self._seq, image=image,
                                   meta=meta))
        self._seq += 1


class SimForceTorque(_Twin, ForceTorqueSensor):
    """The F/T sensor at the flange: contact load plus tool weight, minus the tare bias, plus noise.

    :param rate_hz: sample rate; at most the physics rate (300 Hz by default).
    :param noise_n: standard deviation of force noise (torque noise is noise_n × 0.01 m).
    :param seed: seed of the noise generator, so runs are identical.
    """

    def __init__(self, world: SimWorld, *, name: str = "ft", rate_hz: float = 300.0, noise_n: float = 0.01,
                 seed: int = 0, timing: TimingModel | None = None):
        super().__init__(name)
        self.world = world
        self._set_timing(timing)
        self.rate_hz = min(rate_hz, 1.0 / world.phantom.config.timestep_s)
        self.noise_n = noise_n
        self._rng = np.random.default_rng(seed)
        self._bias = np.zeros(6)
        self._seq = 0

    def raw(self) -> np.ndarray:
        force, torque = self.world.phantom.ft_wrench()
        return np.concatenate([force, torque])

    def tare(self) -> None:
        self._bias = self.raw()

    def start(self) -> None:
        super().start()
        self.world.add_task(self.name, self.rate_hz, self._sample)

    def stop(self) -> None:
        if self.status is DeviceStatus.RUNNING:
            self.world.remove_task(self.name)
        super().stop()

    def _sample(self, t_ns: int) -> None:
        noise = self._rng.standard_normal(6) * self.noise_n * np.array([1, 1, 1, 0.01, 0.01, 0.01])
        w = self.raw() - self._bias + noise
        stamps = self._stamps(t_ns, self._seq % 65536)
        if stamps is not None:
            self._emit(WrenchSample(t_device_ns=stamps[0], t_host_ns=stamps[1], seq=self._seq % 65536,
                                    force_n=(float(w[0]), float(w[1]), float(w[2])),
                                    torque_nm=(float(w[3]), float(w[4]), float(w[5]))))
        self._seq += 1


class SimArm(_Twin, Arm):
    """The arm: trapezoidal flange moves checked against motion limits; state polled at ``rate_hz``.

    Joints are the Elfin 3's (:mod:`drivers.elfin.kinematics`) for the welded tool's pose, through
    ``mount``; like the controller simulator, the twin offers servo mode (:meth:`servo_pose`), with
    the same step check and a watchdog that stops the arm when set-points stop coming.

    :param limits: workspace and speed limits; every move and every servo set-point is checked first.
    :param mount: where the arm stands in the bench frame.
    :param servo: offer servo mode (False: the runner falls back to short moves).
    :param servo_watchdog_s: servo mode ends (the arm stops) after this long without a set-point.
    """

    def __init__(self, world: SimWorld, *, name: str = "arm", rate_hz: float = 100.0,
                 limits: MotionLimits | None = None, timing: TimingModel | None = None,
                 mount: ArmMount = SIM_MOUNT, servo: bool = True, servo_watchdog_s: float = 0.2):
        super().__init__(name)
        self.world = world
        self._set_timing(timing)
        self.rate_hz = rate_hz
        self.limits = limits or MotionLimits()
        self.mount = mount
        self.servo = servo
        self.servo_watchdog_s = servo_watchdog_s
        self._servo_last_ns: int | None = None  # last set-point's time while in servo mode
        self._seq = 0
        self._estop = False
        self._joints: tuple[float, ...] = tuple(READY_DEG)
        self._joints_of: tuple[float, ...] | None = None

    @property
    def can_servo(self) -> bool:
        return self.servo

    def start(self) -> None:
        super().start()
        self.world.add_task(self.name, self.rate_hz, self._poll)

    def stop(self) -> None:
        if self.status is DeviceStatus.RUNNING:
            self.world.remove_task(self.name)
        super().stop()

    def move_linear(self, pose: tuple[float, ...], *, speed_mm_s: float, acc_mm_s2: float = 500.0) -> None:
        if self._estop:
            raise SafetyError(f"{self}: motion blocked after e-stop or error; call reset() first")
        self.limits.check_motion(tuple(pose), speed_mm_s=speed_mm_s, acc_mm_s2=acc_mm_s2)
        self._servo_last_ns = None
        t = self.world.now_ns()
        self._emit(CommandRecord(t_device_ns=t, t_host_ns=t, seq=self._seq, command="MoveL",
                                 args=(*pose, speed_mm_s, acc_mm_s2)))
        self.world.move_flange(tuple(pose), speed=speed_mm_s, acc=acc_mm_s2)

    def servo_pose(self, pose: tuple[float, ...], *, period_s: float) -> None:
        """Stream one set-point: move to ``pose`` at constant speed so that it is reached in ``period_s``.

        Checked against the workspace, tilt and speed limits like :meth:`move_linear` (the step
        from the last set-point over ``period_s`` is the speed); the acceleration is not limited
        (the set-points themselves are the smooth trajectory). Recorded as ``PushServoP`` after a
        ``StartServo`` on entering servo mode, as the Elfin driver does.
        """
        if not self.servo:
            raise SafetyError(f"{self}: servo set-point refused: servo mode is off for this arm")
        if self._estop:
            raise SafetyError(f"{self}: motion blocked after e-stop or error; call reset() first")
        pose = tuple(float(v) for v in pose)
        self.limits.check_pose(pose)
        start = self.world.commanded_pose()
        distance = math.dist(start[:3], pose[:3])
        speed = max(distance / period_s, 1e-3)
        if speed > self.limits.max_speed_mm_s:
            raise SafetyError(
                f"{self}: servo step of {distance:.2f} mm in {period_s * 1e3:.0f} ms is "
                f"{speed:.0f} mm/s > max {self.limits.max_speed_mm_s:g} mm/s"
            )
        t = self.world.now_ns()
        if self._servo_last_ns is None:
            self._emit(CommandRecord(t_device_ns=t, t_host_ns=t, seq=self._seq, command="StartServo",
                                     args=(period_s,)))
        self._servo_last_ns = t
        self._emit(CommandRecord(t_device_ns=t, t_host_ns=t, seq=self._seq, command="PushServoP", args=pose))
        self.world.move_flange(pose, speed=speed, acc=1e7)

    def stop_motion(self) -> None:
        t = self.world.now_ns()
        self._servo_last_ns = None
        self._emit(CommandRecord(t_device_ns=t, t_host_ns=t, seq=self._seq, command="GrpStop"))
        self.world.stop_flange()

    def trigger_estop(self, detail: str = "injected") -> None:
        """Simulate the e-stop button: motion stops and stays blocked until :meth:`reset`."""
        self.world.stop_flange()
        self._estop = True
        self._servo_last_ns = None
        t = self.world.now_ns()
        self._emit(DeviceEvent(t_device_ns=t, t_host_ns=t, seq=self._seq, kind="estop", detail=detail))

    def reset(self) -> None:
        self._estop = False

    def is_moving(self) -> bool:
        return self.world.moving()

    def joints_for(self, pose: tuple[float, ...]) -> tuple[float, ...]:
        """Joints (deg) for a bench pose, solved from the last ones (kept while the pose stands still)."""
        if pose != self._joints_of:
            try:
                self._joints = self.mount.joints(pose, seed_deg=self._joints)
            except UnreachableError:
                pass  # out of reach (the tool dragged off by a fault): keep the last joints
            self._joints_of = pose
        return self._joints

    def read_state(self) -> ArmStateSample:
        t = self.world.now_ns()
        moving = self.world.moving() or self._servo_last_ns is not None
        fsm = FSM_ESTOP if self._estop else (FSM_MOVING if moving else FSM_STANDBY)
        pose = self.world.phantom.tool_pose()
        return ArmStateSample(t_device_ns=t - self.world.t0_ns, t_host_ns=t, seq=self._seq,
                              joints_deg=self.joints_for(pose), pose=pose, fsm=fsm, moving=moving,
                              error=False, estop=self._estop)

    def _poll(self, t_ns: int) -> None:
        last = self._servo_last_ns
        if last is not None and t_ns - last > self.servo_watchdog_s * 1e9:  # set-points stopped coming
            self._servo_last_ns = None
            self.world.stop_flange()
            self._emit(DeviceEvent(t_device_ns=t_ns, t_host_ns=t_ns, seq=self._seq, kind="servo_watchdog",
                                   detail=f"no set-point for {self.servo_watchdog_s:g} s: arm stopped"))
        stamps = self._stamps(t_ns, self._seq)
        if stamps is not None:
            state = self.read_state()
            self._emit(ArmStateSample(t_device_ns=stamps[0], t_host_ns=stamps[1], seq=self._seq,
                                      joints_deg=state.joints_deg, pose=state.pose, fsm=state.fsm,
                                      moving=state.moving, error=state.error, estop=state.estop))
        self._seq += 1


class SimRegulator(_Twin, PressureRegulator):
    """The pressure regulator: setpoints go to the phantom's chamber; pressure measured at ``rate_hz``.

    :param max_pressure_bar: hard limit; higher setpoints are refused before they reach the chamber.
    """

    def __init__(self, world: SimWorld, *, name: str = "regulator", rate_hz: float = 50.0,
                 max_pressure_bar: float = 0.5, timing: TimingModel | None = None):
        super().__init__(name)
        self.world = world
        self._set_timing(timing)
        self.rate_hz = rate_hz
        self.max_pressure_bar = max_pressure_bar
        self._seq = 0
        self._set_seq = 0

    def start(self) -> None:
        super().start()
        self.world.add_task(self.name, self.rate_hz, self._poll)

    def stop(self) -> None:
        if self.status is DeviceStatus.RUNNING:
            self.world.remove_task(self.name)
        super().stop()

    def set_pressure(self, pressure_bar: float) -> None:
        if not -0.0 <= pressure_bar <= self.max_pressure_bar:
            raise SafetyError(f"{self}: setpoint {pressure_bar} bar is outside [0, {self.max_pressure_bar}] bar")
        self.world.phantom.set_pressure_pa(pressure_bar * 1e5)
        t = self.world.now_ns()
        self._emit(PressureSample(t_device_ns=t - self.world.t0_ns, t_host_ns=t, seq=self._set_seq,
                                  pressure_bar=pressure_bar, kind="setpoint"))
        self._set_seq += 1

    def vent(self) -> None:
        self.set_pressure(0.0)

    def read_pressure(self) -> float:
        return self.world.phantom.chamber_pressure_pa() / 1e5

    def _poll(self, t_ns: int) -> None:
        stamps = self._stamps(t_ns, self._seq)
        if stamps is not None:
            self._emit(PressureSample(t_device_ns=stamps[0], t_host_ns=stamps[1], seq=self._seq,
                                      pressure_bar=self.read_pressure(), kind="measured"))
        self._seq += 1
