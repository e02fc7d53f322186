"""The files of one dataset environment: calibration bundle from the known camera, organ mask, tool geometry.

Written by the process that drives the run (cheap: the phantom is built without rendering), before
any session is recorded, because every session attaches its environment's bundle.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from rig.dataset.plan import Environment
from rig.execution.storage import Storage

__all__ = ["environment_files", "make_calibration_bundle", "organ_polygon_px", "tool_geometry"]


def organ_polygon_px(phantom: Any, *, inset_mm: float = 2.0, dist_coeffs: np.ndarray | None = None) -> np.ndarray:
    """The slab's top face (inset by ``inset_mm`` from its edges) projected into the image, (N, 2) px.

    With lens ``dist_coeffs`` the edges are sampled along their length, since straight edges bow.
    """
    import cv2

    from sim.phantom import SLAB_TOP_M

    h = 0.040 - inset_mm / 1000.0
    corners = np.array([[-h, -h, SLAB_TOP_M], [h, -h, SLAB_TOP_M], [h, h, SLAB_TOP_M], [-h, h, SLAB_TOP_M]])
    if dist_coeffs is None or not np.any(dist_coeffs):
        return phantom.project_world(corners)
    s = np.linspace(0, 1, 16, endpoint=False)[:, None]
    edges = np.concatenate([a + s * (b - a) for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True)])
    rot, pos = phantom.camera_pose_world()
    cam = (edges - pos) @ rot  # camera coordinates
    px, _ = cv2.projectPoints(cam, np.zeros(3), np.zeros(3), phantom.camera_matrix(), np.asarray(dist_coeffs))
    return px.reshape(-1, 2)


def make_calibration_bundle(phantom: Any, *, created_utc: str | None = None,
                            dist_coeffs: np.ndarray | None = None) -> Any:  # fmt: skip
    """A calibration bundle from the phantom's known camera: K, its lens distortion, T_base_cam, projection config.

    The projection reports the force the tool applies to the tissue (``negate``: the sim sensor reads
    the load on the tool), with the sensor axes equal to the tool axes (the sim's sensor frame).
    ``created_utc`` dates the bundle and its sections (default: now); a dataset passes its epoch so
    the bundle's bytes do not depend on when it was written.
    """
    from calibration.boards import BoardSpec
    from calibration.bundle import CalibrationBundle
    from calibration.handeye import HandEyeMethod, HandEyeResult
    from calibration.intrinsics import DistortionModel, IntrinsicsResult
    from calibration.projection import AxisMap, ProjectionConfig, ProjectionModel

    cfg = phantom.config
    rot, pos = phantom.camera_pose_world()
    t_base_cam = np.eye(4)
    t_base_cam[:3, :3], t_base_cam[:3, 3] = rot, pos
    dist = np.zeros(0) if dist_coeffs is None or not np.any(dist_coeffs) else np.asarray(dist_coeffs, float)
    intr = IntrinsicsResult(
        image_size=(cfg.width, cfg.height), camera_matrix=phantom.camera_matrix(), dist_coeffs=dist,
        distortion=DistortionModel.STANDARD if dist.size else DistortionModel.NONE, rms_px=0.0, view_names=(), view_rms_px=(), rejected=(), board=BoardSpec(),
    )  # fmt: skip
    ext = HandEyeResult(
        T_base_cam=t_base_cam, T_tool_board=np.eye(4), method=HandEyeMethod.SHAH, refined=False, n_poses=0,
        rotation_residual_deg=(), translation_residual_mm=(), reprojection_rms_px=math.nan,
    )  # fmt: skip
    proj = ProjectionConfig(
        sensor_axes=AxisMap(axes=("+x", "+y", "+z")), model=ProjectionModel.PERSPECTIVE, negate=True
    )
    bundle = CalibrationBundle.new(now=created_utc)
    for name, value in (("intrinsics", intr), ("extrinsics", ext), ("projection", proj)):
        bundle = bundle.with_section(name, value, now=bundle.created_utc)
    return replace(bundle, notes="sim: the phantom's known camera (sim.phantom camera_matrix / camera_pose_world), "
                                 "base frame = MuJoCo world frame; not estimated")  # fmt: skip


def environment_files(storage: Storage, env: Environment, phantom: dict[str, Any], *, folder: str,
                      created_utc: str, realism: str = "clean") -> dict[str, Any]:  # fmt: skip
    """Write the calibration bundle and organ mask of ``env`` under ``folder``; its manifest entry.

    ``realism`` is the camera's preset: its lens distortion goes into the bundle and bends the mask.
    """
    import cv2

    from sim.camera_realism import camera_realism
    from sim.phantom import Phantom, PhantomConfig

    lens = camera_realism(realism)
    dist = np.array([lens.k1, lens.k2, 0.0, 0.0, 0.0])
    ph = Phantom(PhantomConfig(**phantom), render=False)
    try:
        bundle = make_calibration_bundle(ph, created_utc=created_utc, dist_coeffs=dist)
        poly = organ_polygon_px(ph, dist_coeffs=dist)
    finally:
        ph.close()
    calibration, mask_file = f"{folder}/calibration.json", f"{folder}/organ_mask.png"
    storage.write_bytes(calibration, bundle.to_bytes())
    mask = np.zeros((int(phantom["height"]), int(phantom["width"])), np.uint8)
    cv2.fillPoly(mask, [np.round(poly).astype(np.int32)], 255)
    ok, png = cv2.imencode(".png", mask)
    assert ok, "PNG encoding of a uint8 mask cannot fail"
    storage.write_bytes(mask_file, png.tobytes())
    entry: dict[str, Any] = {
        "description": env.description,
        "phantom": phantom,
        "depth_scale": env.depth_scale,
        "calibration": calibration,
        "calibration_sha256": bundle.sha256,
        "calibration_source": "phantom known camera (intrinsics + extrinsics from sim.phantom, not estimated)",
        "organ_mask": mask_file,
        "organ_polygon_px": np.round(poly, 3).tolist(),
        "organ_mask_source": "slab top face (z = 25 mm, inset 2 mm) projected through the known camera",
        "camera_realism": {"preset": realism, **lens.to_mapping()},
    }
    if env.base is not None:
        entry |= {"base_environment": env.base, "sweep": dict(env.sweep)}
    return entry


def tool_geometry() -> dict[str, Any]:
    """The tool as the evaluator models it (capsule in the flange frame, tip, surface height)."""
    from sim.phantom import SLAB_TOP_M, TOOL_LENGTH_M

    return {
        "kind": "capsule",
        "radius_m": 0.005,
        "segment_tool_m": [[0.0, 0.0, 0.0], [0.0, 0.0, -0.150]],
        "tip_tool_m": [0.0, 0.0, -TOOL_LENGTH_M],
        "surface_z_m": SLAB_TOP_M,
        "note": "tool frame = flange frame of /arm/state (x, y, z mm; rx, ry, rz deg, extrinsic XYZ)",
    }
