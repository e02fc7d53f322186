"""A small MuJoCo scene with known truth for testing calibration.

A fixed camera with known intrinsics (from ``fovy`` and resolution) and pose looks at a textured
board plane carried by a mocap body, the *tool*. The tool also carries a known payload (mass,
centre of mass) so static F/T readings can be synthesised with seeded noise. The world frame is
the robot base frame.

Conventions: poses are 4×4 homogeneous matrices ``T_a_b`` mapping points in frame b to frame a,
metres. Camera frames are OpenCV's (x right, y down, z forward); MuJoCo's camera looks along −z
with y up, so ``R_world_cv = R_world_mj @ diag(1, -1, -1)``. OpenCV pixel coordinates put the
origin at the centre of the top-left pixel, hence ``cx = (W - 1) / 2``: a rendered point lands
half a pixel left of ``W / 2`` (checked in ``tests/sim/test_calib_scene.py``).

Example::

    from calibration.boards import BoardSpec, render_board
    with CalibScene(board_image=render_board(BoardSpec())) as scene:
        image = scene.render_view(scene.sample_board_views(1, seed=0)[0])
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from dataclasses import dataclass  # noqa: E402
from typing import Protocol, Self  # noqa: E402

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from drivers.base import (  # noqa: E402
    Arm,
    ArmStateSample,
    Camera,
    DeviceStatus,
    ForceTorqueSensor,
    ImageSample,
    WrenchSample,
)

__all__ = ["BoardTexture", "CalibRig", "CalibScene", "CalibSceneConfig", "Payload", "look_at", "make_pose"]

GRAVITY_M_S2 = 9.80665
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True, kw_only=True)
class Payload:
    """What hangs below the F/T sensor: mass (kg) and centre of mass in the sensor frame (m)."""

    mass_kg: float = 0.42
    com_m: tuple[float, float, float] = (0.004, -0.006, 0.052)

    def __post_init__(self) -> None:
        if not self.mass_kg > 0:
            raise ValueError(f"Payload.mass_kg must be > 0 kg, got {self.mass_kg!r}")
        if len(self.com_m) != 3:
            raise ValueError(f"Payload.com_m must have 3 values (x, y, z m), got {self.com_m!r}")


@dataclass(frozen=True, kw_only=True)
class CalibSceneConfig:
    """Scene geometry and truth.

    :param width: image width, px. :param height: image height, px.
    :param fovy_deg: MuJoCo vertical field of view, degrees (square pixels).
    :param camera_pos_m: camera centre in the base frame, m.
    :param camera_target_m: point the optical axis passes through, base frame, m.
    :param board_pos_m: centre of the board plane in the tool frame, m.
    :param board_rpy_deg: board plane orientation in the tool frame, extrinsic xyz, degrees;
        the printed face looks along the plane's +z.
    :param payload: truth for the F/T calibration.
    :param force_bias_n: sensor force offset (truth), N. :param torque_bias_nm: torque offset, N·m.
    """

    width: int = 640
    height: int = 480
    fovy_deg: float = 50.0
    camera_pos_m: tuple[float, float, float] = (0.80, 0.15, 0.55)
    camera_target_m: tuple[float, float, float] = (0.30, 0.0, 0.30)
    board_pos_m: tuple[float, float, float] = (0.012, -0.018, 0.065)
    board_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 90.0)
    payload: Payload = Payload()
    force_bias_n: tuple[float, float, float] = (1.2, -0.7, 3.1)
    torque_bias_nm: tuple[float, float, float] = (0.05, 0.02, -0.03)

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if not isinstance(value, int) or not 16 <= value <= 4096:
                raise ValueError(f"CalibSceneConfig.{name} must be an int in [16, 4096] px, got {value!r}")
        if not 5.0 <= self.fovy_deg <= 150.0:
            raise ValueError(f"CalibSceneConfig.fovy_deg must be in [5, 150] deg, got {self.fovy_deg!r}")
        if np.allclose(self.camera_pos_m, self.camera_target_m):
            raise ValueError("CalibSceneConfig.camera_target_m must differ from camera_pos_m")


class BoardTexture(Protocol):
    """What the scene needs of a board image (``calibration.boards.BoardImage`` fits)."""

    pixels: np.ndarray  # (H, W) or (H, W, 3) uint8
    width_m: float
    height_m: float
    origin_m: tuple[float, float]  # board-frame origin from the top-left edge, x right, y down


def make_pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """4×4 homogeneous transform from a (3, 3) rotation and a (3,) translation."""
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = np.asarray(translation, float).reshape(3)
    return pose


def look_at(pos: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Rotation of an OpenCV camera frame (columns x right, y down, z forward) in the world."""
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, float))
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("look_at: the view direction is parallel to 'up'; pick another target")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.column_stack([right, down, forward])


class CalibScene:
    """The scene and its truth; render board views and synthesise static F/T readings.

    :param board_image: the board to texture (from :func:`calibration.boards.render_board`), passed
        in so that ``sim`` does not depend on ``calibration``; any :class:`BoardTexture`.
    :param config: scene geometry and truth.
    """

    def __init__(self, *, board_image: BoardTexture, config: CalibSceneConfig | None = None):
        self.config = config or CalibSceneConfig()
        cfg = self.config
        pixels = np.asarray(board_image.pixels)
        rgb = cv2.cvtColor(pixels, cv2.COLOR_GRAY2BGR) if pixels.ndim == 2 else pixels[..., ::-1]
        ok, png = cv2.imencode(".png", np.ascontiguousarray(rgb))
        if not ok:
            raise ValueError("CalibScene: board_image.pixels could not be encoded as PNG")
        half_w, half_h = board_image.width_m / 2.0, board_image.height_m / 2.0
        ox, oy = board_image.origin_m
        # board frame in plane frame: texture right = plane +x, texture down = plane -y (checked by render)
        t_plane_board = make_pose(_MJ_TO_CV, (-half_w + ox, half_h - oy, 0.0))
        r_tool_plane = Rotation.from_euler("xyz", cfg.board_rpy_deg, degrees=True)
        self.T_tool_board = make_pose(r_tool_plane.as_matrix(), cfg.board_pos_m) @ t_plane_board
        r_cv = look_at(np.array(cfg.camera_pos_m), np.array(cfg.camera_target_m))
        self.T_base_cam = make_pose(r_cv, cfg.camera_pos_m)
        r_mj = r_cv @ _MJ_TO_CV
        xyaxes = " ".join(f"{v:.12g}" for v in np.concatenate([r_mj[:, 0], r_mj[:, 1]]))
        quat = r_tool_plane.as_quat(scalar_first=True)
        p = cfg.payload
        xml = f"""
<mujoco model="calib_scene">
  <visual>
    <global offwidth="{cfg.width}" offheight="{cfg.height}"/>
    <headlight ambient=".9 .9 .9" diffuse=".1 .1 .1" specular="0 0 0"/>
  </visual>
  <asset>
    <texture name="board" type="2d" file="board.png"/>
    <material name="board" texture="board" texrepeat="1 1" texuniform="false"
              specular="0" shininess="0" reflectance="0"/>
  </asset>
  <worldbody>
    <camera name="cam" pos="{_fmt(cfg.camera_pos_m)}" xyaxes="{xyaxes}" fovy="{cfg.fovy_deg:.12g}"/>
    <body name="tool" mocap="true">
      <inertial pos="{_fmt(p.com_m)}" mass="{p.mass_kg:.12g}" diaginertia="1e-4 1e-4 1e-4"/>
      <geom name="board" type="plane" size="{half_w:.12g} {half_h:.12g} 0.01" material="board"
            pos="{_fmt(cfg.board_pos_m)}" quat="{_fmt(quat)}" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>"""
        self.model = mujoco.MjModel.from_xml_string(xml, assets={"board.png": png.tobytes()})
        self.data = mujoco.MjData(self.model)
        self._tool = self.model.body("tool").id
        self._renderer: mujoco.Renderer | None = mujoco.Renderer(self.model, cfg.height, cfg.width)
        self.T_base_tool = np.eye(4)
        self.set_tool_pose(np.eye(4))

    # -- truth
    @property
    def camera_matrix(self) -> np.ndarray:
        """Truth K (3, 3), px: fy = (H/2)/tan(fovy/2), fx = fy, principal point at the image centre."""
        cfg = self.config
        f = (cfg.height / 2.0) / np.tan(np.deg2rad(cfg.fovy_deg) / 2.0)
        return np.array([[f, 0.0, (cfg.width - 1) / 2.0], [0.0, f, (cfg.height - 1) / 2.0], [0.0, 0.0, 1.0]])

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height), px."""
        return (self.config.width, self.config.height)

    def project(self, points_base: np.ndarray) -> np.ndarray:
        """Truth pinhole projection of base-frame points, shape (N, 3) m → (N, 2) px."""
        t_cam_base = np.linalg.inv(self.T_base_cam)
        pts = np.asarray(points_base, float).reshape(-1, 3) @ t_cam_base[:3, :3].T + t_cam_base[:3, 3]
        uvw = pts @ self.camera_matrix.T
        return uvw[:, :2] / uvw[:, 2:3]

    # -- posing and rendering
    def set_tool_pose(self, T_base_tool: np.ndarray) -> None:
        """Move the mocap tool to ``T_base_tool`` (4, 4) and update the kinematics."""
        pose = np.asarray(T_base_tool, float)
        mocap = self.model.body_mocapid[self._tool]
        self.data.mocap_pos[mocap] = pose[:3, 3]
        self.data.mocap_quat[mocap] = Rotation.from_matrix(pose[:3, :3]).as_quat(scalar_first=True)
        mujoco.mj_forward(self.model, self.data)
        self.T_base_tool = pose.copy()

    def render(self) -> np.ndarray:
        """Render the camera view now, shape (H, W, 3), uint8 RGB, row 0 at the top."""
        if self._renderer is None:
            raise ValueError("CalibScene is closed")
        self._renderer.update_scene(self.data, camera="cam")
        return self._renderer.render().copy()

    def tool_pose_for_board(self, T_cam_board: np.ndarray) -> np.ndarray:
        """The tool pose in the base that puts the board at ``T_cam_board`` in the camera."""
        return self.T_base_cam @ T_cam_board @ np.linalg.inv(self.T_tool_board)

    def render_view(self, T_cam_board: np.ndarray) -> np.ndarray:
        """Pose the board at ``T_cam_board`` and render; shape (H, W, 3) uint8."""
        self.set_tool_pose(self.tool_pose_for_board(T_cam_board))
        return self.render()

    def sample_board_views(
        self,
        n: int,
        *,
        seed: int,
        distance_m: tuple[float, float] = (0.35, 0.55),
        tilt_deg: tuple[float, float] = (15.0, 40.0),
        board_size_m: tuple[float, float] = (0.21, 0.15),
    ) -> list[np.ndarray]:
        """``n`` random board poses ``T_cam_board`` in view: tilted, spread over the image."""
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        rng = np.random.default_rng(seed)
        k = self.camera_matrix
        centre_b = np.array([board_size_m[0] / 2, board_size_m[1] / 2, 0.0])
        views = []
        for i in range(n):
            depth = rng.uniform(*distance_m)
            # board centre spread over the middle 40 % of the image
            uv = np.array(self.image_size) * (0.5 + rng.uniform(-0.2, 0.2, 2))
            centre_c = depth * np.linalg.solve(k, np.array([uv[0], uv[1], 1.0]))
            azimuth = 2 * np.pi * (i / n) + rng.uniform(-0.3, 0.3)
            axis = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
            tilt = Rotation.from_rotvec(np.deg2rad(rng.uniform(*tilt_deg)) * axis)
            spin = Rotation.from_euler("z", rng.uniform(-25, 25), degrees=True)
            r = (tilt * spin).as_matrix()
            views.append(make_pose(r, centre_c - r @ centre_b))
        return views

    # -- F/T truth
    def wrench(
        self,
        *,
        rng: np.random.Generator | None = None,
        force_noise_n: float = 0.0,
        torque_noise_nm: float = 0.0,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Static F/T reading at the current tool pose (sensor frame = tool frame): force N, torque N·m.

        Gravity on the payload, seen in the sensor frame, plus the configured bias and optional
        Gaussian noise from ``rng``.
        """
        mass = float(self.model.body_mass[self._tool])
        com = np.array(self.model.body_ipos[self._tool])
        r_base_tool = self.data.xmat[self._tool].reshape(3, 3)
        f_grav = r_base_tool.T @ np.array([0.0, 0.0, -mass * GRAVITY_M_S2])
        force = f_grav + np.array(self.config.force_bias_n)
        torque = np.cross(com, f_grav) + np.array(self.config.torque_bias_nm)
        if rng is not None:
            force = force + rng.normal(0.0, force_noise_n, 3)
            torque = torque + rng.normal(0.0, torque_noise_nm, 3)
        return force, torque

    # -- lifecycle
    def close(self) -> None:
        """Release the renderer; safe to call more than once."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------- stepped device twins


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


def _fmt(values: object) -> str:
    return " ".join(f"{float(v):.12g}" for v in values)
