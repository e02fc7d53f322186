"""Where things are on the bench: the phantom's surface, the tool, the home pose, the arm's mount.

Part of the bench config (:mod:`rig.bench_config`, which re-exports :class:`BenchGeometry`); the arm's
mount and margins feed the preflight reach check (:mod:`rig.protocol.preflight`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["BenchGeometry"]


@dataclass(frozen=True, kw_only=True)
class BenchGeometry:
    """Where things are in the base frame (mm).

    :param surface_z_mm: height of the phantom's rest surface (the tool tip touches it there).
    :param tool_length_mm: flange to tool tip along the tool axis.
    :param home_pose: the parking pose (x, y, z mm; rx, ry, rz deg), hovering above the phantom.
    :param contact_region_mm: (x_min, x_max, y_min, y_max) where the tool may touch the phantom.
    :param arm_model: the arm's kinematics for the reach check: ``"elfin3"`` or ``"none"`` (no check).
    :param arm_base_pose: the arm base frame's pose in the bench frame (mm, deg); [0, 0, 0, 0, 0, 0]
        on a real Elfin bench, whose bench frame is the arm's base frame.
    :param arm_flange_rpy_deg: rotation from a bench pose's frame to the flange frame (deg):
        (0, 180, 0) for the sim phantom's poses (z up the rod), (0, 0, 0) on a real Elfin bench.
    :param reach_margins: what the reach check keeps from limits and singularities, as
        (name, value) pairs of :class:`drivers.elfin.reach.ReachMargins` fields (``joint_limit_deg``,
        ``wrist_deg``, ``elbow_deg``, ``shoulder_mm``); unnamed ones keep their defaults.
    """

    surface_z_mm: float = 25.0
    tool_length_mm: float = 155.0
    home_pose: tuple[float, float, float, float, float, float] = (0.0, 0.0, 185.0, 0.0, 0.0, 0.0)
    contact_region_mm: tuple[float, float, float, float] = (-35.0, 35.0, -35.0, 35.0)
    arm_model: str = "elfin3"
    arm_base_pose: tuple[float, float, float, float, float, float] = (-400.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    arm_flange_rpy_deg: tuple[float, float, float] = (0.0, 180.0, 0.0)
    reach_margins: tuple[tuple[str, float], ...] = ()

    def arm_mount(self) -> Any:
        """The :class:`drivers.elfin.reach.ArmMount` of the arm, or None when ``arm_model`` is ``"none"``."""
        if self.arm_model == "none":
            return None
        from drivers.elfin.reach import ArmMount

        return ArmMount(base_pose=self.arm_base_pose, flange_rpy_deg=self.arm_flange_rpy_deg)

    def margins(self) -> Any:
        """The :class:`drivers.elfin.reach.ReachMargins` the reach check keeps."""
        from drivers.elfin.reach import ReachMargins

        return ReachMargins(**dict(self.reach_margins))

    @property
    def contact_flange_z_mm(self) -> float:
        """Flange height at which the tool tip touches the rest surface."""
        return self.surface_z_mm + self.tool_length_mm
