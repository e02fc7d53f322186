"""The arm's mount on the bench and path following: bench poses ↔ joints, and refusals with a reason."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.elfin.reach import SIM_MOUNT, ArmMount, ReachError, ReachMargins, follow_path


def test_bench_poses_and_joints_round_trip_through_the_mount():
    rng = np.random.default_rng(5)
    joints = SIM_MOUNT.joints((0.0, 0.0, 185.0, 0.0, 0.0, 0.0))
    for _ in range(20):
        pose = (*rng.uniform(-60, 60, 2), rng.uniform(160, 260), *rng.uniform(-10, 10, 3))
        joints = SIM_MOUNT.joints(pose, seed_deg=joints)
        back = SIM_MOUNT.pose(joints)
        assert np.allclose(back[:3], pose[:3], atol=1e-6) and np.allclose(back[3:], pose[3:], atol=1e-6)


def test_the_sim_workspace_box_is_reachable_with_margins():
    corners = [(x, y, z, 0.0, 0.0, 0.0) for x in (-60, 60) for y in (-60, 60) for z in (160, 260)]
    steps = follow_path(SIM_MOUNT, [(0.0, 0.0, 185.0, 0.0, 0.0, 0.0), *corners])
    worst = min(s.margins.joint_limit_deg for s in steps)
    assert worst > 20.0 and min(s.margins.elbow_deg for s in steps) > 20.0


def test_a_path_out_of_reach_is_refused_at_its_first_bad_sample():
    far = ArmMount(base_pose=(-560.0, 0.0, 0.0, 0.0, 0.0, 0.0), flange_rpy_deg=(0.0, 180.0, 0.0))
    with pytest.raises(ReachError, match=r"out of reach \(wrist centre 59\d\.\d mm") as info:
        follow_path(far, [(-30.0, 0.0, 185.0, 0.0, 0.0, 0.0), (30.0, 0.0, 185.0, 0.0, 0.0, 0.0)])
    assert 0.0 < info.value.pose[0] < 30.0  # the first sample past the reach, not the end point


def test_margins_are_enforced_as_stated():
    # 535 mm from the base the elbow is 39.7° from stretched: fine with 5° margin, refused with 45°
    near = ArmMount(base_pose=(-535.0, 0.0, 0.0, 0.0, 0.0, 0.0), flange_rpy_deg=(0.0, 180.0, 0.0))
    path = [(0.0, 0.0, 185.0, 0.0, 0.0, 0.0)]
    assert follow_path(near, path)[0].margins.elbow_deg == pytest.approx(39.66, abs=0.01)
    with pytest.raises(ReachError, match=r"elbow singularity: J3 is 39\.7° from stretched \(margin 45°\)"):
        follow_path(near, path, limits=ReachMargins(elbow_deg=45.0))
