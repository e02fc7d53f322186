"""Elfin 3 kinematics against the published chain: FK at known postures, MuJoCo's reading of the
same chain, IK round trips, joint limits and singularity margins."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.elfin import kinematics as kin
from drivers.elfin.kinematics import (
    ELFIN3,
    UnreachableError,
    forward,
    forward_pose,
    inverse,
    jacobian,
    margins,
    matrix_to_pose,
    pose_to_matrix,
    solutions,
)


def _pose_error(a, b):
    """Largest difference of two poses: mm for position, deg for the rotation between them."""
    ta, tb = pose_to_matrix(a), pose_to_matrix(b)
    dr = ta[:3, :3].T @ tb[:3, :3]
    vee = np.array([dr[2, 1] - dr[1, 2], dr[0, 2] - dr[2, 0], dr[1, 0] - dr[0, 1]])
    angle = math.degrees(math.atan2(np.linalg.norm(vee) / 2.0, (np.trace(dr) - 1.0) / 2.0))  # exact near 0
    return max(float(np.max(np.abs(ta[:3, 3] - tb[:3, 3]))) * 1000.0, angle)


def test_zero_posture_is_the_arm_straight_up_with_the_published_link_lengths():
    x, y, z, *rot = forward_pose([0, 0, 0, 0, 0, 0])
    # URDF: 192.5 (J1) + 266 (J2→J3) + 324 (J3→wrist) + 156.5 (wrist→flange) = 939 mm
    assert abs(z - 939.0) < 1e-6
    assert math.hypot(x, y) < 0.01  # the URDF's rounded 1.5708 rad leaves 4.5 µm
    assert max(abs(r) for r in rot) < 0.001


def test_shoulder_at_90_degrees_reaches_out_by_the_arm_length():
    # J2 = -90°: upper arm and forearm horizontal along +x, flange 156.5 mm further: 746.5 mm out
    x, y, z, *_ = forward_pose([0, -90, 0, 0, 0, 0])
    assert abs(x - 746.5) < 0.01 and abs(y) < 0.01 and abs(z - 192.5) < 0.01
    # the datasheet's 590 mm reach is shoulder to wrist centre: 266 + 324
    wrist = forward(np.radians([0, -90, 0, 0, 0, 0])) @ np.array([0, 0, -kin.FLANGE_OFFSET_M, 1.0])
    assert abs(math.hypot(wrist[0], wrist[2] - 0.1925) * 1000.0 - 590.0) < 0.01


def test_forward_kinematics_matches_mujocos_reading_of_the_same_chain():
    import mujoco

    links = "".join(
        f'<link name="l{i}"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" '
        f'izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>'
        for i in range(7)
    )
    joints = "".join(
        f'<joint name="{j.name}" type="revolute"><parent link="l{i}"/><child link="l{i + 1}"/>'
        f'<origin xyz="{" ".join(map(str, j.origin_xyz_m))}" rpy="{" ".join(map(str, j.origin_rpy_rad))}"/>'
        f'<axis xyz="0 0 1"/><limit lower="{j.lower_rad}" upper="{j.upper_rad}" effort="1" velocity="1"/></joint>'
        for i, j in enumerate(ELFIN3)
    )
    model = mujoco.MjModel.from_xml_string(f'<robot name="elfin3">{links}{joints}</robot>')
    data = mujoco.MjData(model)
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.uniform(kin.LOWER_RAD, kin.UPPER_RAD)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        body = model.body("l6").id
        ours = forward(q) @ np.array(
            [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, -kin.FLANGE_OFFSET_M], [0, 0, 0, 1]]
        )
        assert np.allclose(data.xpos[body], ours[:3, 3], atol=1e-9)
        assert np.allclose(data.xmat[body].reshape(3, 3), ours[:3, :3], atol=1e-9)


def test_inverse_of_forward_returns_the_pose_within_1e_6_over_random_postures():
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(300):
        q_deg = np.degrees(rng.uniform(kin.LOWER_RAD, kin.UPPER_RAD))
        pose = forward_pose(q_deg)
        back = forward_pose(inverse(pose))  # no seed: the branch nearest the zero posture
        worst = max(worst, _pose_error(pose, back))
        seeded = inverse(pose, seed_deg=q_deg)
        if margins(q_deg).wrist_deg > 0.01:  # off the wrist singularity the seed's branch is found
            assert np.max(np.abs(np.array(seeded) - q_deg)) < 1e-6
    assert worst < 1e-6


def test_every_branch_reaches_the_pose_and_respects_the_limits():
    q0 = np.radians([10.0, -20.0, 80.0, 15.0, 60.0, -30.0])
    goal = forward(q0)
    branches = solutions(goal)
    assert len(branches) >= 4 and min(np.max(np.abs(q - q0)) for q in branches) < 1e-9
    for q in branches:
        assert np.all(q >= kin.LOWER_RAD) and np.all(q <= kin.UPPER_RAD)
        assert _pose_error(matrix_to_pose(forward(q)), matrix_to_pose(goal)) < 1e-6


def test_poses_beyond_the_reach_or_the_limits_are_refused_with_the_reason():
    with pytest.raises(UnreachableError, match="wrist centre .* outside"):
        inverse((900.0, 0.0, 185.0, 180.0, 0.0, 0.0))
    with pytest.raises(UnreachableError, match="joint limit"):
        # flange pointing down with its x axis along the base's: every branch needs J4 or J6 at ±180°
        inverse((350.0, 0.0, 185.0, 180.0, 0.0, 0.0))


def test_jacobian_matches_finite_differences():
    q = np.radians([10.0, -20.0, 80.0, 15.0, 60.0, -30.0])
    jac = jacobian(q)
    h = 1e-7
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        d = (forward(q + dq)[:3, 3] - forward(q - dq)[:3, 3]) / (2 * h)
        assert np.allclose(jac[:3, i], d, atol=1e-6)


def test_margins_name_the_limiting_joint_and_the_singularities():
    straight = margins([0, 0, 0, 0, 0, 0])
    assert straight.wrist_deg == 0.0 and straight.elbow_deg == 0.0 and straight.shoulder_mm < 0.01
    assert straight.sigma_min < 1e-3
    bent = margins([0.0, -20.0, 88.0, 0.0, 72.0, 170.0])
    assert bent.limiting_joint == "J6" and abs(bent.joint_limit_deg - (math.degrees(3.14) - 170.0)) < 1e-9
    assert bent.wrist_deg == pytest.approx(72.0) and bent.elbow_deg == pytest.approx(88.0)
    assert bent.sigma_min > 0.05
