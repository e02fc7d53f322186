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

import numpy as np

from surgemod.errors import InputFileError
from surgemod.evaluation.metrics import resample_to_frames
from surgemod.session import read_topics
from surgemod.tool_pose import CameraModel, ToolGeometry, draw_tool_masks, pose_rotations

__all__ = [
    "CameraModel",
    "SessionStreams",
    "ToolGeometry",
    "read_streams",
    "sensor_image_force",
    "tool_masks",
]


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


def sensor_image_force(
    streams: SessionStreams,
    t_frames_ns: np.ndarray,
    bundle,
    *,
    contact_base_m: Sequence[float],
    fps: float,
    normal: bool = False,
) -> np.ndarray:
    """The F/T force at the frame times in image space (u right, v up), (T, 2), px·N/m; NaN off the sensor span.

    :param contact_base_m: the contact point in the base frame, m (where the projection Jacobian is taken).
    :param normal: also n, the force along the camera ray into the tissue in the same units: (T, 3).
    """
    from calibration.bundle import project_forces

    f = resample_to_frames(streams.wrench_t_ns, streams.force_n, t_frames_ns, fps=fps)
    ok = np.all(np.isfinite(f), axis=1)
    out = np.full((len(f), 3 if normal else 2), np.nan)
    if ok.any():
        rot = pose_rotations(streams.poses_at(np.asarray(t_frames_ns)[ok]))
        projected = project_forces(bundle, f[ok], R_base_tool=rot, contact_base_m=np.asarray(contact_base_m, float))
        out[ok, :2] = projected.uv
        if normal:
            out[ok, 2] = projected.n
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
    """Pixels covered by the tool in each frame, (T, H, W) bool (:func:`surgemod.tool_pose.draw_tool_masks`)."""
    return draw_tool_masks(streams.poses_at(t_frames_ns), camera, geometry, hw=hw, min_depth_m=min_depth_m)
