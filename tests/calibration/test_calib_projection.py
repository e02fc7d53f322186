"""Force projection: sensor → camera → image space (u right, v up), checked against the sim's truth."""

import numpy as np
import pytest

from calibration.handeye import calibrate_handeye_views, pose_to_matrix
from calibration.projection import (
    AxisMap,
    ProjectionConfig,
    contact_from_point,
    force_to_camera,
    image_force,
    projection_jacobian,
)

K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])


def test_camera_axes_map_to_u_right_v_up():
    out = image_force(np.eye(3), contact_px=(319.5, 239.5), depth_m=0.5, camera_matrix=K)
    assert out.uv[0] == pytest.approx([1000.0, 0.0])  # +x camera: right
    assert out.uv[1] == pytest.approx([0.0, -1000.0])  # +y camera (down in the image): v up is negative
    assert out.uv[2] == pytest.approx([0.0, 0.0], abs=1e-6)  # along the ray: no image motion
    assert out.norm[0] == pytest.approx(1000.0)


def test_depth_term_pulls_towards_the_principal_point_unless_weak():
    persp = image_force([0, 0, 1.0], contact_px=(419.5, 139.5), depth_m=0.5, camera_matrix=K)
    assert persp.u[0] < 0 and persp.v[0] < 0  # right of and above centre: moves left and down
    weak = image_force([0, 0, 1.0], contact_px=(419.5, 139.5), depth_m=0.5, camera_matrix=K, model="weak")
    assert weak.uv[0] == pytest.approx([0.0, 0.0])


def test_jacobian_includes_distortion():
    p = np.array([0.1, 0.05, 0.5])
    plain = projection_jacobian(p, camera_matrix=K, dist_coeffs=np.zeros(5), model="perspective")
    assert plain == pytest.approx(np.array([[1000, 0, -200], [0, 1000, -100]]), rel=1e-6)
    lens = projection_jacobian(
        p, camera_matrix=K, dist_coeffs=np.array([-0.2, 0, 0, 0, 0]), model="perspective"
    )
    assert not np.allclose(lens, plain, rtol=1e-2)


def test_sim_force_projects_like_the_contact_would_move(scene, intrinsics, handeye_views):
    """Push the tool tip a little along the force; the truth camera sees it move along the image force."""
    config = ProjectionConfig(sensor_axes=AxisMap(axes=("+x", "-y", "-z")))
    t_base_tool = pose_to_matrix((330.0, 20.0, 330.0, 150.0, 20.0, 10.0))
    tip_base = t_base_tool[:3, :3] @ [0, 0, 0.1] + t_base_tool[:3, 3]
    forces = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.3, -0.4, 1.5], [-1.0, 1.0, 1.0]])
    extrinsics = calibrate_handeye_views(handeye_views, intrinsics=intrinsics)
    for t_base_cam, k, dist, tol_deg in [
        (scene.T_base_cam, scene.camera_matrix, np.zeros(0), 0.01),
        (extrinsics.T_base_cam, intrinsics.camera_matrix, intrinsics.dist_coeffs, 0.5),
    ]:
        (u0, v0), depth = contact_from_point(
            tip_base, T_base_cam=t_base_cam, camera_matrix=k, dist_coeffs=dist
        )
        f_cam = force_to_camera(forces, T_base_cam=t_base_cam, R_base_tool=t_base_tool[:3, :3], config=config)
        uv = image_force(f_cam, contact_px=(u0, v0), depth_m=depth, camera_matrix=k, dist_coeffs=dist).uv
        for f_sensor, got in zip(forces, uv, strict=True):
            f_base = t_base_tool[:3, :3] @ config.sensor_axes.R_tool_sensor @ f_sensor
            eps = 1e-5
            moved = scene.project(np.array([tip_base - eps * f_base, tip_base + eps * f_base]))
            truth = (moved[1] - moved[0]) / (2 * eps) * [1.0, -1.0]  # v up
            angle = np.degrees(
                np.arccos(np.clip(got @ truth / np.linalg.norm(got) / np.linalg.norm(truth), -1, 1))
            )
            assert angle < tol_deg
            assert np.linalg.norm(got) == pytest.approx(np.linalg.norm(truth), rel=0.01)


def test_per_sample_rotations_and_negation():
    rots = np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0])])
    forces = np.array([[0, 0, 1.0], [0, 0, 1.0]])
    cfg = ProjectionConfig()
    out = force_to_camera(forces, T_base_cam=np.eye(4), R_base_tool=rots, config=cfg)
    assert out == pytest.approx(np.array([[0, 0, 1.0], [0, 0, -1.0]]))
    neg = force_to_camera(
        forces, T_base_cam=np.eye(4), R_base_tool=rots, config=ProjectionConfig(negate=True)
    )
    assert neg == pytest.approx(-out)


def test_contact_pixel_and_depth_of_a_point(scene):
    p = scene.T_base_cam[:3, :3] @ [0.05, -0.02, 0.4] + scene.T_base_cam[:3, 3]
    (u, v), depth = contact_from_point(
        p, T_base_cam=scene.T_base_cam, camera_matrix=scene.camera_matrix, dist_coeffs=np.zeros(0)
    )
    assert (u, v) == pytest.approx(tuple(scene.project(p[None])[0]))
    assert depth == pytest.approx(0.4)
    with pytest.raises(ValueError, match="behind the camera"):
        contact_from_point(
            scene.T_base_cam[:3, 3] - scene.T_base_cam[:3, 2],
            T_base_cam=scene.T_base_cam,
            camera_matrix=K,
            dist_coeffs=np.zeros(0),
        )


@pytest.mark.parametrize(
    ("axes", "match"),
    [
        (("+x", "+x", "+z"), "uses an axis twice"),
        (("+x", "+y", "-z"), "left-handed"),
        (("+x", "+y", "up"), "3 of"),
    ],
)
def test_bad_axis_map(axes, match):
    with pytest.raises(ValueError, match=match):
        AxisMap(axes=axes)


def test_axis_map_is_data():
    amap = AxisMap.parse("+y, -x, +z")
    assert amap.axes == ("+y", "-x", "+z")
    assert amap.R_tool_sensor @ [1, 0, 0] == pytest.approx([0, 1, 0])  # sensor x is tool +y
    cfg = ProjectionConfig(sensor_axes=amap, model="weak", negate=True)
    assert ProjectionConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="model"):
        ProjectionConfig(model="orthographic")
