"""F/T sensor bias and tool payload (mass, centre of mass) from static poses; gravity compensation.

Model, per static pose i with the sensor's orientation ``R_base_sensor_i`` known from the arm:

    f_i = m · g_i + b_f              (force, N)
    τ_i = (m·c) × g_i + b_t          (torque, N·m)
    g_i = R_base_sensor_iᵀ · g_base  (gravity in the sensor frame, m/s²)

Both are linear in the unknowns (m, b_f) and (m·c, b_t), so two small least-squares problems
give them; c = (m·c)/m. Hold each pose still and average a second of readings
(:func:`average_wrench`) before fitting.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from scipy.spatial.transform import Rotation

from calibration.errors import DegeneratePosesError, TooFewViewsError
from calibration.handeye import matrix_to_pose, pose_to_matrix

__all__ = [
    "PayloadConfig",
    "PayloadResult",
    "average_wrench",
    "compensate",
    "compensate_sample",
    "fit_payload",
    "payload_pose_sequence",
]

STANDARD_GRAVITY_M_S2 = 9.80665
S = TypeVar("S")


@dataclass(frozen=True, kw_only=True)
class PayloadConfig:
    """Fit settings.

    :param gravity_m_s2: local gravity magnitude, m/s².
    :param gravity_dir_base: unit direction of gravity in the robot base frame.
    :param min_poses: fewest static poses accepted (3 is the bare minimum; use 6 or more).
    :param min_spread_deg: gravity, seen from the sensor, must change direction by at least
        this much across the poses.
    :param min_condition: smallest/largest singular value of the scaled torque design matrix;
        below it the centre of mass is not determined.
    """

    gravity_m_s2: float = STANDARD_GRAVITY_M_S2
    gravity_dir_base: tuple[float, float, float] = (0.0, 0.0, -1.0)
    min_poses: int = 4
    min_spread_deg: float = 30.0
    min_condition: float = 0.05

    def __post_init__(self) -> None:
        if not 9.7 <= self.gravity_m_s2 <= 9.9:
            raise ValueError(
                f"PayloadConfig.gravity_m_s2 must be in [9.7, 9.9] m/s², got {self.gravity_m_s2!r}"
            )
        norm = float(np.linalg.norm(self.gravity_dir_base))
        if len(self.gravity_dir_base) != 3 or not abs(norm - 1.0) < 1e-6:
            raise ValueError(
                f"PayloadConfig.gravity_dir_base must be a unit 3-vector, got {self.gravity_dir_base!r}"
            )
        if not isinstance(self.min_poses, int) or self.min_poses < 3:
            raise ValueError(f"PayloadConfig.min_poses must be an int >= 3, got {self.min_poses!r}")
        if not 0 < self.min_spread_deg < 180:
            raise ValueError(
                f"PayloadConfig.min_spread_deg must be in (0, 180) deg, got {self.min_spread_deg!r}"
            )
        if not 0 <= self.min_condition < 1:
            raise ValueError(f"PayloadConfig.min_condition must be in [0, 1), got {self.min_condition!r}")


@dataclass(frozen=True, kw_only=True, eq=False)
class PayloadResult:
    """Fitted sensor bias and payload.

    :param mass_kg: payload below the sensor, kg. :param com_m: its centre of mass, sensor frame, m.
    :param force_bias_n: force offset, N. :param torque_bias_nm: torque offset, N·m.
    :param force_rms_n: fit residual RMS, N. :param torque_rms_nm: fit residual RMS, N·m.
    :param gravity_base_m_s2: gravity vector in the base frame used in the fit, m/s².
    """

    mass_kg: float
    com_m: np.ndarray
    force_bias_n: np.ndarray
    torque_bias_nm: np.ndarray
    force_rms_n: float
    torque_rms_nm: float
    n_poses: int
    gravity_base_m_s2: np.ndarray

    def summary(self) -> str:
        """One line for the CLI."""
        c = ", ".join(f"{v * 1e3:.1f}" for v in self.com_m)
        return (
            f"{self.n_poses} poses: mass {self.mass_kg:.4f} kg, CoM [{c}] mm, residual "
            f"{self.force_rms_n:.3f} N / {self.torque_rms_nm * 1e3:.2f} mN·m RMS"
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for the bundle file."""
        return {
            "mass_kg": self.mass_kg,
            "com_m": self.com_m.tolist(),
            "force_bias_n": self.force_bias_n.tolist(),
            "torque_bias_nm": self.torque_bias_nm.tolist(),
            "force_rms_n": self.force_rms_n,
            "torque_rms_nm": self.torque_rms_nm,
            "n_poses": self.n_poses,
            "gravity_base_m_s2": self.gravity_base_m_s2.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PayloadResult:
        """Inverse of :meth:`to_dict`."""
        vec = {k: np.array(data[k], float).reshape(3) for k in ("com_m", "force_bias_n", "torque_bias_nm")}
        return cls(
            mass_kg=float(data["mass_kg"]),
            force_rms_n=float(data["force_rms_n"]),
            torque_rms_nm=float(data["torque_rms_nm"]),
            n_poses=int(data["n_poses"]),
            gravity_base_m_s2=np.array(data["gravity_base_m_s2"], float).reshape(3),
            **vec,
        )


def average_wrench(force_n: np.ndarray, torque_nm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean of the readings of one static pose, each shape (N, 3) → (3,)."""
    force_n, torque_nm = np.asarray(force_n, float), np.asarray(torque_nm, float)
    if force_n.ndim != 2 or force_n.shape[1] != 3 or torque_nm.shape != force_n.shape or len(force_n) == 0:
        raise ValueError(f"readings must be two (N, 3) arrays, got {force_n.shape} and {torque_nm.shape}")
    return force_n.mean(axis=0), torque_nm.mean(axis=0)


def fit_payload(
    R_base_sensor: np.ndarray,
    force_n: np.ndarray,
    torque_nm: np.ndarray,
    *,
    config: PayloadConfig | None = None,
) -> PayloadResult:
    """Fit bias, mass and centre of mass by linear least squares (module docstring).

    :param R_base_sensor: sensor orientation per pose, shape (P, 3, 3).
    :param force_n: mean static force per pose, sensor frame, shape (P, 3), N.
    :param torque_nm: mean static torque per pose, sensor frame, shape (P, 3), N·m.
    """
    cfg = config or PayloadConfig()
    rot = np.asarray(R_base_sensor, float)
    force_n, torque_nm = np.asarray(force_n, float), np.asarray(torque_nm, float)
    p = rot.shape[0] if rot.ndim == 3 else 0
    if rot.shape != (p, 3, 3) or force_n.shape != (p, 3) or torque_nm.shape != (p, 3):
        raise ValueError(
            f"fit_payload wants R (P, 3, 3), force (P, 3), torque (P, 3); got {rot.shape}, "
            f"{force_n.shape}, {torque_nm.shape}"
        )
    if p < cfg.min_poses:
        raise TooFewViewsError(found=p, required=cfg.min_poses, what="F/T payload")
    g_base = cfg.gravity_m_s2 * np.asarray(cfg.gravity_dir_base, float)
    g = np.einsum("pji,j->pi", rot, g_base)  # Rᵀ g_base per pose
    _check_spread(g / cfg.gravity_m_s2, cfg)
    eye = np.broadcast_to(np.eye(3), (p, 3, 3))
    # force: f = m g + b_f  → [g | I] [m, b_f]
    a_f = np.concatenate([g[:, :, None], eye], axis=2).reshape(3 * p, 4)
    x_f, *_ = np.linalg.lstsq(a_f, force_n.reshape(-1), rcond=None)
    # torque: τ = (mc) × g + b_t = -[g]× (mc) + b_t
    a_t = np.concatenate([-_skew(g), eye], axis=2).reshape(3 * p, 6)
    x_t, *_ = np.linalg.lstsq(a_t, torque_nm.reshape(-1), rcond=None)
    mass = float(x_f[0])
    if mass <= 0:
        raise DegeneratePosesError(
            what="F/T payload",
            detail=f"fitted mass {mass:.4g} kg is not positive (check gravity_dir_base and the sensor axis map)",
            capture="readings with the tool held still at each pose, with the arm pose recorded at the same time",
        )
    r_f = a_f @ x_f - force_n.reshape(-1)
    r_t = a_t @ x_t - torque_nm.reshape(-1)
    return PayloadResult(
        mass_kg=mass,
        com_m=x_t[:3] / mass,
        force_bias_n=x_f[1:4],
        torque_bias_nm=x_t[3:6],
        force_rms_n=float(np.sqrt(np.mean(r_f**2))),
        torque_rms_nm=float(np.sqrt(np.mean(r_t**2))),
        n_poses=p,
        gravity_base_m_s2=g_base,
    )


def compensate(
    force_n: np.ndarray, torque_nm: np.ndarray, R_base_sensor: np.ndarray, payload: PayloadResult
) -> tuple[np.ndarray, np.ndarray]:
    """Remove bias and the payload's gravity load: what remains is the contact wrench.

    :param force_n: shape (3,) or (N, 3), sensor frame, N. :param torque_nm: same shape, N·m.
    :param R_base_sensor: shape (3, 3) or (N, 3, 3).
    :returns: compensated force (N) and torque (N·m), shapes as given.
    """
    force_n, torque_nm = np.asarray(force_n, float), np.asarray(torque_nm, float)
    g = np.einsum("...ji,j->...i", np.asarray(R_base_sensor, float), payload.gravity_base_m_s2)
    f_grav = payload.mass_kg * g
    t_grav = np.cross(payload.com_m, f_grav)
    return force_n - f_grav - payload.force_bias_n, torque_nm - t_grav - payload.torque_bias_nm


def compensate_sample(sample: S, R_base_sensor: np.ndarray, payload: PayloadResult) -> S:
    """A copy of a ``WrenchSample`` (same timestamps and seq) with gravity and bias removed."""
    force, torque = compensate(sample.force_n, sample.torque_nm, R_base_sensor, payload)  # type: ignore[attr-defined]
    return dataclasses.replace(
        sample, force_n=tuple(float(v) for v in force), torque_nm=tuple(float(v) for v in torque)
    )


def payload_pose_sequence(
    center: Sequence[float],
    *,
    n: int = 8,
    tilt_deg: float = 60.0,
    gravity_dir_base: Sequence[float] = (0.0, 0.0, -1.0),
    euler: str = "xyz",
) -> list[tuple[float, float, float, float, float, float]]:
    """Static arm poses for the payload fit: ``center`` then tilts round a cone (mm, deg).

    The tool turns by ``tilt_deg`` about axes perpendicular to gravity (as seen from the tool at
    ``center``), so gravity, seen from the sensor, sweeps a cone of that half-angle whatever the
    centre orientation. The TCP position stays at ``center``. Larger tilts pin the CoM better.
    """
    if n < 4:
        raise ValueError(f"payload_pose_sequence: n must be >= 4, got {n}")
    if not 10 <= tilt_deg <= 90:
        raise ValueError(f"payload_pose_sequence: tilt_deg must be in [10, 90], got {tilt_deg}")
    t0 = pose_to_matrix(center, euler=euler)
    g_tool = t0[:3, :3].T @ (np.asarray(gravity_dir_base, float) / np.linalg.norm(gravity_dir_base))
    e1 = np.cross(g_tool, [1.0, 0.0, 0.0] if abs(g_tool[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(g_tool, e1)
    poses = [matrix_to_pose(t0, euler=euler)]
    for k in range(n - 1):
        az = 2 * math.pi * k / (n - 1)
        tilt = Rotation.from_rotvec(math.radians(tilt_deg) * (math.cos(az) * e1 + math.sin(az) * e2))
        out = t0.copy()
        out[:3, :3] = t0[:3, :3] @ tilt.as_matrix()
        poses.append(matrix_to_pose(out, euler=euler))
    return poses


def _check_spread(g_unit: np.ndarray, cfg: PayloadConfig) -> None:
    cos = np.clip(g_unit @ g_unit.T, -1.0, 1.0)
    spread = float(np.degrees(np.arccos(cos.min())))
    if spread < cfg.min_spread_deg:
        raise DegeneratePosesError(
            what="F/T payload",
            detail=f"gravity seen from the sensor changes direction by only {spread:.1f}° across "
            f"{len(g_unit)} poses (need {cfg.min_spread_deg:g}°); mass and force bias are inseparable",
            capture="static poses with the tool tilted 45-90° in several directions "
            "(rig calibrate ft --print-poses gives a sequence)",
        )
    eye = np.broadcast_to(np.eye(3), (len(g_unit), 3, 3))
    s = np.linalg.svd(np.concatenate([-_skew(g_unit), eye], axis=2).reshape(-1, 6), compute_uv=False)
    if s[-1] / s[0] < cfg.min_condition:
        raise DegeneratePosesError(
            what="F/T payload",
            detail=f"the poses leave the centre of mass undetermined (condition {s[-1] / s[0]:.3f} < "
            f"{cfg.min_condition:g}): gravity, seen from the sensor, takes too few distinct directions",
            capture="at least three static poses tilted about different axes (not one tilt back and forth)",
        )


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices, (P, 3) → (P, 3, 3)."""
    z = np.zeros(len(v))
    x, y, w = v[:, 0], v[:, 1], v[:, 2]
    return np.stack([np.stack([z, -w, y], 1), np.stack([w, z, -x], 1), np.stack([-y, x, z], 1)], 1)
