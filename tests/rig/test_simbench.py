"""The real drivers against the protocol-level simulators, all backed by one paced phantom.

A poke through the Elfin driver on loopback TCP must show up as force in the SRI driver on a
pseudo-terminal, and the regulator's pumping through Modbus TCP must move the chamber — one
recorded session, no in-process twins in the path.
"""

import time

import numpy as np
import pytest

from drivers.elfin.driver import ElfinArm, ElfinConfig
from drivers.regulator.config import RegulatorConfig
from drivers.regulator.driver import ModbusRegulator
from drivers.regulator.pump import Pump
from drivers.regulator.waveform import SquareWave
from drivers.sri.config import SriConfig
from drivers.sri.driver import SriFtSensor
from rig.record.recorder import Recorder
from rig.session.reader import SessionReader
from rig.simbench import ProtocolSimBench
from sim.phantom import HOME_POSE, SLAB_TOP_M, TOOL_LENGTH_M

CONTACT_Z = (SLAB_TOP_M + TOOL_LENGTH_M) * 1000.0


@pytest.mark.slow
def test_poke_and_pumping_through_real_drivers_and_protocol_simulators(tmp_path):
    path = tmp_path / "hil.mcap"
    with ProtocolSimBench() as bench:
        ft = SriFtSensor(SriConfig(url=bench.ft_url, baud=921600, rate_hz=500))
        arm = ElfinArm(ElfinConfig(host=bench.arm_host, port=bench.arm_port))
        regulator = ModbusRegulator(RegulatorConfig(url=bench.regulator_url, profile="festo_pgva",
                                                    max_pressure_bar=0.3))
        with Recorder(path) as rec:
            for device in (ft, arm, regulator):
                rec.attach(device)
                device.connect()
                device.configure()
            arm.power_up()
            ft.tare()
            ft.start()
            arm.start()
            regulator.start()
            pump = Pump(regulator, SquareWave(freq_hz=2.0, amplitude_bar=0.15), duration_s=4.0, realtime=False)
            pump.start()
            x, y, _, rx, ry, rz = HOME_POSE
            time.sleep(0.5)
            rec.event("phase", "push")
            arm.move_linear((x, y, CONTACT_Z - 3.0, rx, ry, rz), speed_mm_s=10.0)
            arm.wait_until_idle(10.0)
            time.sleep(0.5)
            rec.event("phase", "release")
            arm.move_linear(HOME_POSE, speed_mm_s=20.0)
            arm.wait_until_idle(10.0)
            report = pump.wait(10.0)
            for device in (ft, arm, regulator):
                device.stop()
                device.close()
            rec.add_metadata("ft_counters", ft.counters)
    reader = SessionReader(path)
    wrench = reader.stream("/ft/wrench")
    assert wrench.values[:, 2].max() > 4.0  # 3 mm into the slab: several newtons on the sensor
    assert abs(np.median(wrench.values[:200, 2])) < 0.2  # tared in free air
    pressure = reader.stream("/regulator/pressure")
    assert pressure.values[:, 0].max() > 0.1
    arm_state = reader.stream("/arm/state")
    assert arm_state.column("z").min() < CONTACT_Z - 2.5  # the welded tool really went down
    assert report.writes >= 14  # 2 Hz square wave for 4 s: 16 edges
    assert ft.counters["lost"] == 0


@pytest.mark.slow
def test_a_session_runs_on_the_real_drivers_and_their_protocol_simulators(tmp_path):
    """The runner with every role on its real driver (the SRI box cannot tare while streaming: the runner
    pauses it), the Elfin force loop streaming servo set-points."""
    import tomllib

    from rig.bench_config import parse_bench_config
    from rig.protocol.files import parse_protocol
    from rig.protocol.runner import SessionRunner
    from rig.simbench import ProtocolSimBenchConfig
    from sim.phantom import PhantomConfig

    with ProtocolSimBench(ProtocolSimBenchConfig(phantom=PhantomConfig(cellcount=(4, 4, 1)))) as sims:
        bench = parse_bench_config(tomllib.loads(f"""
[devices.ft]
type = "sri_m8128"
url = "{sims.ft_url}"
baud = 921600
rate_hz = 100
[devices.arm]
type = "elfin"
host = "{sims.arm_host}"
port = {sims.arm_port}
[devices.regulator]
type = "modbus_regulator"
url = "{sims.regulator_url}"
profile = "festo_pgva"
max_pressure_bar = 0.3
[limits]  # real time on a shared 2-core machine: this test is about the path, not the scheduler
max_pressure_bar = 0.3
stale_ft_s = 2.0
stale_arm_s = 2.0
stale_pressure_s = 2.0
watchdog_s = 2.0
"""), source="<real bench>")  # fmt: skip
        protocol = parse_protocol({"protocol": {"name": "tinyreal", "lead_in_s": 0.3, "rest_s": 0.1},
                                   "motion": {"hover_mm": 2.0},
                                   "trials": [{"force_n": 2.0, "lock_s": 0.5, "hold": "force"}]}, source="t.toml")  # fmt: skip
        runner = SessionRunner(protocol, bench, tmp_path, sim=False, camera=False)
        with runner:
            runner.devices["arm"].power_up()
            result = runner.run()
    assert (result.status, result.trip, result.backend) == ("completed", None, "real")
    reader = SessionReader(result.path)
    assert len(reader.stream("/ft/wrench").values) > 100 and len(reader.stream("/arm/state").values) > 50
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(result.path, "rb") as f:
        decoded = make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=["/arm/command"]
        )
        commands = [msg.command for *_, msg in decoded]
    assert "StartServo" in commands and commands.count("PushServoP") > 20  # the force loop streamed


def test_the_simulators_and_a_real_time_session_leave_their_startup_heap_out_of_full_collections(tmp_path):
    """A full collection holds the GIL while it walks every tracked object (60-160 ms for the simulators'
    process on a 2-core machine, replies late by as much): what exists at start is frozen out of them."""
    import gc

    from rig.simbench import ProtocolSimBenchConfig
    from sim.phantom import PhantomConfig

    gc.unfreeze()
    with ProtocolSimBench(ProtocolSimBenchConfig(phantom=PhantomConfig(cellcount=(4, 4, 1)))):
        frozen, walked = gc.get_freeze_count(), len(gc.get_objects())
    assert frozen > 20_000 and walked < frozen / 5, (frozen, walked)
