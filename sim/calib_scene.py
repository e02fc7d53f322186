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

__all__ = ["BoardTexture", "CalibScene", "CalibSceneConfig", "Payload", "look_at", "make_pose"]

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


def _fmt(values: object) -> str:
    return " ".join(f"{float(v):.12g}" for v in values)
