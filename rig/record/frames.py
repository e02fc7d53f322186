"""The bench's fixed frames for ``/tf_static``: the camera in the arm base frame, the tool tip on the flange.

Frame names: ``base`` (arm base; the sim's MuJoCo world), ``flange``, ``tool_tip``, ``camera``
(OpenCV axes: x right, y down, z forward, as the images' ``frame_id``). ``/tf`` carries base → flange
from the arm state; these are the rest, so Foxglove's 3D panel can draw the camera frustum and the tool.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rig.record import messages as msgs

#: where the fixed frames go (written once, at the start; a live view re-sends them to late viewers)
TF_STATIC_TOPIC = "/tf_static"

__all__ = [
    "TF_STATIC_TOPIC",
    "bench_static_transforms",
    "camera_transform",
    "static_transforms",
    "tool_transform",
    "world_camera_pose",
    "write_static_transforms",
]


def tool_transform(tool_length_m: float) -> dict[str, Any]:
    """flange → tool_tip: the tip sits ``tool_length_m`` along the flange's −z (the tool points down)."""
    return msgs.transform_msg("flange", "tool_tip", 0, (0.0, 0.0, -float(tool_length_m)),
                              {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0})  # fmt: skip


def camera_transform(t_base_cam: np.ndarray) -> dict[str, Any]:
    """base → camera from a 4×4 homogeneous ``T_base_cam`` (m), e.g. the calibration bundle's extrinsics."""
    t = np.asarray(t_base_cam, float)
    if t.shape != (4, 4):
        raise ValueError(f"T_base_cam must be 4×4, got {t.shape}")
    return msgs.transform_msg("base", "camera", 0, t[:3, 3], msgs.matrix_to_quat(t[:3, :3]))


def static_transforms(*, tool_length_m: float, t_base_cam: np.ndarray | None = None) -> list[dict[str, Any]]:
    """The ``/tf_static`` transforms: always the tool, the camera when its pose is known."""
    out = [tool_transform(tool_length_m)]
    if t_base_cam is not None:
        out.append(camera_transform(t_base_cam))
    return out


def world_camera_pose(world: Any) -> np.ndarray:
    """T_base_cam of a simulated world's camera (its base frame is the MuJoCo world frame)."""
    rot, pos = world.phantom.camera_pose_world()
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rot, pos
    return t


def bench_static_transforms(bench: Any, world: Any = None) -> list[dict[str, Any]]:
    """``/tf_static`` for a bench config: the sim's known camera, else the calibration bundle's extrinsics.

    A bundle without extrinsics (or unreadable: its own check reports that) leaves the camera out.
    """
    t_base_cam = None
    if world is not None:
        t_base_cam = world_camera_pose(world)
    elif bench.calibration is not None and Path(bench.calibration).is_file():
        from calibration.bundle import CalibrationBundle
        from calibration.errors import CalibrationError

        try:
            extrinsics = CalibrationBundle.load(bench.calibration).extrinsics
        except CalibrationError:
            extrinsics = None
        if extrinsics is not None:
            t_base_cam = np.asarray(extrinsics.T_base_cam, float)
    return static_transforms(tool_length_m=bench.geometry.tool_length_mm / 1000.0, t_base_cam=t_base_cam)


def write_static_transforms(rec: Any, transforms: list[dict[str, Any]], *, t_host_ns: int) -> None:
    """Record ``transforms`` on ``/tf_static``, stamped ``t_host_ns`` (host monotonic) on the session timeline."""
    t = rec.anchor.to_utc(t_host_ns)
    stamped = [{**tf, "header": msgs.header(t, tf["header"]["frame_id"])} for tf in transforms]
    rec.write_raw(TF_STATIC_TOPIC, "tf", {"transforms": stamped}, t_host_ns=t_host_ns)
