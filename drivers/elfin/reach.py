"""Where the Elfin 3 stands on the bench, and whether it can follow a path of bench poses.

The bench frame is the one protocols, limits and the sim's phantom use; the arm works in its own
base frame (:mod:`drivers.elfin.kinematics`). An :class:`ArmMount` maps one to the other: the
base's pose in the bench frame, and the fixed rotation from a bench pose's frame to the flange
frame (the sim phantom's poses name a frame whose z runs up the rod, the flange's z runs down it).
:func:`follow_path` walks straight segments in small steps, solving each step from the last one's
joints as the controller would, and refuses the first pose that leaves the reachable set or comes
within the stated margins of a joint limit or a singularity.

>>> mount = SIM_MOUNT
>>> joints = mount.joints((0.0, 0.0, 185.0, 0.0, 0.0, 0.0), seed_deg=READY_DEG)
>>> [round(v, 1) + 0.0 for v in joints]
[0.0, -20.2, 87.8, 0.0, 71.9, 0.0]
>>> [round(v, 6) + 0.0 for v in mount.pose(joints)]
[0.0, 0.0, 185.0, 0.0, 0.0, 0.0]
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from drivers.elfin.kinematics import (
    Margins,
    UnreachableError,
    forward,
    inverse,
    margins,
    matrix_to_pose,
    pose_to_matrix,
)

__all__ = [
    "READY_DEG",
    "SIM_MOUNT",
    "ArmMount",
    "PathStep",
    "ReachError",
    "ReachMargins",
    "follow_path",
]

Pose = tuple[float, float, float, float, float, float]
#: a posture on the branch the bench uses (shoulder towards the work, elbow up, wrist not flipped)
READY_DEG: tuple[float, ...] = (0.0, -20.0, 90.0, 0.0, 70.0, 0.0)


@dataclass(frozen=True, kw_only=True)
class ArmMount:
    """The arm's place on the bench.

    :param base_pose: pose of the arm's base frame in the bench frame (x, y, z mm; rx, ry, rz deg).
    :param flange_rpy_deg: rotation (extrinsic XYZ, deg) from a bench pose's frame to the flange
        frame: (0, 180, 0) for the sim phantom's poses (z up the rod), (0, 0, 0) when bench poses
        are flange poses (a real Elfin bench whose bench frame is the arm's base frame).
    """

    base_pose: Pose = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    flange_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name, n in (("base_pose", 6), ("flange_rpy_deg", 3)):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != n or not all(math.isfinite(v) for v in value):
                raise ValueError(f"ArmMount.{name}: expected {n} finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)

    @cached_property
    def _base(self) -> np.ndarray:
        return pose_to_matrix(self.base_pose)

    @cached_property
    def _base_inv(self) -> np.ndarray:
        return np.linalg.inv(self._base)

    @cached_property
    def _flange(self) -> np.ndarray:
        return pose_to_matrix((0.0, 0.0, 0.0, *self.flange_rpy_deg))

    @cached_property
    def _flange_inv(self) -> np.ndarray:
        return np.linalg.inv(self._flange)

    def to_base(self, pose: Sequence[float]) -> Pose:
        """The flange pose in the arm's base frame for a bench pose."""
        return matrix_to_pose(self._base_inv @ pose_to_matrix(pose) @ self._flange)

    def to_bench(self, flange_pose: Sequence[float]) -> Pose:
        """The bench pose of a flange pose given in the arm's base frame."""
        return matrix_to_pose(self._base @ pose_to_matrix(flange_pose) @ self._flange_inv)

    def joints(self, pose: Sequence[float], *, seed_deg: Sequence[float] | None = None) -> tuple[float, ...]:
        """J1..J6 (deg) for a bench pose, nearest ``seed_deg``; :class:`UnreachableError` if none."""
        return inverse(self.to_base(pose), seed_deg=seed_deg)

    def pose(self, joints_deg: Sequence[float]) -> Pose:
        """The bench pose at joints J1..J6 (deg)."""
        flange = forward(np.radians(np.asarray(joints_deg, dtype=float)))
        return matrix_to_pose(self._base @ flange @ self._flange_inv)


#: the default sim bench: the arm's base 400 mm to the phantom's −x side, on the same table
SIM_MOUNT = ArmMount(base_pose=(-400.0, 0.0, 0.0, 0.0, 0.0, 0.0), flange_rpy_deg=(0.0, 180.0, 0.0))


@dataclass(frozen=True, kw_only=True)
class ReachMargins:
    """The margins a path must keep (see :class:`~drivers.elfin.kinematics.Margins`).

    :param joint_limit_deg: from every joint limit; ``wrist_deg``: |J5| from 0; ``elbow_deg``: |J3|
        from 0 (stretched); ``shoulder_mm``: the wrist centre from the J1 axis;
        ``max_joint_step_deg``: the largest joint change between two path samples (a bigger one means
        the solution jumped branch: the path crosses a singularity).
    """

    joint_limit_deg: float = 5.0
    wrist_deg: float = 5.0
    elbow_deg: float = 5.0
    shoulder_mm: float = 50.0
    max_joint_step_deg: float = 10.0

    def violation(self, m: Margins) -> str | None:
        """Why ``m`` is too close, or None."""
        if m.joint_limit_deg < self.joint_limit_deg:
            return f"{m.limiting_joint} is {m.joint_limit_deg:.1f}° from its limit (margin {self.joint_limit_deg:g}°)"
        if m.wrist_deg < self.wrist_deg:
            return f"wrist singularity: J5 is {m.wrist_deg:.1f}° from 0 (margin {self.wrist_deg:g}°)"
        if m.elbow_deg < self.elbow_deg:
            return f"elbow singularity: J3 is {m.elbow_deg:.1f}° from stretched (margin {self.elbow_deg:g}°)"
        if m.shoulder_mm < self.shoulder_mm:
            return f"shoulder singularity: wrist {m.shoulder_mm:.0f} mm from the J1 axis (margin {self.shoulder_mm:g} mm)"
        return None


class ReachError(ValueError):
    """A path pose the arm cannot reach, or reaches too close to a limit or singularity."""

    def __init__(self, pose: Sequence[float], reason: str):
        self.pose, self.reason = tuple(float(v) for v in pose), reason
        shown = ", ".join(f"{v:.1f}" for v in self.pose[:3])
        super().__init__(f"pose ({shown}) mm: {reason}")


@dataclass(frozen=True, kw_only=True)
class PathStep:
    """One checked sample of a path: the bench pose, its joints (deg) and their margins."""

    pose: Pose
    joints_deg: tuple[float, ...]
    margins: Margins


def follow_path(
    mount: ArmMount,
    waypoints: Sequence[Sequence[float]],
    *,
    seed_deg: Sequence[float] = READY_DEG,
    limits: ReachMargins | None = None,
    step_mm: float = 2.0,
) -> list[PathStep]:
    """Check straight segments through ``waypoints`` (bench poses) sampled every ``step_mm``.

    The first waypoint is solved from ``seed_deg``, every later sample from the previous one's
    joints. Raises :class:`ReachError` for the first sample out of reach or inside the margins.
    """
    lim = limits or ReachMargins()
    points = [tuple(float(v) for v in w) for w in waypoints]
    samples: list[tuple[float, ...]] = [points[0]]
    for a, b in zip(points, points[1:], strict=False):
        n = max(1, math.ceil(math.dist(a[:3], b[:3]) / step_mm))
        samples += [tuple(a[k] + (b[k] - a[k]) * i / n for k in range(6)) for i in range(1, n + 1)]
    steps: list[PathStep] = []
    joints = tuple(seed_deg)
    for pose in samples:
        try:
            nxt = mount.joints(pose, seed_deg=joints)
        except UnreachableError as exc:
            raise ReachError(pose, f"out of reach ({exc.reason})") from None
        if steps and max(abs(x - y) for x, y in zip(nxt, joints, strict=True)) > lim.max_joint_step_deg:
            raise ReachError(pose, "the joints jump between path samples (a singularity or branch change)")
        joints = nxt
        m = margins(joints)
        why = lim.violation(m)
        if why is not None:
            raise ReachError(pose, why)
        steps.append(PathStep(pose=pose, joints_deg=joints, margins=m))  # type: ignore[arg-type]
    return steps
