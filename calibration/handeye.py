"""Camera ↔ robot-base extrinsics, camera fixed and board on the tool (eye-to-hand).

Unknowns: ``T_base_cam`` (the camera in the robot base, what force projection needs) and
``T_tool_board`` (where the board sits on the tool). Per pose i the arm reports ``T_base_tool_i``
and PnP gives ``T_cam_board_i``; ``T_base_tool_i @ T_tool_board = T_base_cam @ T_cam_board_i``
(the AX = ZB form of OpenCV's ``calibrateRobotWorldHandEye``). The closed-form solution is then
refined on the board corners' reprojection error with the intrinsics held fixed.

Poses are 4×4 matrices ``T_a_b`` (points in b → a), metres. Arm poses cross the API as
(x, y, z mm, rx, ry, rz deg) through :func:`pose_to_matrix`, whose Euler convention is a parameter
(Han's Elfin: ``"xyz"`` extrinsic, i.e. R = Rz·Ry·Rx).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from calibration.boards import BoardKind, Detection
from calibration.errors import CalibrationError, DegeneratePosesError, TooFewViewsError
from calibration.intrinsics import IntrinsicsResult

__all__ = [
    "HandEyeConfig",
    "HandEyeMethod",
    "HandEyeResult",
    "board_pose",
    "calibrate_handeye",
    "calibrate_handeye_views",
    "check_pose_spread",
    "matrix_to_pose",
    "pose_sequence",
    "pose_to_matrix",
]

ArmPose = tuple[float, float, float, float, float, float]


class HandEyeMethod(StrEnum):
    """Closed-form solver: robot-world (shah, li) or classic hand-eye (tsai, park, ...)."""

    SHAH = "shah"
    LI = "li"
    TSAI = "tsai"
    PARK = "park"
    HORAUD = "horaud"
    ANDREFF = "andreff"
    DANIILIDIS = "daniilidis"


_ROBOT_WORLD = {
    HandEyeMethod.SHAH: cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    HandEyeMethod.LI: cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI,
}
_HAND_EYE = {
    HandEyeMethod.TSAI: cv2.CALIB_HAND_EYE_TSAI,
    HandEyeMethod.PARK: cv2.CALIB_HAND_EYE_PARK,
    HandEyeMethod.HORAUD: cv2.CALIB_HAND_EYE_HORAUD,
    HandEyeMethod.ANDREFF: cv2.CALIB_HAND_EYE_ANDREFF,
    HandEyeMethod.DANIILIDIS: cv2.CALIB_HAND_EYE_DANIILIDIS,
}


@dataclass(frozen=True, kw_only=True)
class HandEyeConfig:
    """Solver settings and the degeneracy limits.

    :param method: closed-form solver.
    :param refine: then refine both transforms on the corners' reprojection error (views only).
        This trusts the arm's reported translations as much as the pixels: it helps when the
        arm is accurate to a few hundredths of a millimetre and the images are noisy; with
        ~0.1 mm arm error the closed form's rotation (solved from rotations alone) is better.
    :param min_poses: fewest poses accepted.
    :param min_rotation_deg: the tool orientations must differ by at least this much.
    :param min_axis_spread: second/first singular value of the relative rotation axes; below it
        all rotations are about one axis and the solution is not unique.
    """

    method: HandEyeMethod = HandEyeMethod.SHAH
    refine: bool = False
    min_poses: int = 6
    min_rotation_deg: float = 10.0
    min_axis_spread: float = 0.15

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "method", HandEyeMethod(self.method))
        except ValueError:
            allowed = ", ".join(m.value for m in HandEyeMethod)
            raise ValueError(
                f"HandEyeConfig.method must be one of {{{allowed}}}, got {self.method!r}"
            ) from None
        if not isinstance(self.min_poses, int) or self.min_poses < 3:
            raise ValueError(f"HandEyeConfig.min_poses must be an int >= 3, got {self.min_poses!r}")
        if not self.min_rotation_deg > 0:
            raise ValueError(f"HandEyeConfig.min_rotation_deg must be > 0 deg, got {self.min_rotation_deg!r}")
        if not 0 <= self.min_axis_spread < 1:
            raise ValueError(f"HandEyeConfig.min_axis_spread must be in [0, 1), got {self.min_axis_spread!r}")


@dataclass(frozen=True, kw_only=True, eq=False)
class HandEyeResult:
    """Camera pose in the robot base and board pose on the tool, with residuals.

    :param T_base_cam: OpenCV camera frame in the base, shape (4, 4), m.
    :param T_tool_board: board frame in the tool frame, shape (4, 4), m.
    :param rotation_residual_deg: per pose, angle of the loop ``T_base_cam·T_cam_board`` vs
        ``T_base_tool·T_tool_board``, deg. :param translation_residual_mm: the same loop, mm.
    :param reprojection_rms_px: RMS of the board corners through the fitted chain (NaN for poses-only).
    """

    T_base_cam: np.ndarray
    T_tool_board: np.ndarray
    method: HandEyeMethod
    refined: bool
    n_poses: int
    rotation_residual_deg: tuple[float, ...]
    translation_residual_mm: tuple[float, ...]
    reprojection_rms_px: float

    @property
    def T_cam_base(self) -> np.ndarray:
        """The base in the camera frame (inverse of ``T_base_cam``), (4, 4)."""
        return np.linalg.inv(self.T_base_cam)

    def summary(self) -> str:
        """One line for the CLI."""
        r, t = np.array(self.rotation_residual_deg), np.array(self.translation_residual_mm)
        return (
            f"{self.n_poses} poses, {self.method.value}{' + refine' if self.refined else ''}: rotation residual "
            f"rms {_rms(r):.3f}° (max {r.max():.3f}°), translation rms {_rms(t):.2f} mm (max {t.max():.2f} mm), "
            f"reprojection {self.reprojection_rms_px:.3f} px"
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for the bundle file."""
        return {
            "T_base_cam": self.T_base_cam.tolist(),
            "T_tool_board": self.T_tool_board.tolist(),
            "method": self.method.value,
            "refined": self.refined,
            "n_poses": self.n_poses,
            "rotation_residual_deg": list(self.rotation_residual_deg),
            "translation_residual_mm": list(self.translation_residual_mm),
            "reprojection_rms_px": None if math.isnan(self.reprojection_rms_px) else self.reprojection_rms_px,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> HandEyeResult:
        """Inverse of :meth:`to_dict`."""
        rms = data["reprojection_rms_px"]
        return cls(
            T_base_cam=_check_pose(np.array(data["T_base_cam"], float), "extrinsics.T_base_cam"),
            T_tool_board=_check_pose(np.array(data["T_tool_board"], float), "extrinsics.T_tool_board"),
            method=HandEyeMethod(data["method"]),
            refined=bool(data["refined"]),
            n_poses=int(data["n_poses"]),
            rotation_residual_deg=tuple(float(v) for v in data["rotation_residual_deg"]),
            translation_residual_mm=tuple(float(v) for v in data["translation_residual_mm"]),
            reprojection_rms_px=math.nan if rms is None else float(rms),
        )


# --------------------------------------------------------------------------- arm poses


def pose_to_matrix(pose: Sequence[float], *, euler: str = "xyz") -> np.ndarray:
    """Arm pose (x, y, z mm, rx, ry, rz deg) → 4×4 in metres; ``euler`` is a scipy sequence."""
    if len(pose) != 6:
        raise ValueError(f"arm pose must have 6 values (x, y, z mm, rx, ry, rz deg), got {len(pose)}")
    out = np.eye(4)
    out[:3, :3] = Rotation.from_euler(euler, pose[3:], degrees=True).as_matrix()
    out[:3, 3] = np.asarray(pose[:3], float) / 1000.0
    return out


def matrix_to_pose(matrix: np.ndarray, *, euler: str = "xyz") -> ArmPose:
    """Inverse of :func:`pose_to_matrix`."""
    angles = Rotation.from_matrix(matrix[:3, :3]).as_euler(euler, degrees=True)
    x, y, z = (float(v) * 1000.0 for v in matrix[:3, 3])
    return (x, y, z, float(angles[0]), float(angles[1]), float(angles[2]))


def pose_sequence(
    center: Sequence[float],
    *,
    n: int = 12,
    tilt_deg: float = 25.0,
    spin_deg: float = 30.0,
    shift_mm: float = 30.0,
    pivot_mm: Sequence[float] = (0.0, 0.0, 80.0),
    seed: int = 0,
    euler: str = "xyz",
) -> list[ArmPose]:
    """Arm poses for hand-eye capture around ``center`` (a pose where the board is in view).

    The tool tilts about axes spread round its own x-y plane (golden-angle spiral, alternating
    full and half ``tilt_deg``) and spins about its z by up to ``spin_deg``, turning about a
    pivot ``pivot_mm`` in the tool frame (put it near the board centre so the board stays in
    view), and the pivot shifts by up to ``shift_mm``. Seeded, so a rerun repeats the sequence.
    """
    if n < 3:
        raise ValueError(f"pose_sequence: n must be >= 3, got {n}")
    if not 0 < tilt_deg <= 60:
        raise ValueError(f"pose_sequence: tilt_deg must be in (0, 60], got {tilt_deg}")
    rng = np.random.default_rng(seed)
    t_center = pose_to_matrix(center, euler=euler)
    pivot_tool = np.asarray(pivot_mm, float) / 1000.0
    pivot_base = t_center[:3, :3] @ pivot_tool + t_center[:3, 3]
    golden = math.pi * (3.0 - math.sqrt(5.0))
    poses = []
    for i in range(n):
        axis = np.array([math.cos(i * golden), math.sin(i * golden), 0.0])
        tilt = math.radians(tilt_deg * (1.0 if i % 2 == 0 else 0.5))
        spin = math.radians(spin_deg * rng.uniform(-1.0, 1.0))
        r_local = Rotation.from_rotvec(tilt * axis) * Rotation.from_rotvec([0.0, 0.0, spin])
        r = t_center[:3, :3] @ r_local.as_matrix()
        shift = rng.uniform(-1.0, 1.0, 3) * shift_mm / 1000.0
        out = np.eye(4)
        out[:3, :3] = r
        out[:3, 3] = pivot_base + shift - r @ pivot_tool
        poses.append(matrix_to_pose(out, euler=euler))
    return poses


# --------------------------------------------------------------------------- solving


def board_pose(detection: Detection, intrinsics: IntrinsicsResult) -> tuple[np.ndarray, float]:
    """PnP pose ``T_cam_board`` (4, 4) of one detected board, and its RMS reprojection error (px)."""
    obj = detection.object_points.astype(np.float64)
    img = detection.image_points.astype(np.float64)
    k, dist = intrinsics.camera_matrix, intrinsics.dist_coeffs
    ok, rvec, tvec = cv2.solvePnP(obj, img, k, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("PnP failed on a detected board; recapture that view with the board flatter")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, dist)
    rms = math.sqrt(float(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    pose = np.eye(4)
    pose[:3, :3] = cv2.Rodrigues(rvec)[0]
    pose[:3, 3] = tvec.reshape(3)
    return pose, rms


def calibrate_handeye(
    T_base_tool: Sequence[np.ndarray],
    T_cam_board: Sequence[np.ndarray],
    *,
    config: HandEyeConfig | None = None,
) -> HandEyeResult:
    """Closed-form eye-to-hand solve from paired poses (no refinement: that needs the corners)."""
    cfg = config or HandEyeConfig()
    a = [_check_pose(np.asarray(t, float), "T_base_tool") for t in T_base_tool]
    b = [_check_pose(np.asarray(t, float), "T_cam_board") for t in T_cam_board]
    if len(a) != len(b):
        raise ValueError(f"calibrate_handeye: {len(a)} arm poses but {len(b)} board poses")
    check_pose_spread(a, config=cfg)
    t_base_cam, t_tool_board = _closed_form(a, b, cfg.method)
    rot, trans = _loop_residuals(a, b, t_base_cam, t_tool_board)
    return HandEyeResult(
        T_base_cam=t_base_cam,
        T_tool_board=t_tool_board,
        method=cfg.method,
        refined=False,
        n_poses=len(a),
        rotation_residual_deg=rot,
        translation_residual_mm=trans,
        reprojection_rms_px=math.nan,
    )


def calibrate_handeye_views(
    views: Sequence[tuple[Detection, np.ndarray]],
    *,
    intrinsics: IntrinsicsResult,
    config: HandEyeConfig | None = None,
) -> HandEyeResult:
    """Solve from (board detection, ``T_base_tool``) pairs: PnP, closed form, then reprojection refine."""
    cfg = config or HandEyeConfig()
    if intrinsics.board.kind is BoardKind.CHESSBOARD:
        raise CalibrationError(
            "extrinsics need a ChArUco board: a plain chessboard's corner order can flip by 180° "
            "between views; print a ChArUco board and capture again"
        )
    if len(views) < cfg.min_poses:
        raise TooFewViewsError(found=len(views), required=cfg.min_poses, what="extrinsics")
    arm = [_check_pose(np.asarray(t, float), "T_base_tool") for _, t in views]
    check_pose_spread(arm, config=cfg)
    cam = [board_pose(d, intrinsics)[0] for d, _ in views]
    t_base_cam, t_tool_board = _closed_form(arm, cam, cfg.method)
    if cfg.refine:
        t_base_cam, t_tool_board = _refine(views, intrinsics, t_base_cam, t_tool_board)
    rot, trans = _loop_residuals(arm, cam, t_base_cam, t_tool_board)
    return HandEyeResult(
        T_base_cam=t_base_cam,
        T_tool_board=t_tool_board,
        method=cfg.method,
        refined=cfg.refine,
        n_poses=len(views),
        rotation_residual_deg=rot,
        translation_residual_mm=trans,
        reprojection_rms_px=_rms(_reprojection(views, intrinsics, t_base_cam, t_tool_board)),
    )


def check_pose_spread(T_base_tool: Sequence[np.ndarray], *, config: HandEyeConfig) -> None:
    """Raise when the tool orientations are too few, too alike, or all turn about one axis."""
    if len(T_base_tool) < config.min_poses:
        raise TooFewViewsError(found=len(T_base_tool), required=config.min_poses, what="extrinsics")
    rots = Rotation.from_matrix(np.array([t[:3, :3] for t in T_base_tool]))
    rotvecs = []
    for i in range(len(rots)):
        rel = (rots[i].inv() * rots[i + 1 :]).as_rotvec()  # relative rotations in tool frame i
        rotvecs.append(rots[i].apply(rel) if len(rel) else rel.reshape(0, 3))  # axes in the base
    rv = np.concatenate(rotvecs)
    angles = np.degrees(np.linalg.norm(rv, axis=1))
    if angles.max() < config.min_rotation_deg:
        raise DegeneratePosesError(
            what="extrinsics",
            detail=f"the tool orientations differ by at most {angles.max():.1f}° "
            f"(need {config.min_rotation_deg:g}°); translations alone do not fix the rotation",
            capture="poses with the tool tilted 15-30° about at least two different axes "
            "(rig calibrate extrinsics --print-poses gives a sequence)",
        )
    axes = rv[angles > 0.5 * config.min_rotation_deg]
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    _, s, vt = np.linalg.svd(axes)  # sign-blind: an axis and its opposite count as one axis
    spread = s[1] / s[0] if len(s) > 1 else 0.0
    if spread < config.min_axis_spread:
        axis = ", ".join(f"{v:+.2f}" for v in vt[0])
        raise DegeneratePosesError(
            what="extrinsics",
            detail=f"all tool rotations turn about one axis (≈ [{axis}] in the base, spread "
            f"{spread:.2f} < {config.min_axis_spread:g}); the solution is not unique",
            capture="more poses tilted about an axis perpendicular to that one",
        )


def _closed_form(
    a: list[np.ndarray], b: list[np.ndarray], method: HandEyeMethod
) -> tuple[np.ndarray, np.ndarray]:
    if method in _ROBOT_WORLD:
        # AX = ZB with A = T_base_tool, X = T_tool_board, Z = T_base_cam, B = T_cam_board
        r_x, t_x, r_z, t_z = cv2.calibrateRobotWorldHandEye(
            [t[:3, :3] for t in a],
            [t[:3, 3:4] for t in a],
            [t[:3, :3] for t in b],
            [t[:3, 3:4] for t in b],
            method=_ROBOT_WORLD[method],
        )
        return _make(r_z, t_z), _make(r_x, t_x)
    # classic AX = XB, eye-to-hand: pass base→gripper; the "cam2gripper" output is cam→base
    inv_a = [np.linalg.inv(t) for t in a]
    r_z, t_z = cv2.calibrateHandEye(
        [t[:3, :3] for t in inv_a],
        [t[:3, 3:4] for t in inv_a],
        [t[:3, :3] for t in b],
        [t[:3, 3:4] for t in b],
        method=_HAND_EYE[method],
    )
    t_base_cam = _make(r_z, t_z)
    boards = [ia @ t_base_cam @ tb for ia, tb in zip(inv_a, b, strict=True)]
    mean_r = Rotation.from_matrix(np.array([t[:3, :3] for t in boards])).mean().as_matrix()
    return t_base_cam, _make(mean_r, np.mean([t[:3, 3] for t in boards], axis=0))


def _refine(views, intrinsics, t_base_cam, t_tool_board) -> tuple[np.ndarray, np.ndarray]:
    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return (
            _make(Rotation.from_rotvec(x[0:3]).as_matrix(), x[3:6]),
            _make(Rotation.from_rotvec(x[6:9]).as_matrix(), x[9:12]),
        )

    def residual(x: np.ndarray) -> np.ndarray:
        return _reprojection(views, intrinsics, *unpack(x))

    x0 = np.concatenate(
        [
            Rotation.from_matrix(t_base_cam[:3, :3]).as_rotvec(),
            t_base_cam[:3, 3],
            Rotation.from_matrix(t_tool_board[:3, :3]).as_rotvec(),
            t_tool_board[:3, 3],
        ]
    )
    sol = least_squares(residual, x0, method="lm", x_scale="jac")
    return unpack(sol.x)


def _reprojection(views, intrinsics, t_base_cam, t_tool_board) -> np.ndarray:
    """Stacked (u, v) residuals of every corner through base→cam and tool→board, px."""
    t_cam_base = np.linalg.inv(t_base_cam)
    out = []
    for detection, t_base_tool in views:
        t = t_cam_base @ np.asarray(t_base_tool, float) @ t_tool_board
        rvec = cv2.Rodrigues(t[:3, :3])[0]
        proj, _ = cv2.projectPoints(
            detection.object_points.astype(np.float64),
            rvec,
            t[:3, 3],
            intrinsics.camera_matrix,
            intrinsics.dist_coeffs,
        )
        out.append((proj.reshape(-1, 2) - detection.image_points).ravel())
    return np.concatenate(out)


def _loop_residuals(a, b, t_base_cam, t_tool_board) -> tuple[tuple[float, ...], tuple[float, ...]]:
    rot, trans = [], []
    for ta, tb in zip(a, b, strict=True):
        err = np.linalg.inv(t_base_cam @ tb) @ (ta @ t_tool_board)
        rot.append(float(np.degrees(np.linalg.norm(Rotation.from_matrix(err[:3, :3]).as_rotvec()))))
        trans.append(float(np.linalg.norm(err[:3, 3]) * 1000.0))
    return tuple(rot), tuple(trans)


def _make(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    r = np.asarray(r, float)
    out[:3, :3] = cv2.Rodrigues(r)[0] if r.size == 3 else r
    out[:3, 3] = np.asarray(t, float).reshape(3)
    return out


def _check_pose(t: np.ndarray, name: str) -> np.ndarray:
    if t.shape != (4, 4) or not np.allclose(t[3], [0, 0, 0, 1]):
        raise ValueError(f"{name} must be a 4x4 homogeneous transform, got shape {t.shape}")
    r = t[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise ValueError(f"{name}: rotation part is not a proper rotation matrix")
    return t


def _rms(values: np.ndarray) -> float:
    values = np.asarray(values, float)
    return float(np.sqrt(np.mean(values**2))) if values.size else math.nan
