"""Stepped device twins over a :class:`~sim.calib_scene.CalibScene`: an arm, a camera and an F/T sensor
that calibration captures drive through the ordinary driver interfaces.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.base import (
    Arm,
    ArmStateSample,
    Camera,
    DeviceStatus,
    ForceTorqueSensor,
    ImageSample,
    WrenchSample,
)
from sim.calib_scene import CalibScene, make_pose

__all__ = ["CalibRig"]


class CalibRig:
    """Stepped sim bench around a :class:`CalibScene`: an arm that poses the tool, a camera that
    renders and an F/T sensor that reads the payload, behind the ``drivers.base`` interfaces.

    Nothing runs on its own: :meth:`run_for` advances sim time and emits every sample due, so pass
    ``idle=rig.run_for`` to the :mod:`calibration.capture` functions. Arm poses use extrinsic XYZ
    Euler angles (x, y, z mm; rx, ry, rz deg), like the Elfin and the phantom.

    :param fps: camera frame rate. :param ft_rate_hz: F/T sample rate.
    :param seed: seeds the F/T noise.
    """

    def __init__(
        self,
        scene: CalibScene,
        *,
        fps: float = 5.0,
        ft_rate_hz: float = 200.0,
        force_noise_n: float = 0.05,
        torque_noise_nm: float = 0.002,
        seed: int = 0,
    ):
        self.scene = scene
        self.t_ns = 0
        self.rng = np.random.default_rng(seed)
        self.noise = (force_noise_n, torque_noise_nm)
        self.arm = _RigArm(self)
        self.camera = _RigCamera(self, fps)
        self.ft = _RigFT(self, ft_rate_hz)

    def run_for(self, seconds: float) -> None:
        """Advance sim time by ``seconds``, emitting every sample that falls due."""
        end = self.t_ns + max(0, round(seconds * 1e9))
        devices = (self.arm, self.camera, self.ft)
        while True:
            due = min(d.next_ns for d in devices)
            if due > end:
                break
            self.t_ns = due
            for device in devices:
                if device.next_ns <= due:
                    device.tick(due)
        self.t_ns = end


class _RigDevice:
    period_ns: int

    def __init__(self, rig: CalibRig, rate_hz: float):
        self.rig = rig
        self.period_ns = round(1e9 / rate_hz)
        self.next_ns = 0
        self.seq = 0

    def connect(self) -> None:  # type: ignore[misc]
        self.status = DeviceStatus.CONNECTED

    def close(self) -> None:  # type: ignore[misc]
        self.status = DeviceStatus.CLOSED

    def tick(self, t_ns: int) -> None:
        self.next_ns = t_ns + self.period_ns
        if self.status is DeviceStatus.RUNNING:  # type: ignore[attr-defined]
            self.emit(t_ns)
            self.seq += 1

    def emit(self, t_ns: int) -> None:
        raise NotImplementedError


class _RigArm(_RigDevice, Arm):
    def __init__(self, rig: CalibRig):
        Arm.__init__(self, "arm")
        _RigDevice.__init__(self, rig, 50.0)
        self.target: np.ndarray | None = None
        self.arrive_ns = 0

    def move_linear(self, pose: tuple[float, ...], *, speed_mm_s: float, acc_mm_s2: float = 500.0) -> None:
        if len(pose) != 6 or not speed_mm_s > 0:
            raise ValueError(f"{self}: pose needs 6 values and speed_mm_s > 0, got {pose!r}, {speed_mm_s!r}")
        target = _pose_matrix(pose)
        here = self.rig.scene.T_base_tool
        dist_mm = 1000.0 * float(np.linalg.norm(target[:3, 3] - here[:3, 3]))
        angle = float(
            np.degrees(np.linalg.norm(Rotation.from_matrix(here[:3, :3].T @ target[:3, :3]).as_rotvec()))
        )
        self.target = target
        self.arrive_ns = self.rig.t_ns + round(1e9 * max(dist_mm / speed_mm_s, angle / 90.0, 0.05))

    def stop_motion(self) -> None:
        self.target = None

    def reset(self) -> None:
        pass

    def read_state(self) -> ArmStateSample:
        t = self.rig.t_ns
        if self.target is not None and t >= self.arrive_ns:
            self.rig.scene.set_tool_pose(self.target)
            self.target = None
        pose = self.rig.scene.T_base_tool
        angles = Rotation.from_matrix(pose[:3, :3]).as_euler("xyz", degrees=True)
        xyz = pose[:3, 3] * 1000.0
        return ArmStateSample(
            t_device_ns=t,
            t_host_ns=t,
            seq=self.seq,
            joints_deg=(),
            pose=(*(float(v) for v in xyz), *(float(a) for a in angles)),  # type: ignore[arg-type]
            fsm=25 if self.target is not None else 33,
            moving=self.target is not None,
            error=False,
            estop=False,
        )

    def emit(self, t_ns: int) -> None:
        self._emit(self.read_state())


class _RigCamera(_RigDevice, Camera):
    def __init__(self, rig: CalibRig, fps: float):
        Camera.__init__(self, "camera")
        _RigDevice.__init__(self, rig, fps)
        self.width, self.height = rig.scene.image_size
        self.fps = fps
        self.intrinsics = rig.scene.camera_matrix

    def emit(self, t_ns: int) -> None:
        self.rig.arm.read_state()  # lands a finished move before the frame is taken
        self._emit(ImageSample(t_device_ns=t_ns, t_host_ns=t_ns, seq=self.seq, image=self.rig.scene.render()))


class _RigFT(_RigDevice, ForceTorqueSensor):
    def __init__(self, rig: CalibRig, rate_hz: float):
        ForceTorqueSensor.__init__(self, "ft")
        _RigDevice.__init__(self, rig, rate_hz)
        self.offset = (np.zeros(3), np.zeros(3))

    def tare(self) -> None:
        self.offset = self.rig.scene.wrench()

    def emit(self, t_ns: int) -> None:
        self.rig.arm.read_state()
        f_noise, t_noise = self.rig.noise
        force, torque = self.rig.scene.wrench(
            rng=self.rig.rng, force_noise_n=f_noise, torque_noise_nm=t_noise
        )
        force, torque = force - self.offset[0], torque - self.offset[1]
        self._emit(
            WrenchSample(
                t_device_ns=t_ns,
                t_host_ns=t_ns,
                seq=self.seq,
                force_n=tuple(float(v) for v in force),
                torque_nm=tuple(float(v) for v in torque),  # type: ignore[arg-type]
            )
        )


def _pose_matrix(pose: tuple[float, ...]) -> np.ndarray:
    return make_pose(
        Rotation.from_euler("xyz", pose[3:], degrees=True).as_matrix(), np.asarray(pose[:3]) / 1000.0
    )
