"""The safety supervisor: every trigger, injected in sim, stops the arm within one control period,
vents the regulator, is recorded in the file, and keeps motion blocked until an explicit reset.

Times are sim times read back from the session file (no wall clock): "within one control period"
means the ``safety_trip`` event is at most 10 ms (at 100 Hz) after the first recorded sample that
shows the condition (or after the moment a silent stream or loop crosses its time limit).
"""

import numpy as np
import pytest
from protocol_testkit import read_session, write_fast_bench

from rig.bench_config import load_bench_config
from rig.protocol.files import load_protocol
from rig.protocol.runner import SessionRunner
from rig.protocol.safety import SafetyLimits, SafetySupervisor, SafetyTripError, TripCause
from sim.faults import Fault, FaultableArm, FaultableRegulator
from sim.phantom import PhantomConfig
from sim.world import SimWorld

PERIOD_S = 0.01  # the fast bench runs its control loop and safety checks at 100 Hz
TOL_S = 1e-6


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return load_bench_config(write_fast_bench(tmp_path_factory.mktemp("bench")))


@pytest.fixture(scope="module")
def protocol():
    # pumping on (so venting shows), one slow 3 mm push (the arm is moving when most faults hit)
    return load_protocol("breathing_noise", overrides=["protocol.lead_in_s=0.5", "motion.push_speed_mm_s=2",
                                                       "trials.0.depth_mm=3"]).quick()  # fmt: skip


def _first(times, mask):
    idx = np.flatnonzero(mask)
    assert idx.size, "the condition never shows in the recorded samples"
    return times[idx[0]]


def _condition_time(kind, s, t_inj, t_trip, limits):
    """When the trigger condition first became visible to the supervisor, from the recorded streams."""
    w, pose, p = s.wrench, s.pose, s.pressure
    after = lambda a: a[:, 0] >= t_inj - TOL_S  # noqa: E731
    if kind == "force_spike":
        return _first(w[:, 0], after(w) & (np.linalg.norm(w[:, 1:4], axis=1) > limits.max_force_n))
    if kind == "torque_spike":
        return _first(w[:, 0], after(w) & (np.linalg.norm(w[:, 4:7], axis=1) > limits.max_torque_nm))
    if kind == "freeze_ft":
        return w[w[:, 0] <= t_trip, 0].max() + limits.stale_ft_s
    if kind == "freeze_arm":
        return pose[pose[:, 0] <= t_trip, 0].max() + limits.stale_arm_s
    if kind == "freeze_pressure":
        return p[p[:, 0] <= t_trip, 0].max() + limits.stale_pressure_s
    if kind == "pressure_runaway":
        return _first(p[:, 0], after(p) & (p[:, 1] > limits.max_pressure_bar))
    if kind in ("arm_error", "estop"):
        return next(t for t, src, k, _ in s.events if src == "arm" and k in ("arm_error", "estop"))
    if kind == "workspace_escape":
        return _first(pose[:, 0], after(pose) & (pose[:, 1] > limits.workspace_max_mm[0]))
    if kind == "loop_stall":
        return t_inj + limits.watchdog_s
    raise AssertionError(kind)


TRIGGERS = [  # fault kind, phase it is injected in, magnitude, expected cause
    ("force_spike", "push", None, TripCause.FORCE),
    ("torque_spike", "push", None, TripCause.TORQUE),
    ("freeze_ft", "push", None, TripCause.STALE_FT),
    ("freeze_arm", "push", None, TripCause.STALE_ARM),
    ("freeze_pressure", "push", None, TripCause.STALE_PRESSURE),
    ("pressure_runaway", "rest", 0.6, TripCause.PRESSURE),
    ("arm_error", "push", None, TripCause.ARM_ERROR),
    ("estop", "push", None, TripCause.ESTOP),
    ("workspace_escape", "rest", 200.0, TripCause.WORKSPACE),
    ("loop_stall", "push", None, TripCause.WATCHDOG),
]


@pytest.mark.parametrize(("kind", "phase", "magnitude", "cause"), TRIGGERS, ids=[t[0] for t in TRIGGERS])
def test_injected_trigger_stops_arm_within_one_period_vents_and_blocks(
    tmp_path, bench, protocol, kind, phase, magnitude, cause
):
    fault = Fault(
        kind=kind, phase=phase, after_s=0.05 if phase == "rest" else 0.3, magnitude=magnitude, duration_s=0.5
    )
    runner = SessionRunner(protocol, bench, tmp_path, faults=[fault], name=kind)
    with runner:
        result = runner.run()
        assert result.status == "tripped" and result.trip.cause is cause
        # latched: motion and pressure stay refused until reset()
        with pytest.raises(SafetyTripError, match=f"safety trip \\({cause.value}"):
            runner.arm.move_linear(bench.geometry.home_pose, speed_mm_s=10.0)
        with pytest.raises(SafetyTripError):
            runner.arm.servo_pose(bench.geometry.home_pose, period_s=PERIOD_S)
        with pytest.raises(SafetyTripError):
            runner.regulator.set_pressure(0.1)
        runner.regulator.vent()  # venting is never refused
    s = read_session(result.path)
    t_inj = s.first("fault_injected")[0]
    t_trip, source, _, detail = s.first("safety_trip")
    assert source == "safety" and detail.startswith(f"{cause.value}: ")
    assert s.metadata["session_result"]["status"] == "tripped"

    t_cond = _condition_time(kind, s, t_inj, t_trip, bench.limits)
    assert -TOL_S <= t_trip - t_cond <= PERIOD_S + TOL_S, (t_cond, t_trip)

    # the arm was told to stop at the trip and nothing moved it afterwards
    assert any(abs(t - t_trip) < TOL_S and c == "GrpStop" for t, c in s.commands)
    assert not [c for t, c in s.commands if t > t_trip + TOL_S and c != "GrpStop"]
    settled = s.pose[s.pose[:, 0] >= t_trip + PERIOD_S]
    if kind != "freeze_arm":
        assert len(settled) >= 10
        assert np.abs(settled[:, 1:] - settled[0, 1:]).max() < 0.2  # mm
        assert not any(moving for t, moving, _, _ in s.state if t >= t_trip + PERIOD_S)

    # the regulator was vented at the trip and stayed vented
    assert any(abs(t - t_trip) < TOL_S and p == 0.0 for t, p in s.setpoint)
    assert not [p for t, p in s.setpoint if t > t_trip - TOL_S and p > 0]
    if kind != "freeze_pressure":
        assert s.pressure[-1, 1] < 0.01


def test_reset_clears_the_latch_and_motion_resumes(tmp_path, bench, protocol):
    runner = SessionRunner(protocol, bench, tmp_path, faults=[Fault(kind="estop", phase="push", after_s=0.2)])
    with runner:
        assert runner.run().trip.cause is TripCause.ESTOP
        with pytest.raises(SafetyTripError):
            runner.arm.move_linear(bench.geometry.home_pose, speed_mm_s=20.0)
        runner.supervisor.reset()  # also clears the arm's e-stop latch
        assert runner.supervisor.tripped is None
        runner.arm.move_linear((5.0, 0.0, 186.0, 0.0, 0.0, 0.0), speed_mm_s=20.0)
        for _ in range(40):  # keep checking in so the watchdog stays quiet
            runner.supervisor.heartbeat()
            runner.world.run_for(PERIOD_S)
        assert runner.supervisor.tripped is None
        assert runner.supervisor.arm_state().pose[:3] == pytest.approx((5.0, 0.0, 186.0), abs=0.1)
        runner.regulator.set_pressure(0.1)
    kinds = [k for _, _, k, _ in read_session(runner.path).events]
    assert kinds.index("safety_trip") < kinds.index("safety_reset")


def test_reset_while_the_cause_persists_trips_again_at_the_next_check(tmp_path, bench, protocol):
    runner = SessionRunner(
        protocol, bench, tmp_path, faults=[Fault(kind="freeze_ft", phase="push", after_s=0.2)]
    )
    with runner:
        assert runner.run().trip.cause is TripCause.STALE_FT
        checks = runner.supervisor.checks
        runner.supervisor.reset()
        runner.world.run_for(PERIOD_S)
        assert runner.supervisor.checks == checks + 1
        assert runner.supervisor.tripped.cause is TripCause.STALE_FT
    assert [k for _, _, k, _ in read_session(runner.path).events].count("safety_trip") == 2


def test_supervisor_trips_once_and_runs_every_stop_action():
    world = SimWorld(PhantomConfig(cellcount=(4, 4, 1)), render=False)
    arm, reg = FaultableArm(world), FaultableRegulator(world)
    events = []
    sup = SafetySupervisor(
        arm=arm,
        regulator=reg,
        limits=SafetyLimits(),
        clock=world.clock,
        on_event=lambda k, d, t: events.append((k, d, t)),
    )
    stopped = []
    sup.stoppers.append(lambda: stopped.append("pump"))
    sup.stoppers.append(lambda: 1 / 0)  # a failing stop action does not prevent the others
    reg.set_pressure(0.2)
    arm.move_linear((10.0, 0.0, 190.0, 0.0, 0.0, 0.0), speed_mm_s=20.0)
    world.run_for(0.05)
    trip = sup.trip(TripCause.OPERATOR, "button")
    assert sup.trip(TripCause.FORCE, "later") is trip and len(sup.trips) == 1
    assert stopped == ["pump"] and not world.moving()
    assert world.phantom.data.ctrl[0] == 0.0  # vented
    assert [k for k, _, _ in events] == ["safety_trip"]
    assert "stop pump: division by zero" in events[0][1]
    world.close()


def test_checks_are_off_until_armed_and_stale_streams_count_from_arming():
    world = SimWorld(PhantomConfig(cellcount=(4, 4, 1)), render=False)
    sup = SafetySupervisor(
        arm=FaultableArm(world),
        regulator=FaultableRegulator(world),
        limits=SafetyLimits(stale_ft_s=0.05, stale_arm_s=0, stale_pressure_s=0, watchdog_s=0),
        clock=world.clock,
    )
    world.run_for(0.2)
    assert sup.check() is None  # not armed: nothing enforced yet
    sup.arm_checks()
    world.run_for(0.04)
    assert sup.check() is None
    world.run_for(0.02)
    trip = sup.check()
    assert trip.cause is TripCause.STALE_FT and trip.t_host_ns == world.now_ns()
    assert 0.05 < float(trip.detail.split(" for ")[1].split(" s")[0]) < 0.05 + 0.04
    world.close()


@pytest.mark.parametrize(("field", "value", "message"), [
    ("max_force_n", 0.0, "limits.max_force_n: expected a number > 0"),
    ("watchdog_s", -1.0, "limits.watchdog_s: expected a number of seconds >= 0"),
    ("workspace_min_mm", (0.0, 0.0, 300.0), "limits.workspace_min_mm: expected 3 values each below"),
])  # fmt: skip
def test_limits_check_themselves(field, value, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        SafetyLimits(**{field: value})
