"""A sim force session streams one servo set-point per control period and records six named joints;
with servo mode off the same loop falls back to short moves."""

from __future__ import annotations

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from protocol_testkit import write_fast_bench

from rig.bench_config import load_bench_config
from rig.protocol.files import load_protocol
from rig.protocol.run import run_protocol


def _read(path):
    phases, commands, joints = [], [], []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages(
            topics=["/session/events", "/arm/command", "/arm/joints"]
        ):
            if channel.topic == "/session/events":
                if msg.kind in ("phase", "session_end"):
                    phases.append((message.log_time, msg.detail if msg.kind == "phase" else "end"))
            elif channel.topic == "/arm/command":
                commands.append((message.log_time, msg.command))
            else:
                joints.append((list(msg.name), list(msg.position)))
    return phases, commands, joints


@pytest.mark.slow
@pytest.mark.parametrize("servo", [True, False])
def test_force_hold_streams_set_points_at_the_control_rate_or_falls_back(tmp_path, servo):
    bench = write_fast_bench(tmp_path)
    text = bench.read_text(encoding="utf-8")
    bench.write_text(text.replace('[devices.arm]\ntype = "sim"', f'[devices.arm]\ntype = "sim"\nservo = {str(servo).lower()}'),
                     encoding="utf-8")  # fmt: skip
    protocol = load_protocol(
        "force_positioning", overrides=["trials=[{ point_mm = [0.0, 0.0], hold = 'force', lock_s = 1.0 }]"]
    ).quick()
    result = run_protocol(protocol, load_bench_config(bench), tmp_path, camera=False, seed=3)
    assert result.status == "completed"
    phases, commands, joints = _read(result.path)
    ((lock_start, lock_end),) = [(t, phases[i + 1][0]) for i, (t, n) in enumerate(phases[:-1]) if n == "lock"]
    in_lock = [c for t, c in commands if lock_start <= t < lock_end]
    periods = round((lock_end - lock_start) / 1e7)  # 10 ms control periods
    if servo:
        assert "StartServo" in [c for _, c in commands]
        assert in_lock.count("PushServoP") >= 0.95 * periods and "MoveL" not in in_lock
    else:
        assert "PushServoP" not in [c for _, c in commands] and in_lock.count("MoveL") > 0
    names, position = joints[len(joints) // 2]
    assert names == [f"joint{i}" for i in range(1, 7)] and len(position) == 6
    assert all(n == names and len(p) == 6 for n, p in joints)
