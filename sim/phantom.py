"""The MuJoCo soft phantom: a pumped flexcomp slab poked by a welded tool, seen by a camera.

Follows ../shared/specs/phantom.md §2.2 and §6: a trilinear 3D flexcomp slab (80×80×25 mm), a
pneumatic chamber under its centre driven by a pressure setpoint in Pa, a 10 mm tool on a 150 mm rod
welded to a mocap flange, a seeded speckle texture and a camera 15 cm away. The F/T wrench is computed
from the contact forces on the tool (MuJoCo's own force sensors miss flex contacts).

Units: SI inside; poses at this module's boundary are (x, y, z mm; rx, ry, rz deg), extrinsic XYZ
Euler angles in the world frame (which is also the robot base frame of the simulated bench).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco  # noqa: E402

from sim.texture import png_bytes, speckle_texture  # noqa: E402

#: height of the flange above the world origin when the tool tip just clears the rest surface by 5 mm
HOME_POSE: tuple[float, float, float, float, float, float] = (0.0, 0.0, 185.0, 0.0, 0.0, 0.0)
SLAB_TOP_M = 0.025
TOOL_LENGTH_M = 0.155  # flange to tip apex: 150 mm rod + 5 mm hemispherical tip


@dataclass(frozen=True, kw_only=True)
class PhantomConfig:
    """Parameters of the simulated phantom; the defaults are the spec's silicone slab.

    :param cellcount: trilinear background grid (cells in x, y, z); 8×8×2 default, 6×6×2 is faster.
    :param young_pa: Young's modulus of the slab material.
    :param poisson: Poisson ratio (≤ 0.45 keeps the solver well conditioned).
    :param damping_s: Rayleigh damping time constant.
    :param friction: tool–tissue sliding friction coefficient.
    :param timestep_s: physics step; 1/300 s divides the 30 fps frame period.
    :param width, height: rendered image size in px.
    :param fovy_deg: camera vertical field of view.
    :param texture_seed: seed of the speckle texture.
    :param texture_style: palette name ("silicone" or "exvivo").
    :param chamber_half_mm: half side of the square pumped region under the slab centre.
    :param tool_mass_kg: mass of the tool below the F/T sensor.
    :param view: the camera's named view (:data:`sim.views.CAMERA_VIEWS`); it fills in whichever of
        ``camera_pos_m``, ``camera_xyaxes`` and ``fovy_deg`` are not given, at construction (so
        ``dataclasses.replace(cfg, view=...)`` keeps the camera already filled in: build a new config).
    :param inclusion_mm: a stiffer inclusion, (x, y, radius) mm: the slab's lower and middle grid nodes
        within the radius are held to their rest positions by springs of ``inclusion_stiffness_n_m``
        per axis, as a hard nodule under the surface holds the tissue above it (it neither pumps nor
        gives under a poke as the rest does). None: a uniform slab.
    """

    cellcount: tuple[int, int, int] = (8, 8, 2)
    young_pa: float = 4e5
    poisson: float = 0.45
    damping_s: float = 0.01
    friction: float = 0.8
    timestep_s: float = 1.0 / 300.0
    impratio: float = 3.0
    width: int = 640
    height: int = 480
    fovy_deg: float | None = None
    texture_seed: int = 0
    texture_style: str = "silicone"
    chamber_half_mm: float = 30.0
    tool_mass_kg: float = 0.05
    pump_timeconst_s: float = 0.03
    view: str = "overhead"
    camera_pos_m: tuple[float, float, float] | None = None
    camera_xyaxes: tuple[float, ...] | None = None
    inclusion_mm: tuple[float, float, float] | None = None
    inclusion_stiffness_n_m: float = 20000.0
    extra: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from sim.views import camera_view

        for name, value in camera_view(self.view).items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        for name in ("camera_pos_m", "camera_xyaxes"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        if self.inclusion_mm is not None:
            inc = tuple(float(v) for v in self.inclusion_mm)
            if len(inc) != 3 or inc[2] <= 0 or max(abs(inc[0]), abs(inc[1])) >= 40.0:
                raise ValueError(f"inclusion_mm must be (x, y, radius) mm inside the 80 mm slab, got {self.inclusion_mm!r}")
            if self.inclusion_stiffness_n_m <= 0:
                raise ValueError(f"inclusion_stiffness_n_m must be > 0, got {self.inclusion_stiffness_n_m}")
            object.__setattr__(self, "inclusion_mm", inc)
        if len(self.cellcount) != 3 or any(int(c) < 1 for c in self.cellcount):
            raise ValueError(f"cellcount must be three positive ints, got {self.cellcount!r}")
        if not 0.0 < self.poisson < 0.5:
            raise ValueError(f"poisson must be in (0, 0.5), got {self.poisson}")
        for name in ("young_pa", "timestep_s", "fovy_deg", "tool_mass_kg"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 < self.chamber_half_mm <= 40.0:
            raise ValueError(f"chamber_half_mm must be in (0, 40] mm (the slab is 80 mm wide), got {self.chamber_half_mm}")
        if self.width < 16 or self.height < 16:
            raise ValueError(f"image size must be at least 16×16 px, got {self.width}×{self.height}")


def _mjcf(cfg: PhantomConfig) -> str:
    cx, cy, cz = cfg.cellcount
    cam = " ".join(f"{v:g}" for v in cfg.camera_pos_m)
    xy = " ".join(f"{v:g}" for v in cfg.camera_xyaxes)
    solid = 'solref="0.004 1" solimp="0.99 0.999 0.001"'
    return f"""
<mujoco model="phantom">
  <option timestep="{cfg.timestep_s!r}" integrator="discrete" solver="CG" tolerance="1e-6"
          cone="elliptic" impratio="{cfg.impratio:g}"/>
  <visual><global offwidth="{cfg.width}" offheight="{cfg.height}"/>
          <quality offsamples="0" shadowsize="0"/></visual>
  <asset>
    <texture name="speckle" type="2d" file="speckle.png"/>
    <material name="tissue" texture="speckle" specular="0.2" shininess="0.3"/>
    <material name="steel" rgba="0.75 0.75 0.78 1" specular="0.5"/>
  </asset>
  <worldbody>
    <light pos="0 -0.1 0.4" dir="0 0.25 -1" castshadow="false"/>
    <light pos="0.1 0.1 0.4" dir="-0.2 -0.2 -1" castshadow="false" diffuse="0.3 0.3 0.3"/>
    <camera name="cam" pos="{cam}" xyaxes="{xy}" fovy="{cfg.fovy_deg:g}"/>
    <flexcomp name="ph" type="grid" dim="3" count="17 17 3" spacing="0.005 0.005 0.0125" pos="0 0 0.0125"
              radius="0.0002" material="tissue" mass="0.1728" dof="trilinear" cellcount="{cx} {cy} {cz}">
      <elasticity young="{cfg.young_pa:g}" poisson="{cfg.poisson:g}" damping="{cfg.damping_s:g}"/>
      <contact selfcollide="none" contype="2" conaffinity="2" {solid} friction="{cfg.friction:g}"/>
      <pin gridrange="0 0 0 {cx} 0 0"/><pin gridrange="0 {cy} 0 {cx} {cy} 0"/>
      <pin gridrange="0 0 0 0 {cy} 0"/><pin gridrange="{cx} 0 0 {cx} {cy} 0"/>
    </flexcomp>
    <body name="ee" mocap="true" pos="0 0 0.185"/>
    <body name="tool" pos="0 0 0.185">
      <joint name="toolfree" type="free"/>
      <site name="ft"/>
      <geom name="tip" type="capsule" size="0.005 0.075" pos="0 0 -0.075" mass="{cfg.tool_mass_kg:g}"
            contype="2" conaffinity="2" priority="1" friction="{cfg.friction:g} 0.005 0.0001" {solid}
            material="steel"/>
    </body>
  </worldbody>
  <equality><weld name="flange" body1="ee" body2="tool" {solid}/></equality>
</mujoco>
"""


def euler_xyz_deg_to_matrix(rx: float, ry: float, rz: float) -> np.ndarray:
    """Rotation matrix of extrinsic X, then Y, then Z rotations (R = Rz·Ry·Rx), angles in degrees."""
    ax, ay, az = (math.radians(a) for a in (rx, ry, rz))
    cx, sx, cy, sy, cz, sz = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay), math.cos(az), math.sin(az)
    rot_x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    rot_y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rot_z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rot_z @ rot_y @ rot_x


def matrix_to_euler_xyz_deg(rot: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`euler_xyz_deg_to_matrix` (away from gimbal lock)."""
    ry = math.asin(max(-1.0, min(1.0, -rot[2, 0])))
    rx = math.atan2(rot[2, 1], rot[2, 2])
    rz = math.atan2(rot[1, 0], rot[0, 0])
    return math.degrees(rx), math.degrees(ry), math.degrees(rz)


class Phantom:
    """One MuJoCo world holding the slab, the pump chamber, the tool and the camera.

    Not thread-safe: one owner steps it (see :class:`sim.world.SimWorld`).

    :param config: the phantom parameters.
    :param render: allow rendering (needs EGL or OSMesa). The renderer is created on the first
        :meth:`render` call, so its GL context belongs to the thread that renders (a paced world
        renders on its stepping thread; EGL contexts cannot move between threads).
    """

    def __init__(self, config: PhantomConfig | None = None, *, render: bool = True):
        self.config = cfg = config or PhantomConfig()
        texture = speckle_texture(cfg.texture_seed, style=cfg.texture_style)
        spec = mujoco.MjSpec.from_string(_mjcf(cfg), assets={"speckle.png": png_bytes(texture)})
        self._add_chamber(spec)
        self._add_inclusion(spec)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._tip_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "tip")
        self._tool_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "tool")
        self._ft_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ft")
        self._cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "cam")
        self._pump = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "pump")
        self._tool_mass = float(m.body_subtreemass[self._tool_body])
        self._gravity = np.array(m.opt.gravity)
        self._force6 = np.zeros(6)
        mujoco.mj_forward(m, self.data)
        self._centre_vertex = int(np.argmin(np.linalg.norm(self.surface_vertices()[:, :2], axis=1)
                                            - 1e-3 * self.surface_vertices()[:, 2]))
        self._can_render = render
        self.renderer: mujoco.Renderer | None = None

    # ------------------------------------------------------------------ model construction
    def _add_chamber(self, spec: mujoco.MjSpec) -> None:
        """A fixed tendon over the z-slides of the free bottom nodes, driven by a cylinder actuator."""
        cx, cy, _ = self.config.cellcount
        hx, hy = 0.080 / cx, 0.080 / cy
        half = self.config.chamber_half_mm / 1000.0
        tendon = spec.add_tendon(name="chamber")
        wrapped = 0
        for body in spec.bodies:
            if not body.name.startswith("ph_"):
                continue
            i, j, k = map(int, body.name.split("_")[1:])
            x, y = -0.040 + i * hx, -0.040 + j * hy
            if k != 0 or abs(x) > half + 1e-9 or abs(y) > half + 1e-9:
                continue
            z_joint = next((jt for jt in body.joints if np.allclose(jt.axis, [0, 0, 1])), None)
            if z_joint is None:  # pinned node: no joints
                continue
            z_joint.name = f"{body.name}_z"
            tendon.wrap_joint(z_joint.name, hx * hy)
            wrapped += 1
        if wrapped == 0:
            raise ValueError(f"chamber_half_mm={self.config.chamber_half_mm} covers no free bottom node")
        actuator = spec.add_actuator(name="pump", target="chamber", trntype=mujoco.mjtTrn.mjTRN_TENDON)
        actuator.set_to_cylinder(timeconst=self.config.pump_timeconst_s, bias=0.0, area=1.0)

    def _add_inclusion(self, spec: mujoco.MjSpec) -> None:
        """Springs to rest on every slide of the lower and middle nodes within the inclusion's radius."""
        if self.config.inclusion_mm is None:
            return
        cx, cy, cz = self.config.cellcount
        x0, y0, radius = (v / 1000.0 for v in self.config.inclusion_mm)
        held = 0
        for body in spec.bodies:
            if not body.name.startswith("ph_"):
                continue
            i, j, k = map(int, body.name.split("_")[1:])
            x, y = -0.040 + i * 0.080 / cx, -0.040 + j * 0.080 / cy
            if k >= cz or math.hypot(x - x0, y - y0) > radius + 1e-9:
                continue
            for joint in body.joints:
                joint.stiffness = [self.config.inclusion_stiffness_n_m, 0.0, 0.0]
            held += bool(body.joints)
        if held == 0:
            raise ValueError(f"inclusion_mm={self.config.inclusion_mm} holds no free grid node: make it larger")

    # ------------------------------------------------------------------ commands
    @property
    def time_s(self) -> float:
        """Simulated time since the model was built."""
        return float(self.data.time)

    def set_pressure_pa(self, pressure_pa: float) -> None:
        """Set the chamber pressure setpoint (gauge, Pa); the chamber follows with a first-order lag."""
        self.data.ctrl[self._pump] = float(pressure_pa)

    def set_flange_pose(self, pose: tuple[float, ...]) -> None:
        """Move the mocap flange to (x, y, z mm; rx, ry, rz deg); the welded tool follows."""
        x, y, z, rx, ry, rz = pose
        self.data.mocap_pos[0] = (x / 1000.0, y / 1000.0, z / 1000.0)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, euler_xyz_deg_to_matrix(rx, ry, rz).ravel())
        self.data.mocap_quat[0] = quat

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps."""
        mujoco.mj_step(self.model, self.data, nstep=n)

    # ------------------------------------------------------------------ observations
    def chamber_pressure_pa(self) -> float:
        """Actual chamber pressure (the cylinder actuator's activation), Pa."""
        return float(self.data.act[0])

    def chamber_volume_m3(self) -> float:
        """Chamber volume change since rest (the tendon length), m³."""
        return float(self.data.ten_length[0])

    def flange_pose(self) -> tuple[float, float, float, float, float, float]:
        """The commanded flange (mocap) pose, mm and deg."""
        pos = self.data.mocap_pos[0] * 1000.0
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, self.data.mocap_quat[0])
        return (*map(float, pos), *matrix_to_euler_xyz_deg(rot.reshape(3, 3)))

    def tool_pose(self) -> tuple[float, float, float, float, float, float]:
        """Where the welded tool actually is (its sensor site), mm and deg."""
        pos = self.data.site_xpos[self._ft_site] * 1000.0
        rot = self.data.site_xmat[self._ft_site].reshape(3, 3)
        return (*map(float, pos), *matrix_to_euler_xyz_deg(rot))

    def tip_position_m(self) -> np.ndarray:
        """World position of the tool tip apex, m."""
        rot = self.data.site_xmat[self._ft_site].reshape(3, 3)
        return self.data.site_xpos[self._ft_site] + rot @ np.array([0.0, 0.0, -TOOL_LENGTH_M])

    def contact_wrench_world(self) -> tuple[np.ndarray, np.ndarray]:
        """Force (N) and torque about the sensor origin (N·m) that the tissue applies to the tool, world frame."""
        d, m = self.data, self.model
        force = np.zeros(3)
        torque = np.zeros(3)
        origin = d.site_xpos[self._ft_site]
        for i in range(d.ncon):
            con = d.contact[i]
            g1, g2 = con.geom[0], con.geom[1]
            if g1 != self._tip_geom and g2 != self._tip_geom:
                continue
            mujoco.mj_contactForce(m, d, i, self._force6)
            frame = con.frame.reshape(3, 3)  # rows: normal, tangent 1, tangent 2 (world)
            f_world = frame.T @ self._force6[:3]  # force geom1 applies on geom2... sign fixed below
            # MuJoCo's contact normal points from geom1 to geom2; the reported force acts on geom2
            # from geom1 along +normal when pushing apart. The tool is geom1 or geom2.
            f_on_tool = -f_world if g1 == self._tip_geom else f_world
            force += f_on_tool
            torque += np.cross(con.pos - origin, f_on_tool)
        return force, torque

    def ft_wrench(self, *, include_gravity: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """What an F/T sensor at the flange reads, in the sensor frame: contact load plus tool weight.

        Sign: the load the environment applies on the tool; a downward push reads +Fz with the
        tool vertical. A tare at rest removes the tool weight.
        """
        force, torque = self.contact_wrench_world()
        if include_gravity:
            origin = self.data.site_xpos[self._ft_site]
            com = self.data.xipos[self._tool_body]
            g_force = self._tool_mass * self._gravity
            force = force + g_force
            torque = torque + np.cross(com - origin, g_force)
        rot = self.data.site_xmat[self._ft_site].reshape(3, 3)  # sensor → world
        return rot.T @ force, rot.T @ torque

    def surface_vertices(self) -> np.ndarray:
        """World positions of the flex vertices on the top surface, shape (V, 3), m."""
        verts = self.data.flexvert_xpos.reshape(-1, 3)
        return verts[verts[:, 2] > SLAB_TOP_M - 1e-3] if verts[:, 2].max() > 0 else verts

    def centre_height_m(self) -> float:
        """Height of the top-surface vertex nearest the slab centre, m."""
        verts = self.data.flexvert_xpos.reshape(-1, 3)
        top = verts[verts[:, 2] > SLAB_TOP_M - 3e-3]
        return float(top[np.argmin(np.linalg.norm(top[:, :2], axis=1)), 2])

    def warning_count(self) -> int:
        """Sum of MuJoCo's warning counters (instability, ill-conditioning, ...); 0 when healthy."""
        return int(sum(w.number for w in self.data.warning))

    def has_nan(self) -> bool:
        """True if any state is NaN or infinite."""
        return not (np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.data.qvel)))

    # ------------------------------------------------------------------ camera
    def _scene(self) -> mujoco.Renderer:
        """The renderer with its scene at now (made on first use, so its GL context is the caller's thread's)."""
        if not self._can_render:
            raise RuntimeError("this Phantom was built with render=False")
        if self.renderer is None:
            self.renderer = mujoco.Renderer(self.model, self.config.height, self.config.width)
        self.renderer.update_scene(self.data, camera=self._cam)
        return self.renderer

    def render(self) -> np.ndarray:
        """Render the camera view now, shape (H, W, 3) uint8 RGB."""
        return self._scene().render().copy()

    def render_depth(self) -> np.ndarray:
        """Depth of the camera view now from MuJoCo's depth buffer, (H, W) float32 m along the optical axis."""
        renderer = self._scene()
        renderer.enable_depth_rendering()
        try:
            return renderer.render().astype(np.float32)
        finally:
            renderer.disable_depth_rendering()

    def camera_matrix(self) -> np.ndarray:
        """Pinhole intrinsics K (3×3, px) of the rendered images, OpenCV convention.

        MuJoCo's principal point lands at ((W−1)/2, (H−1)/2) in OpenCV's pixel-centre convention
        (measured by rendering known points, see tests/sim/test_calib_scene.py).
        """
        cfg = self.config
        fy = (cfg.height / 2.0) / math.tan(math.radians(cfg.fovy_deg) / 2.0)
        return np.array([[fy, 0.0, (cfg.width - 1) / 2.0], [0.0, fy, (cfg.height - 1) / 2.0], [0.0, 0.0, 1.0]])

    def camera_pose_world(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, t): OpenCV camera axes (x right, y down, z forward) in world, and its position (m)."""
        rot_mj = self.data.cam_xmat[self._cam].reshape(3, 3)  # columns: cam x, y (up), z (backward)
        rot_cv = rot_mj @ np.diag([1.0, -1.0, -1.0])
        return rot_cv, self.data.cam_xpos[self._cam].copy()

    def project_world(self, points_m: np.ndarray) -> np.ndarray:
        """Project world points (N, 3) m to pixel coordinates (N, 2) in the rendered image."""
        rot, pos = self.camera_pose_world()
        cam = (np.atleast_2d(points_m) - pos) @ rot
        uvw = cam @ self.camera_matrix().T
        return uvw[:, :2] / uvw[:, 2:3]

    def close(self) -> None:
        """Free the renderer's GL context."""
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
