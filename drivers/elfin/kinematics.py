"""Han's Elfin 3 kinematics: forward and inverse kinematics with joint limits and singularity margins.

Pure numpy, no I/O. The joint chain, the joint limits and the flange offset are the vendor's public
description of the arm: **hans-robot/elfin_robot, ``elfin_description/urdf/elfin3.urdf.xacro``,
commit 1a7847faf9bed872a3e2d737eb3792b20201e4be** (BSD-3-Clause), read on 2026-12-17. The chain is
kept exactly as published, including its rounded angles (``1.5708`` and ``3.1416`` rather than π/2
and π), so :func:`forward` matches any URDF consumer of that file (MuJoCo, KDL) to 1e-12 m.

Frames and units (the driver's convention, protocols.md §2): the *base frame* is the URDF's
``elfin_base`` link (z up through joint 1, at the base's mounting face); the *flange frame* is
``elfin_end_link``, 156.5 mm along joint 6 beyond the wrist centre, z pointing out of the flange.
Poses are ``(x, y, z)`` in mm and ``(rx, ry, rz)`` in degrees, extrinsic XYZ (R = Rz·Ry·Rx, the
same as :mod:`drivers.limits`); joints are J1..J6 in degrees, 0 = the URDF's zero (arm straight up).

Unverified (no public source shows it): that the controller's ``ReadActPos`` joint zeros and signs
equal the URDF's, and that its Rx/Ry/Rz use this Euler convention. Check both on the bench with
``rig arm state`` at two known postures before trusting joint values from a real controller.

The arm has no shoulder or elbow offset and a spherical wrist (joints 4, 5, 6 meet at one point),
so :func:`solutions` is closed-form (up to 8 branches: shoulder front/back × elbow × wrist flip),
each polished by Newton steps on the exact published chain. Singularities: the wrist when J5 = 0
(J4 ∥ J6), the elbow when J3 = 0 (arm stretched), the shoulder when the wrist centre is on the
J1 axis; :func:`margins` reports the distance to each and to every joint limit.

>>> q = inverse(forward_pose((0, 10, 20, 0, 30, 0)), seed_deg=(0, 10, 20, 0, 30, 0))
>>> [round(v, 6) for v in q]
[0.0, 10.0, 20.0, 0.0, 30.0, 0.0]
>>> [round(v, 1) + 0.0 for v in forward_pose((0, 0, 0, 0, 0, 0))]
[0.0, 0.0, 939.0, 0.0, 0.0, 0.0]
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ELFIN3",
    "FLANGE_OFFSET_M",
    "LOWER_RAD",
    "UPPER_RAD",
    "JointSpec",
    "Margins",
    "UnreachableError",
    "forward",
    "forward_pose",
    "inverse",
    "jacobian",
    "margins",
    "matrix_to_pose",
    "pose_to_matrix",
    "solutions",
]


@dataclass(frozen=True, kw_only=True)
class JointSpec:
    """One revolute joint of the URDF: its origin in the parent link, its limits (rad, rad/s)."""

    name: str
    origin_xyz_m: tuple[float, float, float]
    origin_rpy_rad: tuple[float, float, float]
    lower_rad: float
    upper_rad: float
    velocity_rad_s: float


#: the published chain, elfin3.urdf.xacro @ 1a7847fa: every joint turns about its own z axis
ELFIN3: tuple[JointSpec, ...] = (
    JointSpec(name="J1", origin_xyz_m=(0, 0, 0.1925), origin_rpy_rad=(0, 0, 0),
              lower_rad=-3.14, upper_rad=3.14, velocity_rad_s=1.57),
    JointSpec(name="J2", origin_xyz_m=(0, 0, 0), origin_rpy_rad=(1.5708, 0, 0),
              lower_rad=-2.35, upper_rad=2.35, velocity_rad_s=1.57),
    JointSpec(name="J3", origin_xyz_m=(0, 0.266, 0), origin_rpy_rad=(3.1416, 0, 1.5708),
              lower_rad=-2.61, upper_rad=2.61, velocity_rad_s=1.57),
    JointSpec(name="J4", origin_xyz_m=(0, 0, 0), origin_rpy_rad=(1.5708, 0, 1.5708),
              lower_rad=-3.14, upper_rad=3.14, velocity_rad_s=1.57),
    JointSpec(name="J5", origin_xyz_m=(0, 0, 0.324), origin_rpy_rad=(-1.5708, 0, 0),
              lower_rad=-2.56, upper_rad=2.56, velocity_rad_s=1.57),
    JointSpec(name="J6", origin_xyz_m=(0, 0, 0), origin_rpy_rad=(1.5708, 0, 0),
              lower_rad=-3.14, upper_rad=3.14, velocity_rad_s=1.57),
)  # fmt: skip
#: ``elfin_end_joint``: the flange, along joint 6 from the wrist centre (m)
FLANGE_OFFSET_M = 0.1565
SHOULDER_HEIGHT_M, UPPER_ARM_M, FOREARM_M = 0.1925, 0.266, 0.324
LOWER_RAD = np.array([j.lower_rad for j in ELFIN3])
UPPER_RAD = np.array([j.upper_rad for j in ELFIN3])


class UnreachableError(ValueError):
    """No joint solution within the joint limits reaches the pose."""

    def __init__(self, pose: Sequence[float], reason: str):
        self.pose, self.reason = tuple(float(v) for v in pose), reason
        shown = ", ".join(f"{v:.1f}" for v in self.pose)
        super().__init__(f"Elfin 3 cannot reach ({shown}): {reason}")


# --------------------------------------------------------------------------- rotations


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    """URDF / extrinsic XYZ rotation: Rz(y)·Ry(p)·Rx(r)."""
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])  # fmt: skip


def _rz(q: float) -> np.ndarray:
    c, s = math.cos(q), math.sin(q)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pose_to_matrix(pose: Sequence[float]) -> np.ndarray:
    """4×4 transform (m) of a pose ``(x, y, z mm, rx, ry, rz deg)``, R = Rz·Ry·Rx."""
    x, y, z, rx, ry, rz = (float(v) for v in pose)
    t = np.eye(4)
    t[:3, :3] = _rpy(math.radians(rx), math.radians(ry), math.radians(rz))
    t[:3, 3] = (x / 1000.0, y / 1000.0, z / 1000.0)
    return t


def matrix_to_pose(t: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """Inverse of :func:`pose_to_matrix`; at ry = ±90° the whole yaw goes into rz (rx = 0)."""
    r = t[:3, :3]
    ry = math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0]))
    if math.hypot(r[0, 0], r[1, 0]) < 1e-12:
        rx, rz = 0.0, math.atan2(-r[0, 1], r[1, 1])
    else:
        rx, rz = math.atan2(r[2, 1], r[2, 2]), math.atan2(r[1, 0], r[0, 0])
    x, y, z = (float(v) * 1000.0 for v in t[:3, 3])
    return (x, y, z, math.degrees(rx), math.degrees(ry), math.degrees(rz))


def _fixed4(j: JointSpec) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = _rpy(*j.origin_rpy_rad)
    t[:3, 3] = j.origin_xyz_m
    return t


_FIXED4 = tuple(_fixed4(j) for j in ELFIN3)
_FLANGE4 = np.eye(4)
_FLANGE4[2, 3] = FLANGE_OFFSET_M


# --------------------------------------------------------------------------- forward


def _frames(q: np.ndarray) -> list[np.ndarray]:
    """The frame of every joint after its rotation (4×4, base frame, m), then the flange."""
    t = np.eye(4)
    out = []
    for fixed, qi in zip(_FIXED4, q, strict=True):
        c, s = math.cos(qi), math.sin(qi)
        t = t @ fixed
        t[:, :2] = t[:, :2] @ np.array([[c, -s], [s, c]])  # right-multiplying by Rz(q) mixes columns x, y
        out.append(t)
    out.append(t @ _FLANGE4)
    return out


def forward(q_rad: Sequence[float]) -> np.ndarray:
    """Flange transform in the base frame (4×4, m) at joint angles ``q_rad`` (6, rad)."""
    return _frames(np.asarray(q_rad, dtype=float))[-1]


def forward_pose(joints_deg: Sequence[float]) -> tuple[float, float, float, float, float, float]:
    """Flange pose ``(x, y, z mm, rx, ry, rz deg)`` at joints J1..J6 in degrees."""
    return matrix_to_pose(forward(np.radians(np.asarray(joints_deg, dtype=float))))


def jacobian(q_rad: Sequence[float]) -> np.ndarray:
    """Geometric Jacobian (6×6) of the flange: rows vx, vy, vz (m/rad), wx, wy, wz (1), base frame."""
    frames = _frames(np.asarray(q_rad, dtype=float))
    stack = np.array(frames[:6])  # (6, 4, 4)
    axes, origins = stack[:, :3, 2], stack[:, :3, 3]
    r = frames[-1][:3, 3] - origins
    jac = np.empty((6, 6))
    jac[0] = axes[:, 1] * r[:, 2] - axes[:, 2] * r[:, 1]  # axis × (p − origin), one row per component
    jac[1] = axes[:, 2] * r[:, 0] - axes[:, 0] * r[:, 2]
    jac[2] = axes[:, 0] * r[:, 1] - axes[:, 1] * r[:, 0]
    jac[3:] = axes.T
    return jac


# --------------------------------------------------------------------------- inverse


def _error(t_now: np.ndarray, t_goal: np.ndarray) -> np.ndarray:
    """6-vector (m, rad) that takes ``t_now`` to ``t_goal`` (position, then axis·angle, base frame)."""
    dr = t_goal[:3, :3] @ t_now[:3, :3].T
    angle = math.acos(max(-1.0, min(1.0, (np.trace(dr) - 1.0) / 2.0)))
    vee = np.array([dr[2, 1] - dr[1, 2], dr[0, 2] - dr[2, 0], dr[1, 0] - dr[0, 1]])
    rot = vee * (0.5 if angle < 1e-9 else angle / (2.0 * math.sin(angle)))
    return np.concatenate([t_goal[:3, 3] - t_now[:3, 3], rot])


def _polish(q: np.ndarray, goal: np.ndarray, iterations: int = 8) -> np.ndarray:
    """Newton steps on the exact chain (the closed form assumes exact right angles)."""
    for _ in range(iterations):
        err = _error(forward(q), goal)
        if np.max(np.abs(err)) < 1e-12:
            break
        try:
            q = q + np.linalg.solve(jacobian(q), err)
        except np.linalg.LinAlgError:  # exactly singular: the least-squares step
            q = q + np.linalg.lstsq(jacobian(q), err, rcond=None)[0]
    return q


def _track(seed: np.ndarray, goal: np.ndarray, tol: float) -> np.ndarray | None:
    """Newton from ``seed`` with one Jacobian (the goal is near): the solution, or None if it strays."""
    q, jac = seed.copy(), None
    for _ in range(6):
        err = _error(forward(q), goal)
        if np.max(np.abs(err)) <= tol:
            if np.max(np.abs(q - seed)) > _TRACK_RAD or np.any(q < LOWER_RAD) or np.any(q > UPPER_RAD):
                return None
            return q
        if jac is None:
            jac = jacobian(q)
        try:
            q = q + np.linalg.solve(jac, err)
        except np.linalg.LinAlgError:
            return None
    return None


def _wrap(q: np.ndarray) -> np.ndarray:
    return (q + math.pi) % (2.0 * math.pi) - math.pi


def _closed_form(goal: np.ndarray, hint_q4: float) -> list[np.ndarray]:
    """Every branch of the ideal geometry (exact right angles), limits not applied."""
    r = goal[:3, :3]
    w = goal[:3, 3] - FLANGE_OFFSET_M * r[:, 2]  # wrist centre
    rho = math.hypot(w[0], w[1])
    v = w[2] - SHOULDER_HEIGHT_M
    a2, a3 = UPPER_ARM_M, FOREARM_M
    out = []
    base_angle = math.atan2(w[1], w[0]) if rho > 1e-12 else 0.0
    for q1, u in ((base_angle, rho), (base_angle + math.pi, -rho)):
        # after J1 the arm plane is x'z; J2 > 0 leans the upper arm towards -x', J3 > 0 folds back to +x'
        cos3 = (u * u + v * v - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
        if abs(cos3) > 1.0 + 1e-12:
            continue
        for sign in (1.0, -1.0):
            q3 = sign * math.acos(max(-1.0, min(1.0, cos3)))
            phi2 = math.atan2(u, v) - math.atan2(a3 * math.sin(q3), a2 + a3 * math.cos(q3))
            q2 = -phi2
            frame3 = _frames(np.array([q1, q2, q3, 0.0, 0.0, 0.0]))[2]
            m = _IDEAL_A.T @ frame3[:3, :3].T @ r  # = Rz(q4)·Ry(q5)·Rz(q6)
            s5 = math.hypot(m[0, 2], m[1, 2])
            for flip in (1.0, -1.0):
                q5 = math.atan2(flip * s5, m[2, 2])
                if s5 < 1e-9:  # wrist singular: only q4 + q6 (or q4 − q6) is fixed; keep q4
                    q4 = hint_q4
                    q6 = math.atan2(m[1, 0], m[0, 0]) - q4  # J5 = ±180° is outside its limits
                else:
                    q4 = math.atan2(flip * m[1, 2], flip * m[0, 2])
                    q6 = math.atan2(flip * m[2, 1], -flip * m[2, 0])
                out.append(np.array([q1, q2, q3, q4, q5, q6]))
    return out


#: largest joint change accepted from Newton tracking before the closed form is asked instead
_TRACK_RAD = math.radians(20.0)
_IDEAL_A = _rpy(math.pi / 2, 0.0, math.pi / 2)  # joint 4's fixed rotation, exact


def _accept(q: np.ndarray, goal: np.ndarray, tol: float) -> np.ndarray | None:
    """The polished, wrapped branch if it is within the limits and reaches ``goal``; else None."""
    q = _wrap(_polish(q, goal))
    if np.any(q < LOWER_RAD) or np.any(q > UPPER_RAD):
        return None
    if np.max(np.abs(_error(forward(q), goal))) > tol:
        return None
    return q


def solutions(goal: np.ndarray, *, hint_q4: float = 0.0, tol: float = 1e-9) -> list[np.ndarray]:
    """Every joint solution (rad) within the joint limits that reaches the flange transform ``goal``.

    :param goal: 4×4 flange transform in the base frame (m).
    :param hint_q4: J4 to keep at a wrist singularity (where only J4 + J6 is determined).
    :param tol: largest accepted residual, m and rad.
    """
    found: list[np.ndarray] = []
    for q in _closed_form(goal, hint_q4):
        q = _accept(q, goal, tol)
        if q is not None and all(np.max(np.abs(q - f)) > 1e-7 for f in found):
            found.append(q)
    return found


def inverse(
    pose: Sequence[float], *, seed_deg: Sequence[float] | None = None, tol: float = 1e-9
) -> tuple[float, ...]:
    """Joints J1..J6 (deg) within the limits that put the flange at ``pose`` (mm, deg), nearest the seed.

    ``seed_deg`` is the arm's current joints (so a stream of nearby poses gives a continuous
    joint path); without one the solution nearest the all-zero posture is taken. Raises
    :class:`UnreachableError` when no branch reaches the pose within the limits.
    """
    goal = pose_to_matrix(pose)
    seed = np.radians(np.asarray(seed_deg, dtype=float)) if seed_deg is not None else np.zeros(6)
    if seed_deg is not None:  # a nearby pose (a servo stream): Newton from the seed stays on its branch
        tracked = _track(seed, goal, tol)
        if tracked is not None:
            return tuple(float(v) for v in np.degrees(tracked))
    branches = sorted(_closed_form(goal, float(seed[3])), key=lambda q: float(np.sum(_wrap(q - seed) ** 2)))
    for q in branches:  # nearest first; polish only until one is accepted
        best = _accept(q, goal, tol)
        if best is not None:
            return tuple(float(v) for v in np.degrees(best))
    w = goal[:3, 3] - FLANGE_OFFSET_M * goal[:3, 2]
    reach = math.hypot(math.hypot(w[0], w[1]), w[2] - SHOULDER_HEIGHT_M)
    lo, hi = abs(FOREARM_M - UPPER_ARM_M), UPPER_ARM_M + FOREARM_M
    if not lo <= reach <= hi:
        why = f"wrist centre {reach * 1000:.1f} mm from the shoulder, outside [{lo * 1000:.0f}, {hi * 1000:.0f}] mm"
    else:
        why = "every solution breaks a joint limit"
    raise UnreachableError(pose, why)


# --------------------------------------------------------------------------- margins


@dataclass(frozen=True, kw_only=True)
class Margins:
    """How far a posture is from the joint limits and from each singularity.

    :param joint_limit_deg: smallest distance of any joint to its nearer limit; ``limiting_joint``: which.
    :param wrist_deg: |J5| from 0 (J4 ∥ J6); ``elbow_deg``: |J3| from 0 (arm stretched);
    :param shoulder_mm: wrist centre's distance from the J1 axis.
    :param sigma_min: smallest singular value of the Jacobian (m/rad and 1/rad rows mixed; 0 = singular).
    """

    joint_limit_deg: float
    limiting_joint: str
    wrist_deg: float
    elbow_deg: float
    shoulder_mm: float
    sigma_min: float


def margins(joints_deg: Sequence[float]) -> Margins:
    """Joint-limit and singularity margins of a posture (J1..J6 in degrees)."""
    q = np.radians(np.asarray(joints_deg, dtype=float))
    room = np.minimum(q - LOWER_RAD, UPPER_RAD - q)
    i = int(np.argmin(room))
    frames = _frames(q)
    w = frames[4][:3, 3]  # joint 5's frame origin is the wrist centre

    def off_zero(a: float) -> float:
        a = abs(math.degrees(_wrap(np.array([a]))[0]))
        return min(a, 180.0 - a)

    return Margins(
        joint_limit_deg=float(math.degrees(room[i])),
        limiting_joint=ELFIN3[i].name,
        wrist_deg=off_zero(float(q[4])),
        elbow_deg=off_zero(float(q[2])),
        shoulder_mm=float(math.hypot(w[0], w[1]) * 1000.0),
        sigma_min=float(np.linalg.svd(jacobian(q), compute_uv=False)[-1]),
    )
