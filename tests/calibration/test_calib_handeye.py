"""Eye-to-hand extrinsics in the sim with known truth, degenerate pose sets, and the pose generator."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibration.boards import BoardSpec
from calibration.errors import CalibrationError, DegeneratePosesError, TooFewViewsError
from calibration.handeye import (
    HandEyeConfig,
    HandEyeResult,
    board_pose,
    calibrate_handeye,
    calibrate_handeye_views,
    matrix_to_pose,
    pose_sequence,
    pose_to_matrix,
)


def _pose_error(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    err = np.linalg.inv(truth) @ estimate
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(err[:3, :3]).as_rotvec()))), float(
        np.linalg.norm(err[:3, 3]) * 1000.0
    )


@pytest.mark.parametrize(
    ("method", "refine"),
    [("shah", False), ("shah", True), ("tsai", False), ("park", False), ("daniilidis", False), ("li", True)],
)
def test_camera_in_base_within_half_a_degree_and_2_mm(scene, intrinsics, handeye_views, method, refine):
    result = calibrate_handeye_views(
        handeye_views, intrinsics=intrinsics, config=HandEyeConfig(method=method, refine=refine)
    )
    rot_deg, trans_mm = _pose_error(result.T_base_cam, scene.T_base_cam)
    assert rot_deg < 0.5 and trans_mm < 2.0, (rot_deg, trans_mm)
    rot_deg, trans_mm = _pose_error(result.T_tool_board, scene.T_tool_board)
    assert rot_deg < 0.5 and trans_mm < 2.0, (rot_deg, trans_mm)
    assert result.n_poses == 12 and len(result.rotation_residual_deg) == 12
    assert max(result.rotation_residual_deg) < 0.5 and max(result.translation_residual_mm) < 2.0
    assert result.reprojection_rms_px < 0.5


def test_poses_only_solve_is_exact_on_exact_poses(scene, handeye_views, intrinsics):
    arm = [t for _, t in handeye_views]
    boards = [np.linalg.inv(scene.T_base_cam) @ t @ scene.T_tool_board for t in arm]
    result = calibrate_handeye(arm, boards)
    rot_deg, trans_mm = _pose_error(result.T_base_cam, scene.T_base_cam)
    assert rot_deg < 1e-6 and trans_mm < 1e-6
    assert np.isnan(result.reprojection_rms_px) and not result.refined


def test_board_pose_uses_the_intrinsics(scene, intrinsics, handeye_views):
    detection, _ = handeye_views[0]
    pose, rms = board_pose(detection, intrinsics)
    assert rms < 0.3 and 0.3 < pose[2, 3] < 0.6


def _spin_poses(axis: str, n: int = 8) -> list[np.ndarray]:
    poses = []
    for i in range(n):
        t = np.eye(4)
        t[:3, :3] = Rotation.from_euler(axis, 10.0 * i, degrees=True).as_matrix()
        t[:3, 3] = (0.3 + 0.01 * i, 0.02 * i, 0.3)
        poses.append(t)
    return poses


def test_translation_only_poses_are_degenerate():
    poses = [pose_to_matrix((300 + 20 * i, 10 * i, 300, 180, 0, 0)) for i in range(8)]
    with pytest.raises(
        DegeneratePosesError, match=r"differ by at most 0\.0°.*capture next: poses with the tool tilted"
    ):
        calibrate_handeye(poses, poses)


def test_rotations_about_one_axis_are_degenerate():
    poses = _spin_poses("z")
    with pytest.raises(
        DegeneratePosesError, match=r"one axis \(≈ \[\+0\.00, \+0\.00, [+-]1\.00\].*perpendicular"
    ):
        calibrate_handeye(poses, poses)


def test_too_few_poses(intrinsics, handeye_views):
    with pytest.raises(TooFewViewsError, match=r"extrinsics: only 4 usable view\(s\).*capture 2 more"):
        calibrate_handeye_views(handeye_views[:4], intrinsics=intrinsics)


def test_chessboard_is_refused_for_extrinsics(intrinsics, handeye_views):
    import dataclasses

    chess = dataclasses.replace(intrinsics, board=BoardSpec(kind="chessboard"))
    with pytest.raises(CalibrationError, match="ChArUco"):
        calibrate_handeye_views(handeye_views, intrinsics=chess)


def test_pose_sequence_is_seeded_bounded_and_keeps_the_pivot(center_pose):
    pivot = (10.0, -20.0, 80.0)
    a = pose_sequence(center_pose, n=10, tilt_deg=25, spin_deg=30, shift_mm=30, pivot_mm=pivot, seed=5)
    assert a == pose_sequence(
        center_pose, n=10, tilt_deg=25, spin_deg=30, shift_mm=30, pivot_mm=pivot, seed=5
    )
    assert a != pose_sequence(center_pose, n=10, pivot_mm=pivot, seed=6)
    c = pose_to_matrix(center_pose)
    pivot_c = c[:3, :3] @ np.array(pivot) / 1000 + c[:3, 3]
    for pose in a:
        t = pose_to_matrix(pose)
        angle = np.degrees(np.linalg.norm(Rotation.from_matrix(c[:3, :3].T @ t[:3, :3]).as_rotvec()))
        assert angle <= np.hypot(25, 30) + 1e-6
        pivot_t = t[:3, :3] @ np.array(pivot) / 1000 + t[:3, 3]
        assert np.abs(pivot_t - pivot_c).max() <= 0.030 + 1e-9


def test_arm_pose_convention_is_extrinsic_xyz():
    rx, ry, rz = 10.0, -20.0, 30.0
    expected = (
        Rotation.from_euler("z", rz, degrees=True)
        * Rotation.from_euler("y", ry, degrees=True)
        * Rotation.from_euler("x", rx, degrees=True)
    ).as_matrix()
    t = pose_to_matrix((100, 200, 300, rx, ry, rz))
    assert np.allclose(t[:3, :3], expected) and np.allclose(t[:3, 3], [0.1, 0.2, 0.3])
    assert np.allclose(matrix_to_pose(t), (100, 200, 300, rx, ry, rz))


def test_result_dict_round_trip(intrinsics, handeye_views):
    result = calibrate_handeye_views(handeye_views, intrinsics=intrinsics)
    back = HandEyeResult.from_dict(result.to_dict())
    assert back.to_dict() == result.to_dict()
    assert "12 poses, shah" in result.summary()


@pytest.mark.parametrize(
    ("kwargs", "match"), [({"method": "magic"}, "method"), ({"min_poses": 2}, "min_poses")]
)
def test_bad_config_names_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HandEyeConfig(**kwargs)
