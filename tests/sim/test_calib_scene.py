"""The calibration scene's truth: intrinsics from fovy, pixel-centre convention, board pose, payload."""

import cv2
import numpy as np
import pytest

from calibration.boards import BoardSpec, detect_board, render_board
from sim.calib_rig import CalibRig
from sim.calib_scene import CalibScene, CalibSceneConfig, Payload, make_pose


@pytest.fixture(scope="module")
def scene():
    with CalibScene(board_image=render_board(BoardSpec())) as s:
        yield s


def test_camera_matrix_follows_fovy_and_resolution(scene):
    k = scene.camera_matrix
    f = 240.0 / np.tan(np.deg2rad(25.0))
    assert k[0, 0] == pytest.approx(f) and k[1, 1] == pytest.approx(f)
    assert (k[0, 2], k[1, 2]) == (319.5, 239.5)


def _marker_centroid(image: np.ndarray) -> np.ndarray:
    w = image[..., 0].astype(float) - image[..., 1].astype(float)  # red minus green: only the marker
    w = np.clip(w, 0, None)
    ys, xs = np.mgrid[0 : image.shape[0], 0 : image.shape[1]]
    return np.array([(w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()])


@pytest.mark.parametrize("point_cam", [(0.0, 0.0, 0.5), (0.08, -0.05, 0.5), (-0.11, 0.07, 0.6)])
def test_mujoco_renders_a_point_at_k_times_p(scene, point_cam):
    """A tiny red sphere seen by a camera posed like the scene's renders at K·p within 0.15 px.

    This pins the pixel-centre convention: with cx = W/2 instead of (W-1)/2 it is 0.5 px off.
    """
    import mujoco

    cfg = scene.config
    pos, rot = scene.T_base_cam[:3, 3], scene.T_base_cam[:3, :3]
    p_base = rot @ np.array(point_cam) + pos
    xyaxes = np.concatenate([rot[:, 0], -rot[:, 1]])  # MuJoCo camera: x right, y up
    model = mujoco.MjModel.from_xml_string(
        f"""<mujoco><visual><global offwidth="{cfg.width}" offheight="{cfg.height}"/>
        <headlight ambient="1 1 1" diffuse="0 0 0" specular="0 0 0"/></visual><worldbody>
        <camera name="cam" pos="{" ".join(map(str, pos))}" xyaxes="{" ".join(map(str, xyaxes))}"
                fovy="{cfg.fovy_deg}"/>
        <geom type="sphere" size="0.002" pos="{" ".join(map(str, p_base))}" rgba="1 0 0 1"/>
        </worldbody></mujoco>"""
    )
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, cfg.height, cfg.width) as renderer:
        renderer.update_scene(data, camera="cam")
        image = renderer.render()
    assert np.linalg.norm(_marker_centroid(image) - scene.project(p_base[None])[0]) < 0.15


def test_board_pose_truth_matches_pnp_with_true_intrinsics(scene):
    board = BoardSpec()
    for t_cam_board in scene.sample_board_views(4, seed=11):
        detection = detect_board(scene.render_view(t_cam_board), board)
        assert detection is not None and detection.n >= 20
        ok, rvec, tvec = cv2.solvePnP(
            detection.object_points, detection.image_points, scene.camera_matrix, None
        )
        r_err = cv2.Rodrigues(cv2.Rodrigues(rvec)[0].T @ t_cam_board[:3, :3])[0]
        assert np.degrees(np.linalg.norm(r_err)) < 0.5
        assert np.linalg.norm(tvec.ravel() - t_cam_board[:3, 3]) < 1e-3


def test_board_corners_render_where_the_truth_projects_them(scene):
    """Detected corners vs truth projection: no bias (< 0.05 px mean) and < 0.3 px worst case."""
    board = BoardSpec()
    for t_cam_board in [make_pose(np.eye(3), (-0.105, -0.075, 0.45)), *scene.sample_board_views(3, seed=5)]:
        detection = detect_board(scene.render_view(t_cam_board), board)
        pts_cam = detection.object_points.astype(float) @ t_cam_board[:3, :3].T + t_cam_board[:3, 3]
        pts_base = pts_cam @ scene.T_base_cam[:3, :3].T + scene.T_base_cam[:3, 3]
        err = scene.project(pts_base) - detection.image_points
        assert np.abs(err.mean(axis=0)).max() < 0.05
        assert np.abs(err).max() < 0.3


def test_wrench_is_gravity_on_the_payload_plus_bias(scene):
    payload = scene.config.payload
    scene.set_tool_pose(np.eye(4))  # tool z up: gravity along -z of the sensor
    force, torque = scene.wrench()
    assert force == pytest.approx(np.array([0, 0, -payload.mass_kg * 9.80665]) + scene.config.force_bias_n)
    expected_torque = (
        np.cross(payload.com_m, [0, 0, -payload.mass_kg * 9.80665]) + scene.config.torque_bias_nm
    )
    assert torque == pytest.approx(expected_torque)
    a = scene.wrench(rng=np.random.default_rng(1), force_noise_n=0.1, torque_noise_nm=0.01)
    b = scene.wrench(rng=np.random.default_rng(1), force_noise_n=0.1, torque_noise_nm=0.01)
    assert np.array_equal(a[0], b[0]) and not np.array_equal(a[0], force)


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="fovy_deg"):
        CalibSceneConfig(fovy_deg=0.0)
    with pytest.raises(ValueError, match="mass_kg"):
        Payload(mass_kg=-1.0)


def test_rig_arm_moves_take_time_and_land_on_target(scene):
    rig = CalibRig(scene)
    for device in (rig.arm, rig.camera, rig.ft):
        device.connect()
        device.start()
    frames = []
    rig.camera.subscribe(frames.append)
    rig.arm.move_linear((400.0, 0.0, 300.0, 180.0, 0.0, 0.0), speed_mm_s=100.0)
    assert rig.arm.read_state().moving
    rig.run_for(10.0)
    state = rig.arm.read_state()
    assert not state.moving
    assert state.pose[:3] == pytest.approx((400.0, 0.0, 300.0), abs=1e-6)
    assert len(frames) == pytest.approx(50, abs=1)  # 5 fps for 10 s
    assert [f.seq for f in frames] == list(range(len(frames)))
