"""F/T bias and payload from static poses in the sim (known mass and CoM), and gravity compensation."""

import numpy as np
import pytest

from calibration.errors import DegeneratePosesError, TooFewViewsError
from calibration.ft_payload import (
    PayloadConfig,
    PayloadResult,
    average_wrench,
    compensate,
    compensate_sample,
    fit_payload,
    payload_pose_sequence,
)
from calibration.handeye import pose_to_matrix
from drivers.base import WrenchSample


def _static_readings(scene, poses, *, seed=0, n=50, force_noise_n=0.2, torque_noise_nm=0.01):
    rng = np.random.default_rng(seed)
    rot, force, torque = [], [], []
    for pose in poses:
        t = pose_to_matrix(pose)
        scene.set_tool_pose(t)
        samples = [
            scene.wrench(rng=rng, force_noise_n=force_noise_n, torque_noise_nm=torque_noise_nm)
            for _ in range(n)
        ]
        f, tq = average_wrench(np.array([s[0] for s in samples]), np.array([s[1] for s in samples]))
        rot.append(t[:3, :3])
        force.append(f)
        torque.append(tq)
    return np.array(rot), np.array(force), np.array(torque)


@pytest.fixture(scope="module")
def fitted(scene, center_pose):
    rot, force, torque = _static_readings(scene, payload_pose_sequence(center_pose, n=8))
    return fit_payload(rot, force, torque)


def test_mass_within_5_percent_and_com_within_3_mm(scene, fitted):
    truth = scene.config.payload
    assert abs(fitted.mass_kg / truth.mass_kg - 1) < 0.05
    assert np.linalg.norm(fitted.com_m - np.array(truth.com_m)) < 0.003
    assert fitted.force_bias_n == pytest.approx(scene.config.force_bias_n, abs=0.1)
    assert fitted.torque_bias_nm == pytest.approx(scene.config.torque_bias_nm, abs=0.005)
    assert fitted.force_rms_n < 0.1 and fitted.n_poses == 8


def test_compensation_leaves_only_the_contact_wrench(scene, fitted, center_pose):
    poses = payload_pose_sequence(center_pose, n=6, tilt_deg=40)  # other poses than the fit's
    rot, force, torque = _static_readings(scene, poses, seed=1, force_noise_n=0.0, torque_noise_nm=0.0)
    contact = np.array([0.5, -1.0, 2.0])
    f, t = compensate(force + contact, torque, rot, fitted)
    assert np.abs(f - contact).max() < 0.1
    assert np.abs(t).max() < 0.01
    f1, _ = compensate(force[0], torque[0], rot[0], fitted)  # single reading, (3,) shapes
    assert f1.shape == (3,) and np.abs(f1).max() < 0.1


def test_compensate_sample_keeps_timestamps(scene, fitted):
    scene.set_tool_pose(np.eye(4))
    f, t = scene.wrench()
    sample = WrenchSample(t_device_ns=5, t_host_ns=7, seq=3, force_n=tuple(f), torque_nm=tuple(t))
    out = compensate_sample(sample, np.eye(3), fitted)
    assert (out.t_device_ns, out.t_host_ns, out.seq) == (5, 7, 3)
    assert np.abs(out.force_n).max() < 0.1 and isinstance(out.force_n, tuple)


def test_one_orientation_is_degenerate(scene, center_pose):
    rot, force, torque = _static_readings(scene, [center_pose] * 6)
    with pytest.raises(
        DegeneratePosesError, match=r"changes direction by only 0\.0°.*capture next: static poses"
    ):
        fit_payload(rot, force, torque)


def test_two_orientations_leave_the_com_undetermined(scene, center_pose):
    level, tilted = payload_pose_sequence(center_pose, n=4)[:2]  # one tilt, back and forth
    rot, force, torque = _static_readings(scene, [level, tilted] * 3)
    with pytest.raises(DegeneratePosesError, match="centre of mass undetermined"):
        fit_payload(rot, force, torque)


def test_pose_sequence_sweeps_gravity_by_the_tilt(center_pose):
    g = [
        pose_to_matrix(p)[:3, :3].T @ [0, 0, -1] for p in payload_pose_sequence(center_pose, n=8, tilt_deg=60)
    ]
    angles = [np.degrees(np.arccos(np.clip(g[0] @ gi, -1, 1))) for gi in g[1:]]
    assert angles == pytest.approx([60.0] * 7)


def test_too_few_poses(scene, center_pose):
    rot, force, torque = _static_readings(scene, payload_pose_sequence(center_pose, n=4)[:3])
    with pytest.raises(TooFewViewsError, match="F/T payload: only 3"):
        fit_payload(rot, force, torque)


def test_result_dict_round_trip(fitted):
    back = PayloadResult.from_dict(fitted.to_dict())
    assert back.to_dict() == fitted.to_dict()
    assert "mass 0.4" in fitted.summary()


def test_bad_input_shapes_and_config():
    with pytest.raises(ValueError, match=r"\(P, 3, 3\)"):
        fit_payload(np.eye(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="gravity_dir_base"):
        PayloadConfig(gravity_dir_base=(0.0, 0.0, -2.0))
    with pytest.raises(ValueError, match="two \\(N, 3\\) arrays"):
        average_wrench(np.zeros((0, 3)), np.zeros((0, 3)))
