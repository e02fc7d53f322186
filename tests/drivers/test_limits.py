"""Motion limits: the checks every motion command passes before a byte leaves the host."""

import math

import pytest

from drivers.base import SafetyError
from drivers.limits import MotionLimits


def test_inside_the_box_at_allowed_speed_passes():
    MotionLimits().check_motion((0.0, 0.0, 185.0, 0.0, 0.0, 0.0), speed_mm_s=10.0, acc_mm_s2=100.0)


@pytest.mark.parametrize(("pose", "match"), [
    ((0.0, 0.0, 100.0, 0.0, 0.0, 0.0), "z=100.0 mm is outside"),
    ((70.0, 0.0, 185.0, 0.0, 0.0, 0.0), "x=70.0 mm is outside"),
    ((0.0, 0.0, 185.0, 40.0, 0.0, 0.0), "tilts the tool 40.0 deg"),
    ((0.0, 0.0, 185.0, 0.0, 0.0, math.nan), "non-finite"),
    ((0.0, 0.0, 185.0), "needs 6 values"),
])
def test_bad_targets_are_refused_with_the_reason(pose, match):
    with pytest.raises(SafetyError, match=match):
        MotionLimits().check_pose(pose)


def test_speed_and_acceleration_limits():
    limits = MotionLimits(max_speed_mm_s=50.0, max_acc_mm_s2=200.0)
    with pytest.raises(SafetyError, match="speed 60"):
        limits.check_motion((0.0, 0.0, 185.0, 0.0, 0.0, 0.0), speed_mm_s=60.0, acc_mm_s2=100.0)
    with pytest.raises(SafetyError, match="acceleration 300"):
        limits.check_motion((0.0, 0.0, 185.0, 0.0, 0.0, 0.0), speed_mm_s=10.0, acc_mm_s2=300.0)


def test_tilt_is_measured_from_the_reference_orientation():
    real_base = MotionLimits(reference_rpy_deg=(180.0, 0.0, 0.0))
    real_base.check_pose((0.0, 0.0, 185.0, 180.0, 0.0, 45.0))  # tool down, any yaw
    real_base.check_pose((0.0, 0.0, 185.0, -175.0, 10.0, 0.0))  # wraps around ±180
    with pytest.raises(SafetyError, match="tilts the tool"):
        real_base.check_pose((0.0, 0.0, 185.0, 0.0, 0.0, 0.0))  # tool pointing up


def test_an_empty_box_is_a_config_error():
    with pytest.raises(ValueError, match="workspace x"):
        MotionLimits(workspace_min_mm=(10.0, 0.0, 0.0), workspace_max_mm=(0.0, 1.0, 1.0))
