"""Calibration of the bench: camera intrinsics, camera↔base extrinsics, F/T payload, force projection.

The names below load their submodule on first use, so ``import calibration`` stays light (no
OpenCV until a calibration function is touched).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "BoardKind": "boards",
    "BoardSpec": "boards",
    "Detection": "boards",
    "detect_board": "boards",
    "render_board": "boards",
    "DistortionModel": "intrinsics",
    "IntrinsicsConfig": "intrinsics",
    "IntrinsicsResult": "intrinsics",
    "calibrate_images": "intrinsics",
    "calibrate_detections": "intrinsics",
    "load_images": "intrinsics",
    "HandEyeConfig": "handeye",
    "HandEyeMethod": "handeye",
    "HandEyeResult": "handeye",
    "calibrate_handeye": "handeye",
    "calibrate_handeye_views": "handeye",
    "pose_sequence": "handeye",
    "pose_to_matrix": "handeye",
    "matrix_to_pose": "handeye",
    "PayloadConfig": "ft_payload",
    "PayloadResult": "ft_payload",
    "fit_payload": "ft_payload",
    "compensate": "ft_payload",
    "compensate_sample": "ft_payload",
    "payload_pose_sequence": "ft_payload",
    "AxisMap": "projection",
    "ImageForce": "projection",
    "ProjectionConfig": "projection",
    "ProjectionModel": "projection",
    "contact_from_point": "projection",
    "force_to_camera": "projection",
    "image_force": "projection",
    "CalibrationBundle": "bundle",
    "BundleCheck": "bundle",
    "attachment": "bundle",
    "check_bundle": "bundle",
    "CalibrationError": "errors",
    "BoardNotFoundError": "errors",
    "TooFewViewsError": "errors",
    "DegeneratePosesError": "errors",
    "BundleError": "errors",
    "MissingBundleError": "errors",
    "StaleBundleError": "errors",
    "BundleIntegrityError": "errors",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'calibration' has no attribute {name!r}")
    return getattr(importlib.import_module(f"calibration.{module}"), name)


def __dir__() -> list[str]:
    return __all__
