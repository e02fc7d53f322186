"""Shared truth for the calibration tests: one MuJoCo calibration scene and its rendered views."""

import numpy as np
import pytest

from calibration.boards import BoardSpec, detect_board, render_board
from calibration.handeye import matrix_to_pose, pose_sequence, pose_to_matrix
from calibration.intrinsics import calibrate_images
from sim.calib_scene import CalibScene, make_pose

CHARUCO = BoardSpec()


@pytest.fixture(scope="session")
def scene():
    with CalibScene(board_image=render_board(CHARUCO)) as s:
        yield s


@pytest.fixture(scope="session")
def intrinsic_frames(scene):
    """A dozen tilted ChArUco views at 640×480."""
    return [(f"v{i:02d}", scene.render_view(v)) for i, v in enumerate(scene.sample_board_views(12, seed=2))]


@pytest.fixture(scope="session")
def intrinsics(intrinsic_frames):
    return calibrate_images(intrinsic_frames, board=CHARUCO)


def _center_pose(scene: CalibScene) -> tuple[float, ...]:
    return matrix_to_pose(scene.tool_pose_for_board(make_pose(np.eye(3), (-0.105, -0.075, 0.45))))


@pytest.fixture(scope="session")
def center_pose(scene):
    """An arm pose with the board square-on in the middle of the view, 0.45 m away."""
    return _center_pose(scene)


@pytest.fixture(scope="session")
def board_pivot_mm(scene):
    """The board centre in the tool frame, mm."""
    return tuple((scene.T_tool_board @ np.array([0.105, 0.075, 0.0, 1.0]))[:3] * 1000.0)


@pytest.fixture(scope="session")
def handeye_views(scene, center_pose, board_pivot_mm):
    """(detection, arm-reported T_base_tool) for 12 poses; arm noise 0.05 mm and 0.01° (seeded)."""
    rng = np.random.default_rng(7)
    views = []
    for pose in pose_sequence(center_pose, n=12, pivot_mm=board_pivot_mm, seed=3):
        truth = pose_to_matrix(pose)
        scene.set_tool_pose(truth)
        detection = detect_board(scene.render(), CHARUCO)
        assert detection is not None
        noisy = pose_to_matrix(
            (*(np.array(pose[:3]) + rng.normal(0, 0.05, 3)), *(np.array(pose[3:]) + rng.normal(0, 0.01, 3)))
        )
        views.append((detection, noisy))
    return views
