"""RegulatorSim: a real pymodbus server per profile, first-order lag, pressure sink, fault injection."""

from __future__ import annotations

import math
import os
import struct
import threading
from collections.abc import Iterator

import pytest
from pymodbus.client import ModbusSerialClient, ModbusTcpClient
from pymodbus.exceptions import ModbusIOException

from drivers.regulator.profile import load_profile, shipped_profiles
from sim.devices.regulator import PtyLink, RegulatorSim


class ManualClock:
    """A clock that only moves when told (physics checked without wall-clock timing)."""

    def __init__(self) -> None:
        self.t_ns = 1_000_000_000

    def now_ns(self) -> int:
        return self.t_ns

    def sleep_until_ns(self, t_ns: int) -> None:
        self.t_ns = max(self.t_ns, t_ns)


def client_for(sim: RegulatorSim, timeout_s: float = 0.2) -> ModbusTcpClient | ModbusSerialClient:
    if sim.server.transport == "tcp":
        client: ModbusTcpClient | ModbusSerialClient = ModbusTcpClient(
            "127.0.0.1", port=sim.server.port, timeout=timeout_s, retries=0
        )
    else:
        path = sim.url.split("://", 1)[1].split("?", 1)[0]
        client = ModbusSerialClient(path, baudrate=19200, timeout=timeout_s, retries=0)
    assert client.connect()
    return client


@pytest.fixture(params=["tcp", "rtu"])
def festo(request: pytest.FixtureRequest) -> Iterator[RegulatorSim]:
    with RegulatorSim("festo_pgva", transport=request.param, time_constant_s=0.0) as sim:
        yield sim


@pytest.mark.parametrize("profile", ["alicat_pc", "festo_pgva", "generic"])
@pytest.mark.parametrize("transport", ["tcp", "rtu"])
def test_each_shipped_profile_is_served(profile: str, transport: str) -> None:
    p = load_profile(profile)
    with RegulatorSim(profile, transport=transport, time_constant_s=0.0) as sim:  # type: ignore[arg-type]
        assert sim.url.startswith(f"{transport}://")
        client = client_for(sim)
        try:
            words = list(p.setpoint.encode_bar(0.12))
            if p.setpoint.write_function == 6:
                assert not client.write_register(p.setpoint.address, words[0], device_id=1).isError()
            else:
                assert not client.write_registers(p.setpoint.address, words, device_id=1).isError()
            read = (
                client.read_input_registers
                if p.pressure.read_function == 4
                else client.read_holding_registers
            )
            rr = read(p.pressure.address, count=p.pressure.count, device_id=1)
            assert p.pressure.decode_bar(rr.registers) == pytest.approx(0.12, abs=1e-6)
            # a register the profile does not define is an illegal data address
            assert read(p.pressure.address + 300, count=1, device_id=1).exception_code == 2
        finally:
            client.close()
    assert sim.writes[0].address == p.setpoint.address


def test_first_order_lag_with_a_manual_clock() -> None:
    clock = ManualClock()
    with RegulatorSim("alicat_pc", time_constant_s=0.03, clock=clock) as sim:  # type: ignore[arg-type]
        client = client_for(sim)
        try:
            client.write_registers(
                1009, list(load_profile("alicat_pc").setpoint.encode_bar(0.15)), device_id=1
            )
            assert sim.pressure_bar == 0.0
            clock.t_ns += 30_000_000  # one time constant
            assert sim.pressure_bar == pytest.approx(0.15 * (1 - math.exp(-1)), rel=1e-6)
            clock.t_ns += 30_000_000
            rr = client.read_holding_registers(1202, count=2, device_id=1)
            psi = struct.unpack(">f", struct.pack(">HH", *rr.registers))[0]
            assert psi * 0.0689475729 == pytest.approx(0.15 * (1 - math.exp(-2)), rel=1e-5)
            # a new setpoint restarts the lag from wherever the pressure is
            client.write_registers(1009, [0, 0], device_id=1)
            clock.t_ns += 30_000_000
            assert sim.pressure_bar == pytest.approx(0.15 * (1 - math.exp(-2)) * math.exp(-1), rel=1e-6)
        finally:
            client.close()


def test_pressure_sink_follows_the_setpoint() -> None:
    seen: list[float] = []
    got_there = threading.Event()

    def sink(bar: float) -> None:
        seen.append(bar)
        if bar > 0.149:
            got_there.set()

    with RegulatorSim("festo_pgva", time_constant_s=0.02, pressure_sink=sink, sink_rate_hz=500.0) as sim:
        client = client_for(sim)
        try:
            client.write_register(4112, 150, device_id=1)
            assert got_there.wait(5.0)
        finally:
            client.close()
    rising = [p for p in seen if p > 0]
    assert rising == sorted(rising) and 0 < rising[0] < 0.15
    assert sim.sink_error is None


def test_alicat_commands_vent_hold_resume_and_report_results() -> None:
    with RegulatorSim("alicat_pc", time_constant_s=0.0) as sim:
        client = client_for(sim)
        try:
            client.write_registers(
                1009, list(load_profile("alicat_pc").setpoint.encode_bar(0.1)), device_id=1
            )
            client.write_registers(999, [6, 3], device_id=1)
            assert sim.mode == "vent" and sim.pressure_bar == 0.0
            assert client.read_holding_registers(999, count=1, device_id=1).registers == [0]
            client.write_registers(999, [6, 0], device_id=1)
            assert sim.mode == "follow" and sim.pressure_bar == pytest.approx(0.1)
            client.write_registers(999, [77, 1], device_id=1)
            assert client.read_holding_registers(999, count=1, device_id=1).registers == [32769]
            # a float setpoint must be written whole
            assert client.write_registers(1010, [0], device_id=1).exception_code == 2
        finally:
            client.close()


def test_setpoint_outside_the_device_range_is_an_illegal_value(festo: RegulatorSim) -> None:
    client = client_for(festo)
    try:
        assert client.write_register(4112, 500, device_id=1).exception_code == 3  # +500 mbar > 450
        assert festo.setpoint_bar == 0.0
        assert not client.write_register(4112, (-300) & 0xFFFF, device_id=1).isError()
        assert festo.setpoint_bar == pytest.approx(-0.3)
    finally:
        client.close()


def test_fault_exception_on_chosen_functions(festo: RegulatorSim) -> None:
    client = client_for(festo)
    try:
        festo.inject("exception", functions=(4,), exception_code=6, count=1)
        assert client.read_input_registers(271, count=1, device_id=1).exception_code == 6
        assert not client.read_input_registers(271, count=1, device_id=1).isError()  # count ran out
        festo.inject("exception", functions=(6,))
        assert client.write_register(4112, 100, device_id=1).exception_code == 4
        assert not client.read_input_registers(271, count=1, device_id=1).isError()
    finally:
        client.close()


def test_fault_no_reply(festo: RegulatorSim) -> None:
    client = client_for(festo, timeout_s=0.1)
    try:
        festo.inject("no_reply", count=1)
        with pytest.raises(ModbusIOException):
            client.read_input_registers(271, count=1, device_id=1)
    finally:
        client.close()


def test_fault_slow_reply_arrives_after_the_delay() -> None:
    with RegulatorSim("festo_pgva") as sim:
        impatient = client_for(sim, timeout_s=0.05)
        try:
            sim.inject("slow", delay_s=0.3, count=1)
            with pytest.raises(ModbusIOException):
                impatient.read_input_registers(271, count=1, device_id=1)
        finally:
            impatient.close()
        patient = client_for(sim, timeout_s=3.0)
        try:
            sim.inject("slow", delay_s=0.3, count=1)
            assert not patient.read_input_registers(271, count=1, device_id=1).isError()
        finally:
            patient.close()


def test_busy_flag_after_writes_and_held_by_a_fault() -> None:
    clock = ManualClock()
    with RegulatorSim("festo_pgva", busy_time_s=0.05, clock=clock) as sim:  # type: ignore[arg-type]
        client = client_for(sim)
        try:
            assert client.read_input_registers(262, count=1, device_id=1).registers == [0]
            client.write_register(4112, 100, device_id=1)
            assert client.read_input_registers(262, count=1, device_id=1).registers == [1]
            clock.t_ns += 60_000_000
            assert client.read_input_registers(262, count=1, device_id=1).registers == [0]
            sim.inject("busy")
            assert client.read_input_registers(262, count=1, device_id=1).registers == [1]
            sim.clear_faults()
            assert client.read_input_registers(262, count=1, device_id=1).registers == [0]
        finally:
            client.close()


def test_stop_frees_the_port_and_the_pty() -> None:
    with RegulatorSim("generic") as sim:
        port = sim.server.port
    with RegulatorSim("generic", port=port) as again:
        assert again.server.port == port
    fds_before = len(os.listdir("/proc/self/fd"))
    link = PtyLink()
    link.close()
    assert len(os.listdir("/proc/self/fd")) == fds_before


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="time_constant_s"):
        RegulatorSim("generic", time_constant_s=-1.0)
    with pytest.raises(ValueError, match="kind must be"):
        RegulatorSim("generic").inject("explode")  # type: ignore[arg-type]
    assert set(shipped_profiles()) == {"alicat_pc", "festo_pgva", "generic"}
