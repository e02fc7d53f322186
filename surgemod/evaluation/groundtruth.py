"""What an evaluation compares against: the F/T force in image space, the tool's pixels, the contact pixel.

Everything comes from the session file and the rig's calibration, never from a simulator: the
wrench and the arm state (header stamps = capture times, the clock the camera frames use), the
calibration bundle (intrinsics, camera pose in the robot base, sensor mounting) and the tool's
geometry (a capsule in the flange frame, listed in a dataset manifest).

* Sensor → image space (estimator.md §6, paper §4.1): resampled to the frame times by timestamps
  with an anti-aliasing low-pass (:func:`surgemod.evaluation.metrics.resample_to_frames`), then rotated into
  the camera and projected at the contact point (:func:`calibration.bundle.project_forces`).
* Tool mask: the capsule swept along its axis, drawn as discs of the projected radius at each
  frame's interpolated arm pose, so the tissue the tool hides is marked unreliable.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from surgemod.errors import InputFileError
from surgemod.evaluation.metrics import resample_to_frames
from surgemod.session import read_topics

__all__ = [
    "CameraModel",
    "SessionStreams",
    "ToolGeometry",
    "read_streams",
    "sensor_image_force",
    "tool_masks",
]


@dataclass(frozen=True, kw_only=True)
class ToolGeometry:
    """The tool as a capsule in the flange (tool) frame.

    :param radius_m: capsule radius. :param segment_tool_m: the axis end points, (2, 3), m.
    :param tip_tool_m: the tip apex (the contact point when pushing), (3,), m.
    """

    radius_m: float = 0.005
    segment_tool_m: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (0.0, 0.0, 0.0),
        (0.0, 0.0, -0.150),
    )
    tip_tool_m: tuple[float, float, float] = (0.0, 0.0, -0.155)

    def __post_init__(self) -> None:
        if not self.radius_m > 0:
            raise ValueError(f"ToolGeometry.radius_m must be > 0 m, got {self.radius_m!r}")

    @classmethod
    def from_dict(cls, data: dict) -> ToolGeometry:
        """From a dataset manifest's ``tool`` entry (keys radius_m, segment_tool_m, tip_tool_m)."""
        seg = tuple(tuple(float(v) for v in p) for p in data["segment_tool_m"])
        return cls(radius_m=float(data["radius_m"]), segment_tool_m=seg, tip_tool_m=tuple(data["tip_tool_m"]))  # type: ignore[arg-type]


@dataclass(frozen=True, kw_only=True, eq=False)
class CameraModel:
    """Pinhole camera from a calibration bundle: K (3, 3) px, distortion, T_base_cam (4, 4) m."""

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    T_base_cam: np.ndarray
    image_size: tuple[int, int]

    @classmethod
    def from_bundle(cls, bundle) -> CameraModel:
        """From a :class:`calibration.bundle.CalibrationBundle` with intrinsics and extrinsics."""
        if bundle.intrinsics is None or bundle.extrinsics is None:
            raise InputFileError("calibration bundle", "needs the intrinsics and extrinsics sections")
        i = bundle.intrinsics
        return cls(camera_matrix=np.asarray(i.camera_matrix, float), dist_coeffs=np.asarray(i.dist_coeffs, float),
                   T_base_cam=np.asarray(bundle.extrinsics.T_base_cam, float), image_size=tuple(i.image_size))  # fmt: skip

    def to_camera(self, points_base_m: np.ndarray) -> np.ndarray:
        """Base-frame points (N, 3) m → OpenCV camera frame (N, 3) m."""
        t = np.linalg.inv(self.T_base_cam)
        return np.atleast_2d(points_base_m) @ t[:3, :3].T + t[:3, 3]

    def project(self, points_base_m: np.ndarray) -> np.ndarray:
        """Base-frame points (N, 3) m → pixels (N, 2) (OpenCV convention, v down); points behind → NaN."""
        cam = self.to_camera(points_base_m)
        out = np.full((len(cam), 2), np.nan)
        front = cam[:, 2] > 1e-3
        if front.any():
            uv, _ = cv2.projectPoints(cam[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                      self.camera_matrix, self.dist_coeffs)  # fmt: skip
            out[front] = uv.reshape(-1, 2)
        return out


@dataclass(frozen=True, kw_only=True, eq=False)
class SessionStreams:
    """The F/T and arm streams of a session (header-stamp times, ns, same clock as the camera frames).

    :param wrench_t_ns: (S,) int64. :param force_n: (S, 3) N, sensor frame.
    :param arm_t_ns: (A,) int64. :param arm_pose: (A, 6): x, y, z mm; rx, ry, rz deg (extrinsic XYZ).
    :param pressure_t_ns: (P,) int64. :param pressure_bar: (P,): the regulator's measured chamber pressure
        (empty when the session has none).
    """

    wrench_t_ns: np.ndarray
    force_n: np.ndarray
    arm_t_ns: np.ndarray
    arm_pose: np.ndarray
    events: tuple[tuple[int, str, str], ...] = field(default=())
    pressure_t_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    pressure_bar: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def poses_at(self, t_ns: np.ndarray) -> np.ndarray:
        """Arm poses linearly interpolated at ``t_ns``, (T, 6) (held at the ends)."""
        t = np.asarray(t_ns, np.int64)
        return np.stack([np.interp(t, self.arm_t_ns, self.arm_pose[:, j]) for j in range(6)], axis=1)


def _stamp(msg) -> int:
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def read_streams(path: str | Path) -> SessionStreams:
    """Read /ft/wrench, /arm/state, /regulator/pressure and /session/events of a recorded session (the
    tolerant reader's way)."""
    path = Path(path)
    wrench: list[tuple[int, float, float, float]] = []
    arm: list[tuple[int, ...]] = []
    events: list[tuple[int, str, str]] = []
    pressure: list[tuple[int, float]] = []
    for topic, msg in read_topics(path, ["/ft/wrench", "/arm/state", "/regulator/pressure", "/session/events"]):
        if topic == "/ft/wrench":
            fo = msg.wrench.force
            wrench.append((_stamp(msg), fo.x, fo.y, fo.z))
        elif topic == "/arm/state":
            arm.append((_stamp(msg), *list(msg.pose)))
        elif topic == "/regulator/pressure":
            pressure.append((_stamp(msg), float(msg.fluid_pressure) / 1e5))  # Pa → bar
        else:
            events.append((_stamp(msg), str(msg.kind), str(msg.detail)))
    for topic, rows in (("/ft/wrench", wrench), ("/arm/state", arm)):
        if len(rows) < 2:
            raise InputFileError(path, f"needs at least two messages on {topic}, found {len(rows)}")
    w = np.array(sorted(wrench))
    a = np.array(sorted(arm))
    pr = np.array(sorted(pressure)).reshape(-1, 2)
    return SessionStreams(wrench_t_ns=w[:, 0].astype(np.int64), force_n=w[:, 1:4], arm_t_ns=a[:, 0].astype(np.int64),
                          arm_pose=a[:, 1:7], events=tuple(sorted(events)), pressure_t_ns=pr[:, 0].astype(np.int64),
                          pressure_bar=pr[:, 1])  # fmt: skip


def _rotations(poses: np.ndarray) -> np.ndarray:
    """(T, 3, 3) base←tool rotations of (T, 6) poses (extrinsic XYZ degrees, as the arm reports them)."""
    return Rotation.from_euler("xyz", poses[:, 3:6], degrees=True).as_matrix()


def sensor_image_force(
    streams: SessionStreams,
    t_frames_ns: np.ndarray,
    bundle,
    *,
    contact_base_m: Sequence[float],
    fps: float,
) -> np.ndarray:
    """The F/T force at the frame times in image space (u right, v up), (T, 2), px·N/m; NaN off the sensor span.

    :param contact_base_m: the contact point in the base frame, m (where the projection Jacobian is taken).
    """
    from calibration.bundle import project_forces

    f = resample_to_frames(streams.wrench_t_ns, streams.force_n, t_frames_ns, fps=fps)
    ok = np.all(np.isfinite(f), axis=1)
    out = np.full((len(f), 2), np.nan)
    if ok.any():
        rot = _rotations(streams.poses_at(np.asarray(t_frames_ns)[ok]))
        out[ok] = project_forces(
            bundle, f[ok], R_base_tool=rot, contact_base_m=np.asarray(contact_base_m, float)
        ).uv
    return out


def tool_masks(
    streams: SessionStreams,
    t_frames_ns: np.ndarray,
    camera: CameraModel,
    geometry: ToolGeometry,
    *,
    hw: tuple[int, int],
    min_depth_m: float = 0.01,
) -> np.ndarray:
    """Pixels covered by the tool in each frame, (T, H, W) bool: discs of the projected radius along the axis."""
    h, w = hw
    poses = streams.poses_at(t_frames_ns)
    rots = _rotations(poses)
    a, b = (np.asarray(p, float) for p in geometry.segment_tool_m)
    length = float(np.linalg.norm(b - a))
    fpx = float(camera.camera_matrix[0, 0])
    n = max(
        8, int(np.ceil(length / (0.4 * geometry.radius_m))) + 1
    )  # spacing < radius: a continuous swept shape
    s = np.linspace(0.0, 1.0, n)[:, None]
    axis_tool = a[None, :] + s * (b - a)[None, :]
    t_cam = np.linalg.inv(camera.T_base_cam)
    out = np.zeros((len(poses), h, w), bool)
    img = np.zeros((h, w), np.uint8)
    for i in range(len(poses)):
        pts = axis_tool @ rots[i].T + poses[i, :3] / 1000.0
        cam = pts @ t_cam[:3, :3].T + t_cam[:3, 3]
        front = cam[:, 2] > min_depth_m
        if not front.any():
            continue
        uv, _ = cv2.projectPoints(cam[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                  camera.camera_matrix, camera.dist_coeffs)  # fmt: skip
        uv = uv.reshape(-1, 2)
        rad = fpx * geometry.radius_m / cam[front, 2]
        img[:] = 0
        keep = (uv[:, 0] > -rad) & (uv[:, 0] < w + rad) & (uv[:, 1] > -rad) & (uv[:, 1] < h + rad)
        for (u, v), r in zip(uv[keep], rad[keep], strict=True):
            cv2.circle(img, (int(round(u * 8)), int(round(v * 8))), int(round(r * 8)), 1, -1, cv2.LINE_8, 3)
        out[i] = img > 0
    return out
