"""The instrument's pixels from the recorded arm pose: its capsule drawn through the calibration, per frame.

A session that carries the arm's pose (``/arm/state``) and a calibration bundle (intrinsics and the
camera's pose in the robot base; attached as ``calibration/calibration.json``) says where the tool
is without looking at the image, so its pixels are known even where appearance fails (a grey shaft
on grey tissue, a highlight on the metal). ``surgemod modes/estimate/texture`` use it, together with
the appearance mask (:class:`surgemod.robust.InstrumentMask`), whenever a session has both; the
evaluation draws the same capsule (:mod:`surgemod.evaluation.groundtruth`).

The tool is a capsule in the flange frame (:class:`ToolGeometry`, the bench's 10 mm rod by default),
swept along its axis as discs of the projected radius at each frame's interpolated pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from surgemod.errors import InputFileError

__all__ = [
    "CALIBRATION_ATTACHMENT",
    "CameraModel",
    "PoseToolMask",
    "ToolGeometry",
    "draw_tool_masks",
    "pose_rotations",
    "session_pose_tool_mask",
]

#: where a recorded session keeps its calibration bundle (``rig`` attaches the bench's calibration there)
CALIBRATION_ATTACHMENT = "calibration/calibration.json"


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
    def from_bundle(cls, bundle: Any) -> CameraModel:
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


def pose_rotations(poses: np.ndarray) -> np.ndarray:
    """(T, 3, 3) base←tool rotations of (T, 6) poses (extrinsic XYZ degrees, as the arm reports them)."""
    return Rotation.from_euler("xyz", np.atleast_2d(poses)[:, 3:6], degrees=True).as_matrix()


def draw_tool_masks(poses: np.ndarray, camera: CameraModel, geometry: ToolGeometry, *, hw: tuple[int, int],
                    min_depth_m: float = 0.01) -> np.ndarray:  # fmt: skip
    """Pixels the tool covers at each flange pose (T, 6) (mm, deg), (T, H, W) bool: discs along its axis."""
    h, w = hw
    poses = np.atleast_2d(np.asarray(poses, float))
    rots = pose_rotations(poses)
    a, b = (np.asarray(p, float) for p in geometry.segment_tool_m)
    length = float(np.linalg.norm(b - a))
    fpx = float(camera.camera_matrix[0, 0])
    n = max(8, int(np.ceil(length / (0.4 * geometry.radius_m))) + 1)  # spacing < radius: a continuous shape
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


class PoseToolMask:
    """A :class:`surgemod.flow.ToolMask` from the arm's poses: frame ``index`` at ``t_frames_ns[index]``.

    :param arm_t_ns, arm_pose: the recorded flange poses (A,) ns and (A, 6) mm/deg, interpolated linearly
        at the frame times (held at the ends).
    :param also: another tool mask whose pixels are added (the appearance mask), or None.
    """

    def __init__(self, t_frames_ns: np.ndarray, arm_t_ns: np.ndarray, arm_pose: np.ndarray, camera: CameraModel,
                 geometry: ToolGeometry | None = None, *, also: Any = None):  # fmt: skip
        self.t_frames_ns = np.asarray(t_frames_ns, np.int64)
        self.arm_t_ns, self.arm_pose = np.asarray(arm_t_ns, np.int64), np.asarray(arm_pose, float)
        self.camera, self.geometry, self.also = camera, geometry or ToolGeometry(), also

    def pose_at(self, index: int) -> np.ndarray:
        """The flange pose (6,) at frame ``index``."""
        t = self.t_frames_ns[index]
        return np.array([np.interp(t, self.arm_t_ns, self.arm_pose[:, j]) for j in range(6)])

    def __call__(self, index: int, frame: np.ndarray) -> np.ndarray:
        mask = draw_tool_masks(self.pose_at(index)[None], self.camera, self.geometry, hw=frame.shape[:2])[0]
        return mask if self.also is None else mask | np.asarray(self.also(index, frame), bool)


def _session_calibration_and_poses(path: Path) -> tuple[Any, np.ndarray, np.ndarray] | None:
    """(bundle, arm stamps, arm poses) of a session file, or None when it lacks either (or cannot say)."""
    from mcap.reader import make_reader

    from calibration.bundle import CalibrationBundle
    from surgemod.session import read_topics

    try:
        with open(path, "rb") as f:
            data = next((a.data for a in make_reader(f).iter_attachments() if a.name == CALIBRATION_ATTACHMENT), None)
        if data is None:
            return None
        bundle = CalibrationBundle.from_bytes(bytes(data))
        if bundle.intrinsics is None or bundle.extrinsics is None:
            return None
        rows = sorted(
            (int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec), *list(m.pose))
            for _, m in read_topics(path, ["/arm/state"])
        )
    except Exception:  # noqa: BLE001 - a damaged summary or bundle: no pose mask; appearance still works
        return None
    if len(rows) < 2:
        return None
    a = np.array(rows, float)
    return bundle, a[:, 0].astype(np.int64), a[:, 1:7]


def session_pose_tool_mask(path: str | Path, t_frames_ns: np.ndarray, *, geometry: ToolGeometry | None = None,
                           also: Any = None) -> PoseToolMask | None:  # fmt: skip
    """The pose tool mask of a recorded session (plus ``also``), or None when it has no calibration or pose.

    ``t_frames_ns`` are the clip's frame stamps (its ``t_ns``), on the clock of the arm's header stamps.
    """
    path = Path(path)
    if path.suffix.lower() != ".mcap" or not path.is_file():
        return None
    found = _session_calibration_and_poses(path)
    if found is None:
        return None
    bundle, arm_t, arm_pose = found
    return PoseToolMask(t_frames_ns, arm_t, arm_pose, CameraModel.from_bundle(bundle), geometry, also=also)
