"""Capture through the driver interfaces, on the stepped sim twins of the calibration scene."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibration.boards import detect_board
from calibration.capture import (
    CaptureTimeoutError,
    capture_frames,
    capture_handeye_views,
    capture_static_wrenches,
)
from calibration.ft_payload import fit_payload, payload_pose_sequence
from calibration.handeye import calibrate_handeye_views, pose_sequence, pose_to_matrix
from calibration.intrinsics import calibrate_images
from sim.calib_rig import CalibRig


@pytest.fixture
def rig(scene):
    rig = CalibRig(scene, seed=4)
    for device in (rig.arm, rig.camera, rig.ft):
        device.connect()
        device.start()
    yield rig
    for device in (rig.arm, rig.camera, rig.ft):
        device.stop()
        device.close()


def test_intrinsics_and_extrinsics_from_captured_data(scene, rig, center_pose, board_pivot_mm):
    from calibration.boards import BoardSpec

    board = BoardSpec()
    views = scene.sample_board_views(8, seed=21)
    frames = capture_frames(
        rig.camera,
        n=len(views),
        before_each=lambda i: scene.set_tool_pose(scene.tool_pose_for_board(views[i])),
        interval_s=0.0,
        idle=rig.run_for,
    )
    assert [name for name, _ in frames] == [f"frame{i:03d}" for i in range(8)]
    intrinsics = calibrate_images(frames, board=board)
    assert abs(intrinsics.fx / scene.camera_matrix[0, 0] - 1) < 0.01
    poses = pose_sequence(center_pose, n=8, pivot_mm=board_pivot_mm, seed=1)
    captured = capture_handeye_views(
        rig.arm, rig.camera, poses, speed_mm_s=200.0, settle_s=0.2, idle=rig.run_for
    )
    assert len(captured) == 8
    for view, pose in zip(captured, poses, strict=True):  # measured pose = commanded pose in the sim
        assert np.allclose(view.T_base_tool, pose_to_matrix(pose), atol=1e-9)
    result = calibrate_handeye_views(
        [(detect_board(v.image, board), v.T_base_tool) for v in captured], intrinsics=intrinsics
    )
    err = np.linalg.inv(scene.T_base_cam) @ result.T_base_cam
    assert np.degrees(np.linalg.norm(Rotation.from_matrix(err[:3, :3]).as_rotvec())) < 0.5
    assert np.linalg.norm(err[:3, 3]) < 0.002


def test_payload_from_captured_static_wrenches(scene, rig, center_pose):
    rig.camera.stop()  # nothing to see; saves rendering
    static = capture_static_wrenches(
        rig.arm, rig.ft, payload_pose_sequence(center_pose), n_samples=50, settle_s=0.2, idle=rig.run_for
    )
    assert all(w.n_samples == 50 for w in static)
    result = fit_payload(
        np.array([w.T_base_tool[:3, :3] for w in static]),
        np.array([w.force_n for w in static]),
        np.array([w.torque_nm for w in static]),
    )
    assert abs(result.mass_kg / scene.config.payload.mass_kg - 1) < 0.05


def test_a_silent_camera_times_out_with_its_name(rig):
    rig.camera.stop()
    with pytest.raises(CaptureTimeoutError, match=r"_RigCamera\('camera'\): 0 of 1 samples"):
        capture_frames(rig.camera, n=1, interval_s=0.0, idle=rig.run_for, timeout_s=0.5)
