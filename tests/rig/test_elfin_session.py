"""A recorded Elfin session over loopback: a poke with a dropped link reads back intact, the gap marked."""

from __future__ import annotations

import threading

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from drivers.base import ArmStateSample, DeviceEvent
from drivers.elfin.driver import ElfinArm, ElfinConfig
from rig.record.recorder import EVENTS_TOPIC, Recorder
from sim.devices.elfin import ElfinSimConfig, ElfinSimulator


def read(path, topic):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(m, d) for _, _, m, d in reader.iter_decoded_messages(topic)]


def test_poke_session_with_a_dropped_link_is_recorded_and_marks_the_gap(tmp_path):
    path = tmp_path / "elfin.mcap"
    samples: list[ArmStateSample] = []
    gap = threading.Event()

    def watch(item):
        if isinstance(item, ArmStateSample):
            samples.append(item)
        elif isinstance(item, DeviceEvent) and item.kind == "gap":
            gap.set()

    with ElfinSimulator(ElfinSimConfig()) as sim, Recorder(path, block_when_full=True) as rec:
        arm = ElfinArm(ElfinConfig(host=sim.host, port=sim.port, reconnect_interval_s=0.02))
        rec.attach(arm)
        arm.subscribe(watch)
        with arm:
            arm.start()
            arm.power_up()
            arm.move_linear((0.0, 0.0, 180.0, 0.0, 0.0, 0.0), speed_mm_s=20)
            arm.wait_until_idle(timeout_s=10)
            sim.drop_connections()  # mid-session
            assert gap.wait(10.0)
            arm.move_relative("z", -5.0, speed_mm_s=10)
            arm.wait_until_idle(timeout_s=10)
            arm.move_linear((0.0, 0.0, 185.0, 0.0, 0.0, 0.0), speed_mm_s=20)
            arm.wait_until_idle(timeout_s=10)
        n_samples = len(samples)

    states = read(path, "/arm/state")
    assert len(states) == n_samples and len(read(path, "/arm/pose")) == n_samples
    assert [m.sequence for m, _ in states] == list(range(n_samples))
    assert all(a.log_time <= b.log_time for (a, _), (b, _) in zip(states, states[1:], strict=False))
    commands = [d.command for _, d in read(path, "/arm/command")]
    assert commands == ["Electrify", "StartMaster", "GrpPowerOn", "WayPoint", "WayPoint", "WayPoint"]
    events = [(d.source, d.kind, m.log_time) for m, d in read(path, EVENTS_TOPIC)]
    kinds = [k for s, k, _ in events if s == "arm"]
    assert kinds[:2] == ["link_lost", "gap"]
    lost_t, gap_t = (t for s, k, t in events if k in ("link_lost", "gap"))
    in_gap = [m for m, _ in states if lost_t < m.log_time < gap_t]
    assert in_gap == [] and any(m.log_time > gap_t for m, _ in states)  # the hole is exactly bracketed
