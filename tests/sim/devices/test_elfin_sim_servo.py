"""The Elfin controller simulator's servo mode on the wire: StartServo, pushes, step limits, watchdog."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from drivers.elfin.codec import Reply, ReplyFramer, ReplyStatus
from sim.devices.elfin import ElfinSimConfig, ElfinSimulator, FailCode

HOME = (0.0, 0.0, 185.0, 0.0, 0.0, 0.0)


class Client:
    """A bare protocol client: one request, one framed reply."""

    def __init__(self, sim: ElfinSimulator):
        self.sock = socket.create_connection(sim.address, timeout=5.0)
        self.framer = ReplyFramer()
        self.queue: list = []

    def ask(self, raw: bytes) -> Reply:
        self.sock.sendall(raw)
        while not self.queue:
            data = self.sock.recv(4096)
            assert data, "simulator closed the connection"
            self.queue += self.framer.feed(data)
        return self.queue.pop(0)

    def fsm(self) -> int:
        return int(self.ask(b"ReadCurFSM,0,;").values[0])

    def pose(self) -> np.ndarray:
        return np.array([float(v) for v in self.ask(b"ReadActPos,0,;").values], dtype=float)


def push(pose) -> bytes:
    return ("PushServoP,0," + ",".join(f"{v:g}" for v in pose) + ",0" * 12 + ",;").encode()


@pytest.fixture
def streaming():
    with ElfinSimulator(ElfinSimConfig(powered=True, servo_watchdog_s=30.0)) as sim:
        client = Client(sim)
        yield sim, client
        client.sock.close()


def test_pushes_are_tracked_one_period_late_and_waypoint_waits_for_the_stream_to_end(streaming):
    sim, c = streaming
    assert c.ask(b"StartServo,0,0.01,0.02,;") == Reply.ok("StartServo")
    assert c.fsm() == 25
    for k in range(1, 11):  # 0.5 mm per 10 ms period = 50 mm/s, well inside the step limit
        assert c.ask(push((0.0, 0.0, 185.0 - 0.5 * k, 0.0, 0.0, 0.0))).status is ReplyStatus.OK
    assert (
        c.ask(b"WayPoint,0,0,0,185,0,0,0,0,0,0,0,0,0,TCP,Base,10,100,0,1,0,0,0,0,0,;").fail_code
        == FailCode.NOT_READY
    )
    for _ in range(500):  # the last set-point is reached a period after it arrived
        act = c.pose()
        if abs(act[8] - 180.0) < 1e-6:
            break
        time.sleep(0.002)
    assert act[6:12] == pytest.approx((0.0, 0.0, 180.0, 0.0, 0.0, 0.0), abs=1e-6)
    assert sim.fk(act[:6]) == pytest.approx(act[6:12], abs=1e-5)  # joints and pose agree
    assert c.ask(b"GrpStop,0,;") == Reply.ok("GrpStop")
    assert c.fsm() == 33 and not sim.servo_active


def test_steps_beyond_the_limits_and_pushes_outside_servo_mode_are_refused(streaming):
    sim, c = streaming
    assert c.ask(push(HOME)).fail_code == FailCode.NOT_IN_SERVO
    c.ask(b"StartServo,0,0.01,0.02,;")
    # 5 mm in one 10 ms period is 500 mm/s, over the 250 mm/s step limit: refused, the arm holds
    assert c.ask(push((0.0, 0.0, 180.0, 0.0, 0.0, 0.0))).fail_code == FailCode.SERVO_STEP
    joints = sim.config.mount.joints(HOME, seed_deg=sim.config.ready_joints_deg)
    bent = ",".join(f"{v + (2.0 if i == 0 else 0.0):g}" for i, v in enumerate(joints))  # J1 by 2° in 10 ms
    assert c.ask(f"PushServoJ,0,{bent},;".encode()).fail_code == FailCode.SERVO_STEP
    assert sim.servo_refused_steps == 2 and c.pose()[6:12] == pytest.approx(HOME, abs=1e-6)
    assert c.ask(b"StartServo,0,2,0.02,;").fail_code == FailCode.PARAM  # period outside (0.001, 1] s


def test_the_watchdog_ends_servo_mode_when_pushes_stop():
    with ElfinSimulator(ElfinSimConfig(powered=True, servo_watchdog_s=0.05)) as sim:
        c = Client(sim)
        c.ask(b"StartServo,0,0.01,0.02,;")
        for _ in range(1000):  # no more pushes: the arm stops and the FSM returns to StandBy
            if c.fsm() == 33:
                break
            time.sleep(0.005)
        assert c.fsm() == 33 and sim.servo_watchdog_stops == 1
        assert c.ask(push((0.0, 0.0, 184.9, 0.0, 0.0, 0.0))).fail_code == FailCode.NOT_IN_SERVO
        c.sock.close()
