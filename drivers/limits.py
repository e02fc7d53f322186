"""Motion limits checked before any motion command leaves the host: workspace box, speed, acceleration."""

from __future__ import annotations

from dataclasses import dataclass

from drivers.base import SafetyError


@dataclass(frozen=True, kw_only=True)
class MotionLimits:
    """Limits every motion command is checked against.

    :param workspace_min_mm, workspace_max_mm: axis-aligned box for the TCP position (base frame, mm).
    :param max_speed_mm_s: largest Cartesian speed accepted.
    :param max_acc_mm_s2: largest Cartesian acceleration accepted.
    :param max_tilt_deg: largest |rx|, |ry| accepted (the rod must stay near vertical on the phantom).
    """

    workspace_min_mm: tuple[float, float, float] = (-60.0, -60.0, 160.0)
    workspace_max_mm: tuple[float, float, float] = (60.0, 60.0, 260.0)
    max_speed_mm_s: float = 100.0
    max_acc_mm_s2: float = 1000.0
    max_tilt_deg: float = 30.0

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
        for value, axis in zip(pose[3:5], ("rx", "ry"), strict=True):
            if abs(value) > self.max_tilt_deg:
                raise SafetyError(f"{what} {axis}={value:.1f} deg exceeds the tilt limit {self.max_tilt_deg} deg")

    def check_motion(self, pose: tuple[float, ...], *, speed_mm_s: float, acc_mm_s2: float) -> None:
        """Check a move to ``pose`` at the given speed and acceleration."""
        self.check_pose(pose)
        if not 0 < speed_mm_s <= self.max_speed_mm_s:
            raise SafetyError(f"speed {speed_mm_s} mm/s is outside (0, {self.max_speed_mm_s}] mm/s")
        if not 0 < acc_mm_s2 <= self.max_acc_mm_s2:
            raise SafetyError(f"acceleration {acc_mm_s2} mm/s² is outside (0, {self.max_acc_mm_s2}] mm/s²")
