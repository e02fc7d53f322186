"""Motion limits checked before any motion command leaves the host: workspace box, speed, acceleration."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.base import SafetyError


def tool_axis(rx: float, ry: float, rz: float) -> np.ndarray:
    """Tool z axis in the base frame for extrinsic XYZ Euler angles in degrees (R = Rz·Ry·Rx)."""
    ax, ay, az = (math.radians(a) for a in (rx, ry, rz))
    cx, sx, cy, sy, cz, sz = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay), math.cos(az), math.sin(az)
    # third column of Rz·Ry·Rx
    return np.array([cz * sy * cx + sz * sx, sz * sy * cx - cz * sx, cy * cx])


@dataclass(frozen=True, kw_only=True)
class MotionLimits:
    """Limits every motion command is checked against.

    :param workspace_min_mm, workspace_max_mm: axis-aligned box for the TCP position (base frame, mm).
    :param max_speed_mm_s: largest Cartesian speed accepted.
    :param max_acc_mm_s2: largest Cartesian acceleration accepted.
    :param max_tilt_deg: largest angle between the tool axis and the reference tool axis (the rod
        must stay near its poking direction).
    :param reference_rpy_deg: orientation whose tool axis is "untilted": (0, 0, 0) in the simulated
        phantom frame; a real Elfin base frame with the tool pointing down is (180, 0, 0).
    """

    workspace_min_mm: tuple[float, float, float] = (-60.0, -60.0, 160.0)
    workspace_max_mm: tuple[float, float, float] = (60.0, 60.0, 260.0)
    max_speed_mm_s: float = 100.0
    max_acc_mm_s2: float = 1000.0
    max_tilt_deg: float = 30.0
    reference_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for lo, hi, axis in zip(self.workspace_min_mm, self.workspace_max_mm, "xyz", strict=True):
            if lo >= hi:
                raise ValueError(f"workspace {axis}: min {lo} must be below max {hi}")
        if self.max_speed_mm_s <= 0 or self.max_acc_mm_s2 <= 0:
            raise ValueError("max_speed_mm_s and max_acc_mm_s2 must be > 0")

    def check_pose(self, pose: tuple[float, ...], *, what: str = "target") -> None:
        """Raise :class:`SafetyError` if ``pose`` (x, y, z mm, rx, ry, rz deg) is outside the workspace."""
        if len(pose) != 6:
            raise SafetyError(f"{what} pose needs 6 values (x, y, z, rx, ry, rz), got {len(pose)}")
        for value, lo, hi, axis in zip(pose[:3], self.workspace_min_mm, self.workspace_max_mm, "xyz", strict=True):
            if not lo <= value <= hi:
                raise SafetyError(f"{what} {axis}={value:.1f} mm is outside the workspace [{lo}, {hi}] mm")
        if not all(math.isfinite(v) for v in pose):
            raise SafetyError(f"{what} pose has a non-finite value: {tuple(pose)}")
        cos_tilt = float(np.clip(tool_axis(*pose[3:6]) @ tool_axis(*self.reference_rpy_deg), -1.0, 1.0))
        tilt = math.degrees(math.acos(cos_tilt))
        if tilt > self.max_tilt_deg:
            raise SafetyError(f"{what} orientation {tuple(round(v, 1) for v in pose[3:6])} deg tilts the tool "
                              f"{tilt:.1f} deg from {self.reference_rpy_deg}, over the limit {self.max_tilt_deg} deg")

    def check_motion(self, pose: tuple[float, ...], *, speed_mm_s: float, acc_mm_s2: float) -> None:
        """Check a move to ``pose`` at the given speed and acceleration."""
        self.check_pose(pose)
        if not 0 < speed_mm_s <= self.max_speed_mm_s:
            raise SafetyError(f"speed {speed_mm_s} mm/s is outside (0, {self.max_speed_mm_s}] mm/s")
        if not 0 < acc_mm_s2 <= self.max_acc_mm_s2:
            raise SafetyError(f"acceleration {acc_mm_s2} mm/s² is outside (0, {self.max_acc_mm_s2}] mm/s²")
