"""The Elfin driver's servo mode against the controller simulator over loopback TCP."""

from __future__ import annotations

import time

import pytest

from drivers.base import CommandRecord, DeviceEvent, SafetyError
from drivers.elfin.codec import ElfinUnknownCommandError
from drivers.elfin.driver import ElfinArm, ElfinConfig
from sim.devices.elfin import ElfinSimConfig, ElfinSimulator

HOME = (0.0, 0.0, 185.0, 0.0, 0.0, 0.0)


def _arm(sim: ElfinSimulator, **kw) -> ElfinArm:
    return ElfinArm(ElfinConfig(host=sim.host, port=sim.port, **kw))


def _wait_pose(sim: ElfinSimulator, z: float) -> None:
    for _ in range(1000):
        if abs(sim.pose[2] - z) < 1e-6:
            return
        time.sleep(0.002)
    raise AssertionError(f"the flange never reached z = {z} (at {sim.pose[2]})")


def test_set_points_stream_after_one_start_servo_and_a_move_ends_the_stream():
    with ElfinSimulator(ElfinSimConfig(powered=True, servo_watchdog_s=30.0)) as sim:
        arm = _arm(sim)
        sent: list = []
        arm.subscribe(
            lambda item: sent.append(item) if isinstance(item, CommandRecord | DeviceEvent) else None
        )
        with arm:
            assert arm.can_servo
            for k in range(1, 6):
                arm.servo_pose((0.0, 0.0, 185.0 - 0.2 * k, 0.0, 0.0, 0.0), period_s=0.01)
            _wait_pose(sim, 184.0)
            arm.move_linear(HOME, speed_mm_s=20.0)  # leaves servo mode first: GrpStop, then StandBy
            arm.wait_until_idle(10.0)
        commands = [c.command for c in sent if isinstance(c, CommandRecord)]
        assert commands == ["StartServo"] + ["PushServoP"] * 5 + ["GrpStop", "WayPoint"]
        assert sim.pose == pytest.approx(HOME) and not sim.servo_active


def test_a_step_beyond_the_speed_limit_or_the_box_is_refused_with_nothing_sent():
    with ElfinSimulator(ElfinSimConfig(powered=True, servo_watchdog_s=30.0)) as sim, _arm(sim) as arm:
        arm.servo_pose((0.0, 0.0, 184.9, 0.0, 0.0, 0.0), period_s=0.01)
        before = len(sim.requests)
        with pytest.raises(
            SafetyError, match=r"servo set-point refused, nothing sent: a step of 2\.90 mm in 10 ms"
        ):
            arm.servo_pose((0.0, 0.0, 182.0, 0.0, 0.0, 0.0), period_s=0.01)  # 290 mm/s > 100 mm/s
        with pytest.raises(
            SafetyError, match="servo set-point refused, nothing sent: .*outside the workspace"
        ):
            arm.servo_pose((0.0, 0.0, 300.0, 0.0, 0.0, 0.0), period_s=0.01)
        assert [r.name for r in sim.requests[before:] if not r.name.startswith("Read")] == []


def test_after_the_controller_watchdog_the_driver_restarts_servo_mode():
    with ElfinSimulator(ElfinSimConfig(powered=True, servo_watchdog_s=0.05)) as sim, _arm(sim) as arm:
        events: list[DeviceEvent] = []
        arm.subscribe(lambda item: events.append(item) if isinstance(item, DeviceEvent) else None)
        arm.servo_pose((0.0, 0.0, 184.9, 0.0, 0.0, 0.0), period_s=0.01)
        for _ in range(1000):
            if sim.servo_watchdog_stops:
                break
            time.sleep(0.005)
        assert sim.servo_watchdog_stops == 1
        arm.servo_pose((0.0, 0.0, 184.8, 0.0, 0.0, 0.0), period_s=0.01)  # Fail, StartServo, push again
        assert [e.kind for e in events if e.kind.startswith("servo")] == [
            "servo_start",
            "servo_restart",
            "servo_start",
        ]


def test_a_controller_without_servo_mode_makes_the_driver_fall_back():
    with ElfinSimulator(ElfinSimConfig(powered=True)) as sim, _arm(sim) as arm:
        del sim._commands["StartServo"]  # an older controller: StartServo is an unknown command
        with pytest.raises(ElfinUnknownCommandError):
            arm.servo_pose((0.0, 0.0, 184.9, 0.0, 0.0, 0.0), period_s=0.01)
        assert not arm.can_servo
    with ElfinSimulator(ElfinSimConfig(powered=True)) as sim:
        assert not _arm(sim, servo=False).can_servo
        assert not _arm(sim, dialect="legacy").can_servo
