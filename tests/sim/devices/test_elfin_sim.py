"""The Elfin controller simulator on the wire (raw loopback sockets), and tracked by the MuJoCo phantom."""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest

from drivers.base import ArmStateSample
from drivers.elfin.codec import MalformedReply, Reply, ReplyFramer, ReplyStatus
from drivers.elfin.driver import ElfinArm, ElfinConfig
from sim.devices.elfin import ElfinSimConfig, ElfinSimulator, FailCode

HOME = (0.0, 0.0, 185.0, 0.0, 0.0, 0.0)
JOINTS = "0,-30,90,0,90,0"


class Client:
    """A bare protocol client: raw bytes out, framed replies in."""

    def __init__(self, sim: ElfinSimulator):
        self.sock = socket.create_connection(sim.address, timeout=5.0)
        self.framer = ReplyFramer()
        self.queue: list = []

    def send(self, raw: bytes) -> None:
        self.sock.sendall(raw)

    def recv(self) -> Reply:
        while not self.queue:
            data = self.sock.recv(4096)
            assert data, "simulator closed the connection"
            self.queue += self.framer.feed(data)
        return self.queue.pop(0)

    def ask(self, raw: bytes) -> Reply:
        self.send(raw)
        return self.recv()

    def fsm(self) -> int:
        return int(self.ask(b"ReadCurFSM,0,;").values[0])

    def wait_fsm(self, fsm: int, polls: int = 2000) -> None:
        for _ in range(polls):
            if self.fsm() == fsm:
                return
            threading.Event().wait(0.002)
        raise AssertionError(f"FSM never reached {fsm} (now {self.fsm()})")

    def close(self) -> None:
        self.sock.close()


def waypoint(pose, *, vel=20, acc=100, linear=1) -> bytes:
    p = ",".join(str(v) for v in pose)
    return f"WayPoint,0,{p},{JOINTS},TCP,Base,{vel},{acc},0,{linear},0,0,0,0,0,;".encode()


@pytest.fixture
def powered():
    with ElfinSimulator(ElfinSimConfig(powered=True)) as sim:
        client = Client(sim)
        yield sim, client
        client.close()


def fail(code: FailCode, name: str) -> Reply:
    return Reply.fail(name, code)


# --------------------------------------------------------------------------- FSM and refusals


def test_power_up_walks_the_fsm_and_refuses_steps_out_of_order():
    with ElfinSimulator() as sim:
        c = Client(sim)
        assert c.fsm() == 7  # Blackout48V
        assert c.ask(waypoint((0, 0, 190, 0, 0, 0))) == fail(FailCode.NOT_READY, "WayPoint")
        assert c.ask(b"StartMaster,0,;") == fail(FailCode.NOT_READY, "StartMaster")
        assert c.ask(b"GrpPowerOn,0,;") == fail(FailCode.NOT_READY, "GrpPowerOn")
        assert c.ask(b"Electrify,;") == Reply.ok("Electrify")  # answers once the step is done
        assert c.fsm() == 14
        assert c.ask(b"StartMaster,;") == Reply.ok("StartMaster")  # legacy form, no robot id
        assert c.fsm() == 24
        assert c.ask(b"GrpPowerOn,0,;") == Reply.ok("GrpPowerOn")
        c.wait_fsm(33)
        state = c.ask(b"ReadRobotState,0,;")
        assert state.values == ("0", "1", "0", "0", "0", "1", "0", "0", "0", "1", "1", "1", "1")
        c.close()


@pytest.mark.parametrize(
    "raw, reply",
    [
        (b"ReadCurFSM,;", fail(FailCode.FORMAT, "ReadCurFSM")),
        (b"ReadCurFSM,0,0,;", fail(FailCode.FORMAT, "ReadCurFSM")),
        (b"ReadCurFSM,1,;", fail(FailCode.ROBOT_NOT_EXIST, "ReadCurFSM")),
        (b"SetOverride,0,abc,;", fail(FailCode.PARAM, "SetOverride")),
        (b"SetOverride,0,2,;", fail(FailCode.PARAM, "SetOverride")),
        (b"Bogus,0,;", Reply.errorcmd()),
        (b"!!,;", Reply.errorcmd()),
    ],
)
def test_bad_requests_get_fail_codes_or_errorcmd(powered, raw, reply):
    _, c = powered
    assert c.ask(raw) == reply
    assert c.fsm() == 33  # and the connection carries on


def test_linear_move_runs_a_straight_line_to_the_target_and_refuses_a_second_move(powered):
    sim, c = powered
    poses: list[tuple[float, ...]] = []
    sim.flange_sink = poses.append
    target = (10.0, 0.0, 195.0, 0.0, 0.0, 0.0)
    assert c.ask(waypoint(target, vel=20, acc=100)).status is ReplyStatus.OK
    assert c.fsm() == 25
    assert c.ask(waypoint(HOME)) == fail(FailCode.NOT_READY, "WayPoint")  # rejected while moving
    c.wait_fsm(33)
    sim.flange_sink = None
    moving = [p for p in poses if p != HOME]
    assert (
        len(moving) > 5 and sim.pose == pytest.approx(target) and moving[-1] == pytest.approx(target, abs=0.5)
    )
    assert all(p[1] == 0 and p[0] == pytest.approx(p[2] - 185.0) for p in moving)  # on the line
    assert [p[2] for p in moving] == sorted(p[2] for p in moving)  # never backwards
    act = c.ask(b"ReadActPos,0,;")
    assert len(act.values) == 24 and [float(v) for v in act.values[6:12]] == pytest.approx(target)


def test_joint_waypoint_and_the_elfin_kinematics_are_consistent(powered):
    sim, c = powered
    assert c.ask(waypoint((5, 5, 190, 0, 0, 10), vel=30, acc=200, linear=0)).status is ReplyStatus.OK
    c.wait_fsm(33)
    act = [float(v) for v in c.ask(b"ReadActPos,0,;").values]
    assert act[6:12] == pytest.approx((5, 5, 190, 0, 0, 10), abs=1e-5)
    # the wire carries 6 decimals: the joints reproduce the pose to well under a micrometre
    assert sim.fk(np.array(act[:6])) == pytest.approx(act[6:12], abs=1e-5)
    home = [float(v) for v in sim.config.mount.joints(HOME, seed_deg=sim.config.ready_joints_deg)]
    assert act[:6] != pytest.approx(home, abs=0.5)  # the joints really moved (J6 by the 10° yaw)


def test_a_linear_move_out_of_reach_is_refused(powered):
    _, c = powered
    assert c.ask(waypoint((700, 0, 185, 0, 0, 0))) == fail(FailCode.UNREACHABLE, "WayPoint")
    assert c.fsm() == 33


def test_flange_source_is_what_readactpos_reports():
    tracked = (1.0, 2.0, 183.0, 0.5, 0.0, 0.0)
    with ElfinSimulator(ElfinSimConfig(powered=True), flange_source=lambda: tracked) as sim:
        c = Client(sim)
        values = [float(v) for v in c.ask(b"ReadActPos,0,;").values]
        assert values[6:12] == pytest.approx(tracked) and sim.pose == HOME
        c.close()


def test_estop_freezes_motion_and_needs_release_reset_and_enable(powered):
    sim, c = powered
    c.ask(waypoint((0, 0, 250, 0, 0, 0), vel=10, acc=100))
    c.ask(b"ReadActPos,0,;")
    sim.inject_estop()
    assert c.fsm() == 5
    state = c.ask(b"ReadRobotState,0,;").values
    assert (state[0], state[7]) == ("0", "1")  # not moving, emergency stop
    frozen = c.ask(b"ReadActPos,0,;").values
    assert c.ask(b"ReadActPos,0,;").values == frozen and not sim.moving
    assert c.ask(waypoint(HOME)) == fail(FailCode.NOT_READY, "WayPoint")
    assert c.ask(b"GrpReset,0,;") == fail(FailCode.ESTOP_ACTIVE, "GrpReset")
    sim.release_estop()
    assert c.ask(b"GrpReset,0,;") == Reply.ok("GrpReset")
    c.wait_fsm(24)  # via Reseting 19, to Disable
    c.ask(b"GrpPowerOn,0,;")
    c.wait_fsm(33)


def test_injected_error_sets_the_flag_and_code(powered):
    sim, c = powered
    sim.inject_error(77)
    state = c.ask(b"ReadRobotState,0,;").values
    assert (state[2], state[3], c.fsm()) == ("1", "77", 22)
    c.ask(b"GrpReset,0,;")
    c.wait_fsm(24)


def test_drop_connections_closes_clients_and_keeps_listening(powered):
    sim, c = powered
    assert c.fsm() == 33  # the server has taken the connection
    assert sim.drop_connections() == 1
    assert c.sock.recv(10) == b""
    c2 = Client(sim)
    assert c2.fsm() == 33 and sim.connections_accepted == 2
    c2.close()


def test_a_stalled_reply_is_withheld_and_the_next_request_answered(powered):
    sim, c = powered
    sim.stall_next_reply(command="ReadCurFSM")
    c.send(b"ReadCurFSM,0,;ReadRobotState,0,;")
    assert c.recv().name == "ReadRobotState"
    sim.stall_next_reply(delay_s=0.01)
    assert c.ask(b"ReadCurFSM,0,;") == Reply.ok("ReadCurFSM", 33)  # late, but it comes


def test_reorder_sends_another_commands_reply_first(powered):
    sim, c = powered
    sim.reorder_next_reply()
    c.send(b"ReadCurFSM,0,;")
    assert [c.recv().name, c.recv().name] == ["ReadRobotState", "ReadCurFSM"]


def test_replace_and_received_log(powered):
    sim, c = powered
    sim.clear_logs()
    sim.replace_next_reply(b"garbage,;")
    assert isinstance(c.ask(b"ReadCurFSM,0,;"), MalformedReply)  # sent as given: no status field
    assert c.ask(b"ReadCurFSM,0,;") == Reply.ok("ReadCurFSM", 33)
    assert (
        sim.bytes_received == 2 * len(b"ReadCurFSM,0,;")
        and [r.name for r in sim.requests] == ["ReadCurFSM"] * 2
    )


def test_legacy_only_simulator_speaks_the_old_commands():
    with ElfinSimulator(ElfinSimConfig(powered=True, dialect="legacy")) as sim:
        c = Client(sim)
        assert c.ask(b"ReadCurFSM,0,;") == Reply.errorcmd()
        assert c.ask(b"ReadMoveState,0,;") == Reply.ok("ReadMoveState", 0)
        assert c.ask(b"SetOverride,0,1,;").status is ReplyStatus.OK
        assert c.ask(b"MoveRelL,0,1,1,8,;").status is ReplyStatus.OK
        assert c.ask(b"ReadMoveState,0,;") == Reply.ok("ReadMoveState", 1009)
        for _ in range(2000):
            if c.ask(b"ReadMoveState,0,;").values == ("0",):
                break
            threading.Event().wait(0.002)
        assert [float(v) for v in c.ask(b"ReadPcsActualPos,0,;").values] == pytest.approx(
            (0, 8, 185, 0, 0, 0)
        )
        assert c.ask(b"MoveJ,0,0,-30,90,0,90,0,;").status is ReplyStatus.OK
        c.close()


def test_an_exception_in_the_sink_is_raised_by_stop():
    def sink(_pose):
        raise ZeroDivisionError("sink broke")

    sim = ElfinSimulator(flange_sink=sink).start()
    with pytest.raises(ZeroDivisionError, match="sink broke"):
        sim.stop()


def test_config_is_validated():
    with pytest.raises(ValueError, match="dialect must be one of"):
        ElfinSimConfig(dialect="x")
    with pytest.raises(ValueError, match="tick_hz must be > 0"):
        ElfinSimConfig(tick_hz=0)


# --------------------------------------------------------------------------- tracked by the phantom


def test_poke_through_the_driver_is_tracked_by_the_phantom_flange_within_half_a_mm():
    from sim.phantom import Phantom, PhantomConfig

    phantom = Phantom(PhantomConfig(cellcount=(4, 4, 2)), render=False)  # coarse: only the weld matters
    lock = threading.Lock()
    errors_mm: list[float] = []
    forces_n: list[float] = []

    last = {"t": time.monotonic(), "pose": np.array(HOME)}

    def sink(pose):  # from the simulator's thread: physics catches up with the wall time since the last tick
        now, target = time.monotonic(), np.array(pose)
        steps = min(10, max(1, round((now - last["t"]) / phantom.config.timestep_s)))
        with lock:
            for k in range(1, steps + 1):  # the flange moves smoothly across the sub-steps
                phantom.set_flange_pose(tuple(last["pose"] + (target - last["pose"]) * k / steps))
                phantom.step()
                errors_mm.append(math.dist(phantom.tool_pose()[:3], phantom.flange_pose()[:3]))
            forces_n.append(float(phantom.ft_wrench(include_gravity=False)[0][2]))
        last["t"], last["pose"] = now, target

    def source():
        with lock:
            return phantom.tool_pose()

    sim = ElfinSimulator(ElfinSimConfig(powered=True, tick_hz=200.0), flange_sink=sink, flange_source=source)
    samples: list[ArmStateSample] = []
    with sim, ElfinArm(ElfinConfig(host=sim.host, port=sim.port)) as arm:
        arm.subscribe(lambda s: samples.append(s) if isinstance(s, ArmStateSample) else None)
        arm.start()
        arm.move_linear(
            (0.0, 0.0, 180.0, 0.0, 0.0, 0.0), speed_mm_s=10, acc_mm_s2=100
        )  # approach: tip on surface
        arm.wait_until_idle(timeout_s=30)
        arm.move_relative("z", -5.0, speed_mm_s=5, acc_mm_s2=50)  # push 5 mm
        pushed = arm.wait_until_idle(timeout_s=30)
        n = len(samples)
        while len(samples) < n + 20:  # hold for 20 polls
            threading.Event().wait(0.01)
        with lock:
            hold_force_n = forces_n[-1]
        arm.move_linear(HOME, speed_mm_s=10, acc_mm_s2=100)  # release
        released = arm.wait_until_idle(timeout_s=30)
    phantom.close()

    print(
        f"\ntool-vs-flange tracking error: max {max(errors_mm):.3f} mm over {len(errors_mm)} steps; "
        f"hold force {hold_force_n:.2f} N; {len(samples)} polls"
    )
    assert max(errors_mm) < 0.5
    assert pushed.pose[2] == pytest.approx(175.0, abs=0.5) and released.pose[2] == pytest.approx(
        185.0, abs=0.5
    )
    assert hold_force_n > 1.0  # the push really indented the slab
    assert min(s.pose[2] for s in samples) == pytest.approx(175.0, abs=0.5)  # the polls saw the tracked tool
