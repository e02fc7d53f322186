"""Intrinsics on rendered boards with known truth, outlier views, model choice and bad input."""

import dataclasses

import cv2
import numpy as np
import pytest

from calibration.boards import BoardSpec
from calibration.errors import BoardNotFoundError, DegeneratePosesError, TooFewViewsError
from calibration.intrinsics import (
    DistortionModel,
    IntrinsicsConfig,
    IntrinsicsResult,
    calibrate_detections,
    calibrate_images,
    detect_views,
    load_images,
)
from sim.calib_scene import make_pose

CHARUCO = BoardSpec()  # the conftest's board


def _rel_errors(result, k):
    return {
        "fx": result.fx / k[0, 0] - 1,
        "fy": result.fy / k[1, 1] - 1,
        "cx": result.cx / k[0, 2] - 1,
        "cy": result.cy / k[1, 2] - 1,
    }


def test_charuco_recovers_the_sim_camera_within_1_percent(scene, intrinsics):
    errors = _rel_errors(intrinsics, scene.camera_matrix)
    assert max(abs(e) for e in errors.values()) < 0.01, errors
    assert intrinsics.rms_px < 0.2
    assert len(intrinsics.view_names) == 12 and not intrinsics.rejected
    assert intrinsics.image_size == (640, 480)
    # pinhole renderer: the BIC picks the model without distortion
    assert intrinsics.distortion is DistortionModel.NONE


def test_chessboard_recovers_the_sim_camera_within_1_percent(scene):
    board = BoardSpec(kind="chessboard")
    from calibration.boards import render_board
    from sim.calib_scene import CalibScene

    with CalibScene(board_image=render_board(board)) as s:
        frames = [(f"c{i}", s.render_view(v)) for i, v in enumerate(s.sample_board_views(12, seed=4))]
    result = calibrate_images(frames, board=board)
    errors = _rel_errors(result, scene.camera_matrix)
    assert max(abs(e) for e in errors.values()) < 0.01, errors


def test_a_bad_view_is_rejected_and_the_fit_repeated(scene, intrinsic_frames):
    found, _ = detect_views(intrinsic_frames, CHARUCO)
    name, det = found[5]
    rng = np.random.default_rng(0)
    bad = dataclasses.replace(
        det, image_points=det.image_points + rng.normal(0, 3.0, det.image_points.shape).astype(np.float32)
    )
    found[5] = (name, bad)
    result = calibrate_detections(found, board=CHARUCO)
    assert [r.name for r in result.rejected] == [name]
    assert "reprojection error" in result.rejected[0].reason
    assert max(abs(e) for e in _rel_errors(result, scene.camera_matrix).values()) < 0.01
    assert max(result.view_rms_px) <= 1.0


def test_too_few_views_says_how_many_more_to_capture(intrinsic_frames):
    with pytest.raises(TooFewViewsError, match=r"only 4 usable view\(s\).*capture 2 more"):
        calibrate_images(intrinsic_frames[:4], board=CHARUCO)


def test_too_many_bad_views_is_too_few_views(intrinsic_frames):
    found, _ = detect_views(intrinsic_frames[:7], CHARUCO)
    rng = np.random.default_rng(1)
    found = [
        (
            n,
            dataclasses.replace(
                d, image_points=d.image_points + rng.normal(0, 4.0, d.image_points.shape).astype(np.float32)
            ),
        )
        if i < 2
        else (n, d)
        for i, (n, d) in enumerate(found)
    ]
    with pytest.raises(TooFewViewsError, match="rejected with reprojection error"):
        calibrate_detections(found, board=CHARUCO)


def test_no_board_anywhere_says_what_to_check():
    blank = [(f"b{i}", np.full((480, 640, 3), 128, np.uint8)) for i in range(5)]
    with pytest.raises(BoardNotFoundError, match=r"not found in any of 5 image.*whole board"):
        calibrate_images(blank, board=CHARUCO)


def test_board_in_too_few_images_counts_them(intrinsic_frames):
    blank = [(f"b{i}", np.full((480, 640, 3), 128, np.uint8)) for i in range(6)]
    with pytest.raises(TooFewViewsError, match="board found in 3 of 9 images"):
        calibrate_images(intrinsic_frames[:3] + blank, board=CHARUCO)


def test_fronto_parallel_views_are_degenerate(scene):
    views = [
        make_pose(np.eye(3), (-0.105 + dx, -0.075 + dy, 0.4 + dz))
        for dx, dy, dz in [
            (0, 0, 0),
            (0.05, 0, 0.05),
            (-0.05, 0.03, 0.1),
            (0.03, -0.04, 0),
            (-0.04, -0.03, 0.05),
            (0, 0.04, 0.1),
        ]
    ]
    frames = [(f"f{i}", scene.render_view(v)) for i, v in enumerate(views)]
    with pytest.raises(
        DegeneratePosesError, match=r"0 of 6 views show the board tilted.*capture next: .*tilted 20-45°"
    ):
        calibrate_images(frames, board=CHARUCO)


def test_auto_model_finds_lens_distortion(scene):
    """Corners projected through a lens with k1 = -0.25, k2 = 0.08: auto picks a radial model."""
    k = scene.camera_matrix
    dist = np.array([-0.25, 0.08, 0.0, 0.0, 0.0])
    rng = np.random.default_rng(3)
    obj = CHARUCO.object_points()
    from calibration.boards import Detection

    found = []
    for i, pose in enumerate(scene.sample_board_views(12, seed=9)):
        rvec = cv2.Rodrigues(pose[:3, :3])[0]
        img, _ = cv2.projectPoints(obj.astype(float), rvec, pose[:3, 3], k, dist)
        img = img.reshape(-1, 2) + rng.normal(0, 0.05, (len(obj), 2))
        found.append(
            (
                f"d{i}",
                Detection(
                    image_points=img.astype(np.float32),
                    object_points=obj,
                    ids=np.arange(len(obj), dtype=np.int32),
                    image_size=(640, 480),
                ),
            )
        )
    result = calibrate_detections(found, board=CHARUCO)
    assert result.distortion in (DistortionModel.RADIAL2, DistortionModel.STANDARD)
    assert result.dist_coeffs[0] == pytest.approx(-0.25, abs=0.02)
    assert max(abs(e) for e in _rel_errors(result, k).values()) < 0.01
    pinhole = calibrate_detections(found, board=CHARUCO, config=IntrinsicsConfig(distortion="none"))
    assert pinhole.rms_px > 3 * result.rms_px


def test_images_from_a_folder(tmp_path, intrinsic_frames, intrinsics):
    for name, image in intrinsic_frames:
        cv2.imwrite(str(tmp_path / f"{name}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    result = calibrate_images(load_images(tmp_path), board=CHARUCO)
    assert result.view_names == tuple(f"{n}.png" for n, _ in intrinsic_frames)
    assert np.allclose(result.camera_matrix, intrinsics.camera_matrix)


def test_empty_folder_says_to_capture(tmp_path):
    with pytest.raises(ValueError, match="no images"):
        load_images(tmp_path)


def test_result_dict_round_trip(intrinsics):
    back = IntrinsicsResult.from_dict(intrinsics.to_dict())
    assert back.to_dict() == intrinsics.to_dict()
    assert np.array_equal(back.camera_matrix, intrinsics.camera_matrix)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"distortion": "fisheye"}, "distortion"),
        ({"min_views": 2}, "min_views"),
        ({"max_view_rms_px": 0}, "max_view_rms_px"),
    ],
)
def test_bad_config_names_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        IntrinsicsConfig(**kwargs)
