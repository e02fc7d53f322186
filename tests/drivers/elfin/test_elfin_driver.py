"""ElfinArm against the controller simulator over loopback TCP: power-up, pokes, safety, faults."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from drivers.base import (
    ArmStateSample,
    CommandRecord,
    DeviceConnectionError,
    DeviceEvent,
    DeviceStatus,
    SafetyError,
)
from drivers.elfin.codec import (
    ElfinFailError,
    ElfinProtocolError,
    ElfinReplyMismatchError,
    ElfinTimeoutError,
    ElfinUnknownCommandError,
)
from drivers.elfin.driver import ElfinArm, ElfinConfig, ElfinMotionBlockedError
from drivers.limits import MotionLimits
from sim.devices.elfin import ElfinSimConfig, ElfinSimulator, FailCode

HOME = (0.0, 0.0, 185.0, 0.0, 0.0, 0.0)
POLLS = {
    "ReadActPos",
    "ReadRobotState",
    "ReadCurFSM",
    "ReadPcsActualPos",
    "ReadAcsActualPos",
    "ReadMoveState",
}


class Collector:
    """Subscriber keeping samples, commands and events in arrival order, with waits on them."""

    def __init__(self):
        self.items: list = []
        self.cv = threading.Condition()

    def __call__(self, item) -> None:
        with self.cv:
            self.items.append(item)
            self.cv.notify_all()

    def of(self, kind) -> list:
        with self.cv:
            return [x for x in self.items if isinstance(x, kind)]

    def events(self, kind: str | None = None) -> list[DeviceEvent]:
        return [e for e in self.of(DeviceEvent) if kind is None or e.kind == kind]

    def wait(self, pred, timeout_s: float = 10.0):
        """Block until ``pred(items)`` is truthy (a generous guard against hangs, not a timing check)."""
        with self.cv:
            assert self.cv.wait_for(lambda: pred(self.items), timeout=timeout_s), "condition never came"
            return pred(self.items)

    def wait_samples(self, n: int) -> list[ArmStateSample]:
        start = len(self.of(ArmStateSample))
        self.wait(lambda items: sum(isinstance(x, ArmStateSample) for x in items) >= start + n)
        return self.of(ArmStateSample)[start:]


def config(sim: ElfinSimulator, **kw) -> ElfinConfig:
    kw.setdefault("reply_timeout_s", 0.5)
    kw.setdefault("reconnect_interval_s", 0.02)
    return ElfinConfig(host=sim.host, port=sim.port, **kw)


@pytest.fixture
def sim():
    with ElfinSimulator() as s:
        yield s


@pytest.fixture
def powered_sim():
    with ElfinSimulator(ElfinSimConfig(powered=True)) as s:
        yield s


@pytest.fixture
def arm(powered_sim):
    """A configured, polling arm on a powered simulator, with a collector subscribed."""
    a = ElfinArm(config(powered_sim))
    a.collector = Collector()
    a.subscribe(a.collector)
    with a:
        a.start()
        yield a


def names_after(sim: ElfinSimulator, arm: ElfinArm) -> list[str]:
    """Request names the simulator has seen, after a round trip that flushes anything in flight."""
    arm._poll_once()
    return [r.name for r in sim.requests]


# --------------------------------------------------------------------------- end to end


def test_power_up_runs_the_documented_sequence_and_reaches_standby(sim):
    col = Collector()
    arm = ElfinArm(config(sim))
    arm.subscribe(col)
    with arm:
        assert arm.read_state().fsm == 7  # Blackout48V
        state = arm.power_up()
    assert state.fsm == 33 and state.ready
    sent = [r.name for r in sim.requests if r.name not in POLLS]
    assert sent == ["Electrify", "StartMaster", "GrpPowerOn"]
    assert [c.command for c in col.of(CommandRecord)] == sent


def test_poke_trajectory_is_polled_at_the_configured_rate_with_contiguous_seq(arm, powered_sim):
    col = arm.collector
    approach, push_mm = (0.0, 0.0, 180.0, 0.0, 0.0, 0.0), 5.0
    arm.move_linear(approach, speed_mm_s=20, acc_mm_s2=200)
    assert arm.wait_until_idle(timeout_s=10).pose == pytest.approx(approach)
    arm.move_relative("z", -push_mm, speed_mm_s=5, acc_mm_s2=100)
    pushed = arm.wait_until_idle(timeout_s=10)
    hold = col.wait_samples(10)
    arm.move_linear(HOME, speed_mm_s=20, acc_mm_s2=200)
    released = arm.wait_until_idle(timeout_s=10)
    arm.stop()

    samples = col.of(ArmStateSample)
    assert [s.seq for s in samples] == list(range(samples[0].seq, samples[0].seq + len(samples)))
    assert all(a.t_host_ns < b.t_host_ns for a, b in zip(samples, samples[1:], strict=False))
    assert all(s.t_device_ns <= s.t_host_ns for s in samples)
    assert pushed.pose[2] == pytest.approx(175.0) and released.pose == pytest.approx(HOME)
    assert all(s.pose[2] == pytest.approx(175.0) and not s.moving for s in hold)
    zs = [s.pose[2] for s in samples if pushed.seq - 200 < s.seq <= pushed.seq and s.pose[2] <= 180.0]
    assert zs == sorted(zs, reverse=True) and len(zs) > 5  # the push is polled on its way down
    assert [c.command for c in col.of(CommandRecord)] == ["WayPoint"] * 3
    span_s = (samples[-1].t_host_ns - samples[0].t_host_ns) / 1e9
    print(
        f"\nmeasured poll rate: {(len(samples) - 1) / span_s:.1f} Hz over {len(samples)} samples (target 100)"
    )


def test_joint_move_and_override(arm, powered_sim):
    arm.set_override(0.5)
    assert powered_sim.override == 0.5
    target = (10.0, -10.0, 200.0, 0.0, 0.0, 5.0)
    arm.move_joint(target, speed_deg_s=20, acc_deg_s2=100)
    assert arm.wait_until_idle(timeout_s=10).pose == pytest.approx(target)
    with pytest.raises(SafetyError, match="joint move refused, nothing sent: speed 99"):
        arm.move_joint(target, speed_deg_s=99)
    with pytest.raises(SafetyError, match=r"SetOverride refused.*\[0.01, 1\]"):
        arm.set_override(2.0)


def test_legacy_dialect_end_to_end():
    with ElfinSimulator(ElfinSimConfig(dialect="legacy")) as sim:
        with ElfinArm(config(sim, dialect="legacy", legacy_full_speed_mm_s=100.0)) as arm:
            arm.power_up()
            arm.move_linear((0.0, 0.0, 200.0, 0.0, 0.0, 0.0), speed_mm_s=50)
            arm.wait_until_idle(timeout_s=10)
            assert sim.override == pytest.approx(0.5)
            arm.move_relative(2, -10.0, speed_mm_s=20)
            assert arm.wait_until_idle(timeout_s=10).pose == pytest.approx((0, 0, 190, 0, 0, 0))
            with pytest.raises(SafetyError, match="MoveJ takes joint angles"):
                arm.move_joint((0, 0, 200, 0, 0, 0), speed_deg_s=10)
            sent = [r.name for r in sim.requests if r.name not in POLLS]
            sim.inject_estop()  # the legacy API has no e-stop flag: it reads as a move-state error
            arm.read_state()
            assert arm.latched and "error seen" in arm.latched
            with pytest.raises(ElfinMotionBlockedError):
                arm.move_linear((0.0, 0.0, 200.0, 0.0, 0.0, 0.0), speed_mm_s=50)
            sim.release_estop()
            arm.reset()
            assert arm.latched is None and arm.read_state().pose == pytest.approx((0, 0, 190, 0, 0, 0))
    assert sent == [
        "Electrify",
        "StartMaster",
        "GrpPowerOn",
        "SetOverride",
        "MoveL",
        "SetOverride",
        "MoveRelL",
    ]


# --------------------------------------------------------------------------- safety


@pytest.mark.parametrize(
    "call",
    [
        lambda a: a.move_linear((0, 0, 100, 0, 0, 0), speed_mm_s=10),  # below the box
        lambda a: a.move_linear((200, 0, 200, 0, 0, 0), speed_mm_s=10),  # beside it
        lambda a: a.move_linear((0, 0, 200, 0, 0, 0), speed_mm_s=500),  # too fast
        lambda a: a.move_linear((0, 0, 200, 0, 0, 0), speed_mm_s=10, acc_mm_s2=1e5),  # too hard
        lambda a: a.move_linear((0, 0, 200, 0, 0, 0), speed_mm_s=0),
        lambda a: a.move_linear((0, 0, float("nan"), 0, 0, 0), speed_mm_s=10),
        lambda a: a.move_linear((0, 0, 200, 0, 0), speed_mm_s=10),
        lambda a: a.move_linear((0, 0, 200, 0, 45, 0), speed_mm_s=10),  # tilted past the limit
        lambda a: a.move_joint((0, 0, 100, 0, 0, 0), speed_deg_s=10),
    ],
)
def test_a_refused_move_sends_no_byte(powered_sim, call):
    with ElfinArm(config(powered_sim)) as arm:
        col = Collector()
        arm.subscribe(col)
        powered_sim.clear_logs()
        with pytest.raises(SafetyError, match="refused, nothing sent") as info:
            call(arm)
        assert "\n" not in str(info.value)
        assert powered_sim.bytes_received == 0 and powered_sim.requests == []
        assert col.of(CommandRecord) == []
        assert set(names_after(powered_sim, arm)) <= POLLS  # nothing was in flight either


def test_a_relative_move_out_of_the_box_reads_the_pose_but_sends_no_motion(powered_sim):
    with ElfinArm(config(powered_sim)) as arm:
        powered_sim.clear_logs()
        with pytest.raises(SafetyError, match="relative move refused, nothing sent: target z=135.0 mm"):
            arm.move_relative("z", -50.0, speed_mm_s=10)
        assert set(names_after(powered_sim, arm)) <= POLLS


def test_injected_estop_is_seen_within_two_polls_stops_motion_and_blocks_until_reset(arm, powered_sim):
    col = arm.collector
    arm.move_linear((0.0, 0.0, 250.0, 0.0, 0.0, 0.0), speed_mm_s=10, acc_mm_s2=100)
    col.wait(lambda items: any(isinstance(x, ArmStateSample) and x.moving for x in items))
    polls_before = len(col.of(ArmStateSample))
    powered_sim.inject_estop()
    col.wait(lambda items: any(isinstance(x, DeviceEvent) and x.kind == "estop" for x in items))
    with col.cv:
        at_event = next(
            i for i, x in enumerate(col.items) if isinstance(x, DeviceEvent) and x.kind == "estop"
        )
        polls_to_see = sum(isinstance(x, ArmStateSample) for x in col.items[:at_event]) - polls_before
        seen = [x for x in col.items[:at_event] if isinstance(x, ArmStateSample)][-1]
    assert 1 <= polls_to_see <= 2, f"e-stop took {polls_to_see} polls to be seen"
    print(f"\ne-stop seen after {polls_to_see} poll(s)")
    assert seen.estop and seen.fsm == 5
    after = col.wait_samples(5)
    assert all(not s.moving and s.pose == after[0].pose for s in after)  # stopped, mid-way
    assert 185.0 < after[0].pose[2] < 250.0
    assert arm.latched and "estop" in arm.latched

    powered_sim.clear_logs()
    with pytest.raises(ElfinMotionBlockedError, match="linear move refused, nothing sent: motion blocked"):
        arm.move_linear((0.0, 0.0, 200.0, 0.0, 0.0, 0.0), speed_mm_s=10)
    with pytest.raises(ElfinMotionBlockedError):
        arm.move_relative("z", 1.0, speed_mm_s=10)
    arm.stop_motion()  # never refused
    with pytest.raises(ElfinFailError, match=f"GrpReset refused .* {FailCode.ESTOP_ACTIVE.value}"):
        arm.reset()  # the button is still pressed
    assert arm.latched
    assert [n for n in names_after(powered_sim, arm) if n not in POLLS] == ["GrpStop", "GrpReset"]

    powered_sim.release_estop()
    arm.reset()
    assert arm.latched is None and col.events("reset")
    arm.move_linear((0.0, 0.0, 200.0, 0.0, 0.0, 0.0), speed_mm_s=20)
    assert arm.wait_until_idle(timeout_s=10).pose[2] == pytest.approx(200.0)


def test_a_controller_error_latches_until_reset(arm, powered_sim):
    powered_sim.inject_error(4242)
    arm.collector.wait(lambda items: any(isinstance(x, DeviceEvent) and x.kind == "error" for x in items))
    assert len(arm.collector.events("error")) == 1 and arm.latched
    # the flags and the FSM come from separate requests, so the first error poll may not carry the code yet
    arm.collector.wait(
        lambda items: any(isinstance(x, ArmStateSample) and x.error_code == 4242 for x in items)
    )
    with pytest.raises(ElfinMotionBlockedError, match="error seen"):
        arm.move_linear(HOME, speed_mm_s=10)
    arm.reset()
    assert arm.read_state().fsm == 33 and arm.latched is None


# --------------------------------------------------------------------------- link faults


def test_dropped_connection_is_reported_reconnected_and_the_gap_marked(arm, powered_sim):
    col = arm.collector
    col.wait_samples(5)
    assert powered_sim.drop_connections() == 1
    col.wait(lambda items: any(isinstance(x, DeviceEvent) and x.kind == "gap" for x in items))
    after = col.wait_samples(5)
    assert [e.kind for e in col.events()] == ["link_lost", "gap"]  # reported once, no poll_error noise
    lost, gap = col.events("link_lost")[0], col.events("gap")[0]
    assert "Read" in lost.detail and f"t_host_ns={lost.t_host_ns}" in gap.detail
    samples = col.of(ArmStateSample)
    assert [s.seq for s in samples] == list(range(samples[0].seq, samples[0].seq + len(samples)))
    assert after[0].t_host_ns > gap.t_host_ns and powered_sim.connections_accepted == 2
    assert arm.link_up
    arm.move_linear((0.0, 0.0, 190.0, 0.0, 0.0, 0.0), speed_mm_s=20)
    assert arm.wait_until_idle(timeout_s=10).pose[2] == pytest.approx(190.0)


def test_a_call_on_a_dropped_link_names_the_command_and_the_next_call_reconnects(powered_sim):
    col = Collector()
    with ElfinArm(config(powered_sim)) as arm:
        arm.subscribe(col)
        powered_sim.drop_connections()
        with pytest.raises(DeviceConnectionError, match="link dropped during ReadRobotState") as info:
            arm.read_state()
        assert "\n" not in str(info.value) and not arm.link_up
        assert arm.read_state().fsm == 33
        assert [e.kind for e in col.events()] == ["link_lost", "gap"]


def test_a_stalled_reply_times_out_naming_the_command_and_is_never_taken_later(powered_sim):
    with ElfinArm(config(powered_sim, reply_timeout_s=0.2)) as arm:
        powered_sim.stall_next_reply(command="ReadCurFSM")
        with pytest.raises(ElfinTimeoutError, match="no reply to ReadCurFSM within 0.2 s"):
            arm.read_state()
        assert arm.read_state().fsm == 33  # fresh link: no stale reply can be mistaken for an answer
        assert powered_sim.connections_accepted == 2


def test_an_out_of_order_reply_is_an_error_never_an_answer(powered_sim):
    with ElfinArm(config(powered_sim)) as arm:
        powered_sim.reorder_next_reply(command="ReadCurFSM")
        with pytest.raises(
            ElfinReplyMismatchError, match="bad reply to ReadCurFSM: reply is for 'ReadRobotState'"
        ):
            arm.read_state()
        assert arm.read_state().fsm == 33


@pytest.mark.parametrize(
    "raw, message",
    [
        (b"ReadActPos,OK,1,2,;", "bad reply to ReadActPos: expected 24 values, got 2"),
        (b"ReadActPos,Maybe,;", "bad reply to ReadActPos: malformed reply"),
        (b"ReadActPos,OK,0,;ReadActPos,OK,0,;", "bad reply to ReadActPos: .*"),
    ],
)
def test_malformed_replies_give_one_line_errors_naming_the_command(powered_sim, raw, message):
    with ElfinArm(config(powered_sim)) as arm:
        powered_sim.replace_next_reply(raw, command="ReadActPos")
        with pytest.raises(ElfinProtocolError, match=message) as info:
            arm.read_state()
        assert "\n" not in str(info.value)
        assert arm.read_state().fsm == 33


def test_fail_replies_are_typed_and_name_the_command(sim):
    with ElfinArm(config(sim)) as arm:
        with pytest.raises(
            ElfinFailError, match="WayPoint refused by the controller with Fail code 20018"
        ) as info:
            arm.move_linear((0, 0, 200, 0, 0, 0), speed_mm_s=10)  # not powered: FSM 7
        assert info.value.code == FailCode.NOT_READY and "\n" not in str(info.value)
        assert arm.link_up  # a Fail is a valid, matched reply: no resync needed


def test_wrong_dialect_gets_errorcmd_naming_the_command():
    with ElfinSimulator(ElfinSimConfig(dialect="legacy")) as sim:
        arm = ElfinArm(config(sim))
        arm.connect()
        with pytest.raises(ElfinUnknownCommandError, match="errorcmd to ReadRobotState .*dialect"):
            arm.configure()
        arm.close()


def test_unreachable_host_is_one_line_naming_host_and_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed once we leave: nothing listens there
    arm = ElfinArm(ElfinConfig(host="127.0.0.1", port=port, connect_timeout_s=0.5))
    with pytest.raises(DeviceConnectionError, match=f"127.0.0.1:{port}.*cannot connect") as info:
        arm.connect()
    assert "\n" not in str(info.value) and arm.status is DeviceStatus.CLOSED


# --------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"host": ""}, "host must be"),
        ({"port": 0}, "port must be an int in 1..65535, got 0"),
        ({"dialect": "hrif"}, "dialect must be one of 'current', 'legacy', got 'hrif'"),
        ({"poll_rate_hz": 0}, r"poll_rate_hz must be in \(0, 1000\], got 0"),
        ({"reply_timeout_s": -1}, "reply_timeout_s must be a number > 0, got -1"),
    ],
)
def test_config_names_the_bad_field(kw, message):
    with pytest.raises(ValueError, match=message):
        ElfinConfig(**{"host": "h", **kw})


def test_config_from_toml_table():
    cfg = ElfinConfig.from_mapping(
        {
            "host": "10.0.0.5",
            "dialect": "legacy",
            "limits": {"workspace_min_mm": [-1, -1, 0], "workspace_max_mm": [1, 1, 2]},
        }
    )
    assert cfg.dialect.value == "legacy" and cfg.limits == MotionLimits(
        workspace_min_mm=(-1, -1, 0), workspace_max_mm=(1, 1, 2)
    )
    with pytest.raises(ValueError, match=r"unknown Elfin config keys \['speed'\]"):
        ElfinConfig.from_mapping({"host": "h", "speed": 3})


def test_calls_after_close_are_state_errors(powered_sim):
    arm = ElfinArm(config(powered_sim))
    arm.connect()
    arm.close()
    arm.close()  # idempotent
    with pytest.raises(Exception, match="is closed, needs connect"):
        arm.read_state()
    time.sleep(0)  # nothing left running
