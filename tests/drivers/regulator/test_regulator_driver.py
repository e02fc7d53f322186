"""ModbusRegulator against real pymodbus servers over loopback TCP and RTU on a pseudo-terminal."""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymodbus.client import ModbusTcpClient
from pymodbus.simulator import DataType, SimData, SimDevice

from drivers.base import (
    DeviceConnectionError,
    DeviceEvent,
    DeviceStateError,
    PressureSample,
    SafetyError,
    Sample,
)
from drivers.clock import MONOTONIC
from drivers.regulator.driver import (
    ModbusRegulator,
    RegulatorBusyError,
    RegulatorConfig,
    RegulatorFaultError,
    RegulatorModbusError,
    RegulatorTimeoutError,
    RegulatorUrlError,
    parse_modbus_url,
)
from drivers.regulator.profile import load_profile
from sim.devices.regulator import ModbusServerThread, RegulatorSim

PROFILES = ["alicat_pc", "festo_pgva", "generic"]
TRANSPORTS = ["tcp", "rtu"]


def regulator(url: str, profile: str | Path, **options: object) -> ModbusRegulator:
    options.setdefault("max_pressure_bar", 0.2)
    return ModbusRegulator(RegulatorConfig(url=url, profile=str(profile), **options))  # type: ignore[arg-type]


def wait_for(predicate, timeout_s: float = 5.0) -> bool:  # noqa: ANN001
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


@pytest.fixture(params=TRANSPORTS)
def transport(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture
def festo(transport: str) -> Iterator[RegulatorSim]:
    with RegulatorSim("festo_pgva", transport=transport, time_constant_s=0.0) as sim:  # type: ignore[arg-type]
        yield sim


# --------------------------------------------------------------------------- URL and config


@pytest.mark.parametrize(
    ("url", "fields"),
    [
        ("tcp://10.0.0.5:5020", {"host": "10.0.0.5", "port": 5020}),
        ("tcp://plc", {"host": "plc", "port": None}),
        (
            "rtu:///dev/ttyUSB0?baud=115200&parity=e&id=3",
            {"path": "/dev/ttyUSB0", "baudrate": 115200, "parity": "E", "device_id": 3},
        ),
    ],
)
def test_parse_good_urls(url: str, fields: dict[str, object]) -> None:
    parsed = parse_modbus_url(url)
    for key, value in fields.items():
        assert getattr(parsed, key) == value


@pytest.mark.parametrize(
    ("url", "match"),
    [
        ("http://x:1", "scheme 'http' is not tcp or rtu"),
        ("/dev/ttyUSB0", "no scheme"),
        ("tcp://:502", "no host"),
        ("tcp://h:port", "port is not a number"),
        ("rtu://dev/ttyUSB0", "three slashes"),
        ("rtu:///dev/ttyUSB0?baud=fast", "baud='fast' is not an integer"),
        ("rtu:///dev/ttyUSB0?stopbits=3", "stopbits='3' is not 1/2"),
        ("tcp://h:1?baud=9600", "unknown option 'baud'"),
    ],
)
def test_bad_urls_are_one_line_errors(url: str, match: str) -> None:
    with pytest.raises(RegulatorUrlError, match=match) as info:
        parse_modbus_url(url)
    assert "\n" not in str(info.value)


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="RegulatorConfig.max_pressure_bar: expected above min_pressure_bar"):
        RegulatorConfig(url="tcp://h:1", profile="generic", max_pressure_bar=-1.0)
    with pytest.raises(ValueError, match="RegulatorConfig.timeout_s: expected a number > 0, got 0"):
        RegulatorConfig(url="tcp://h:1", profile="generic", max_pressure_bar=1.0, timeout_s=0)
    with pytest.raises(RegulatorUrlError):
        RegulatorConfig(url="udp://h:1", profile="generic", max_pressure_bar=1.0)


# --------------------------------------------------------------------------- reads and writes


@pytest.mark.parametrize("profile", PROFILES)
def test_setpoint_write_and_pressure_read(profile: str, transport: str) -> None:
    with RegulatorSim(profile, transport=transport, time_constant_s=0.0) as sim:  # type: ignore[arg-type]
        reg = regulator(sim.url, profile)
        samples: list[Sample] = []
        reg.subscribe(samples.append)
        with reg:
            before = time.monotonic_ns()
            reg.set_pressure(0.15)
            after = time.monotonic_ns()
            assert sim.setpoint_bar == pytest.approx(0.15, abs=1e-6)
            assert reg.read_pressure() == pytest.approx(0.15, abs=1e-6)
            setpoints = [s for s in samples if isinstance(s, PressureSample) and s.kind == "setpoint"]
            assert [s.pressure_bar for s in setpoints] == [0.15]
            assert before <= setpoints[0].t_host_ns <= after
            if reg.profile.status is not None:
                assert not reg.read_status().busy


def test_setpoint_above_max_is_refused_before_it_is_sent(festo: RegulatorSim) -> None:
    reg = regulator(festo.url, "festo_pgva", max_pressure_bar=0.2)
    samples: list[Sample] = []
    reg.subscribe(samples.append)
    with reg:
        written = len(festo.writes)
        for bad in (0.2001, float("nan"), float("inf"), -0.01):
            with pytest.raises(SafetyError, match="refused"):
                reg.set_pressure(bad)
        assert len(festo.writes) == written  # the server saw nothing
        assert not [s for s in samples if isinstance(s, PressureSample) and s.kind == "setpoint"]
        reg.set_pressure(0.2)
        assert len(festo.writes) == written + 1


def test_device_range_and_encoding_limits_are_refused_too(festo: RegulatorSim) -> None:
    with regulator(festo.url, "festo_pgva", max_pressure_bar=5.0) as reg:
        written = len(festo.writes)
        with pytest.raises(SafetyError, match="device range limit 0.45 bar"):
            reg.set_pressure(0.5)
        assert len(festo.writes) == written


def _raw_server(registers: dict[int, int], transport: str, tables: str = "shared") -> ModbusServerThread:
    """A server holding exactly ``registers`` (PDU address → value), numbered from 0 like every server."""
    blocks = [SimData(a, values=v, datatype=DataType.REGISTERS) for a, v in sorted(registers.items())]
    device = SimDevice(id=0, simdata=blocks)
    server = ModbusServerThread(device, transport=transport)  # type: ignore[arg-type]
    server.start()
    return server


def test_one_based_profile_reads_the_right_register_on_a_zero_based_server(
    tmp_path: Path, transport: str
) -> None:
    # the off-by-one trap: manual register 101 is PDU address 100, not 101 (nor 102)
    server = _raw_server({99: 111, 100: 222, 101: 333, 199: 0, 200: 0, 201: 0}, transport)
    try:
        for numbering, pressure, setpoint in ((1, 101, 201), (0, 100, 200)):
            path = tmp_path / f"n{numbering}.toml"
            path.write_text(
                f'name = "n{numbering}"\nregister_numbering = {numbering}\ntables = "shared"\n'
                f'[setpoint]\nregister = {setpoint}\ndata_type = "uint16"\nwrite_function = 6\nunit = "mbar"\n'
                f'[pressure]\nregister = {pressure}\ndata_type = "uint16"\nread_function = 3\nunit = "mbar"\n'
            )
            reg = regulator(server.url, path, max_pressure_bar=1.0)
            reg.connect()
            try:
                assert reg.read_pressure() == pytest.approx(0.222)
            finally:
                reg.close()
    finally:
        server.stop()


def test_alicat_profile_reads_pressure_and_status_from_literal_pdu_addresses(transport: str) -> None:
    hi, lo = struct.unpack(">HH", struct.pack(">f", 2.0))  # 2.0 psi at PDU 1202-1203 (manual 1203-1204)
    words = {1199: 0xDEAD, 1200: 0x0000, 1201: 1 << 8, 1202: hi, 1203: lo, 1204: 0xBEEF, 1009: 0, 1010: 0}
    server = _raw_server(words, transport)
    try:
        reg = regulator(server.url, "alicat_pc")
        reg.connect()
        try:
            assert reg.read_pressure() == pytest.approx(2.0 * 0.0689475729, rel=1e-6)
            assert reg.read_status().flags == {"pid_hold"}
        finally:
            reg.close()
    finally:
        server.stop()


def test_wrong_numbering_gives_exception_2_with_a_hint(tmp_path: Path, transport: str) -> None:
    text = (Path(__file__).parents[3] / "drivers/regulator/profiles/alicat_pc.toml").read_text()
    path = tmp_path / "alicat0.toml"
    path.write_text(text.replace("register_numbering = 1", "register_numbering = 0"))
    with RegulatorSim("alicat_pc", transport=transport) as sim:  # type: ignore[arg-type]
        reg = regulator(sim.url, path)
        reg.connect()
        try:
            with pytest.raises(
                RegulatorModbusError, match="exception 2 \\(illegal data address\\).*check register_numbering"
            ) as info:
                reg.read_pressure()
            assert (info.value.function, info.value.address, info.value.exception_code) == (3, 1203, 2)
        finally:
            reg.close()


# --------------------------------------------------------------------------- vent, stop, faults


def test_alicat_vent_exhausts_and_the_next_setpoint_resumes(transport: str) -> None:
    with RegulatorSim("alicat_pc", transport=transport) as sim, regulator(sim.url, "alicat_pc") as reg:  # type: ignore[arg-type]
        reg.set_pressure(0.1)
        reg.vent()
        assert sim.mode == "vent" and sim.setpoint_bar == 0.0
        assert sim.writes[-1].values == (6, 3) and sim.writes[-1].address == 999
        reg.set_pressure(0.1)
        assert sim.mode == "follow" and sim.setpoint_bar == pytest.approx(0.1)


def test_command_result_code_is_checked(tmp_path: Path) -> None:
    text = (Path(__file__).parents[3] / "drivers/regulator/profiles/alicat_pc.toml").read_text()
    path = tmp_path / "alicat_bad_vent.toml"
    path.write_text(text.replace("values = [6, 3]", "values = [6, 9]"))
    with RegulatorSim("alicat_pc") as sim:
        reg = regulator(sim.url, path)
        reg.connect()
        try:
            with pytest.raises(RegulatorFaultError, match="command vent returned result code 32769"):
                reg.vent()
        finally:
            reg.close()


def test_stop_vents(festo: RegulatorSim) -> None:
    reg = regulator(festo.url, "festo_pgva")
    reg.connect()
    reg.configure()
    reg.start()
    reg.set_pressure(0.15)
    assert festo.setpoint_bar == pytest.approx(0.15)
    reg.stop()
    assert festo.setpoint_bar == 0.0
    reg.close()


def test_poll_thread_streams_measured_pressure(festo: RegulatorSim) -> None:
    reg = regulator(festo.url, "festo_pgva", poll_rate_hz=100.0)
    measured: list[PressureSample] = []
    reg.subscribe(
        lambda s: measured.append(s) if isinstance(s, PressureSample) and s.kind == "measured" else None
    )
    with reg:
        reg.start()
        reg.set_pressure(0.1)
        assert wait_for(lambda: any(s.pressure_bar == pytest.approx(0.1) for s in measured))
    seqs = [s.seq for s in measured]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)


def test_modbus_exception_is_typed_and_one_line(festo: RegulatorSim) -> None:
    with regulator(festo.url, "festo_pgva") as reg:
        festo.inject("exception", functions=(4,), exception_code=4)
        with pytest.raises(RegulatorModbusError) as info:
            reg.read_pressure()
        err = info.value
        assert (err.function, err.address, err.exception_code) == (4, 271, 4)
        assert "Modbus exception 4 (device failure) to FC04 read of the pressure, register 271" in str(err)
        assert "\n" not in str(err)
        festo.clear_faults()
        assert reg.read_pressure() == 0.0


def test_no_reply_is_a_timeout_and_the_link_recovers(festo: RegulatorSim) -> None:
    with regulator(festo.url, "festo_pgva", timeout_s=0.05) as reg:
        festo.inject("no_reply")
        with pytest.raises(
            RegulatorTimeoutError, match="no reply to FC04 read of the pressure.*within 0.05 s × 2 tries"
        ) as info:
            reg.read_pressure()
        assert (info.value.function, info.value.address) == (4, 271)
        festo.clear_faults()
        reg.set_pressure(0.1)
        assert festo.setpoint_bar == pytest.approx(0.1)


def test_failed_setpoint_write_vents(festo: RegulatorSim) -> None:
    with regulator(festo.url, "festo_pgva", timeout_s=0.05) as reg:
        reg.set_pressure(0.1)
        festo.inject("no_reply", count=2)  # the write and its retry get no reply; the vent does
        with pytest.raises(RegulatorTimeoutError, match="FC06 write of setpoint 0.15 bar"):
            reg.set_pressure(0.15)
        assert festo.setpoint_bar == 0.0


def test_slow_reply_times_out_then_recovers(festo: RegulatorSim) -> None:
    with regulator(festo.url, "festo_pgva", timeout_s=0.05) as reg:
        festo.inject("slow", delay_s=0.3, count=2)
        with pytest.raises(RegulatorTimeoutError):
            reg.read_pressure()
        time.sleep(0.5)  # let the late replies arrive and be discarded
        assert reg.read_pressure() == 0.0


def test_busy_held_faults_and_vents(festo: RegulatorSim) -> None:
    reg = regulator(festo.url, "festo_pgva", busy_timeout_s=0.1, status_every=1, poll_rate_hz=50.0)
    events: list[DeviceEvent] = []
    reg.subscribe(lambda s: events.append(s) if isinstance(s, DeviceEvent) else None)
    with reg:
        reg.set_pressure(0.1)
        festo.inject("busy")
        reg.start()
        assert wait_for(lambda: reg.error is not None)
        assert isinstance(reg.error, RegulatorBusyError)
        assert wait_for(lambda: [e.kind for e in events][-2:] == ["error", "vent"])
        assert festo.setpoint_bar == 0.0
        with pytest.raises(DeviceStateError, match="stopped after a fault"):
            reg.set_pressure(0.1)


def test_status_fault_vents_alicat(transport: str) -> None:
    with RegulatorSim("alicat_pc", transport=transport) as sim:  # type: ignore[arg-type]
        reg = regulator(sim.url, "alicat_pc", status_every=1)
        with reg:
            reg.set_pressure(0.1)
            sim.flags.add("over_pressure_limit")
            reg.start()
            assert wait_for(lambda: reg.error is not None)
            assert isinstance(reg.error, RegulatorFaultError) and "over_pressure_limit" in str(reg.error)
            assert wait_for(lambda: sim.mode == "vent")


def test_measured_overpressure_faults_and_vents() -> None:
    # a second client (TCP only: the pty end is exclusive) drives the pressure above the driver's limit
    with RegulatorSim("festo_pgva", time_constant_s=0.0) as sim:
        reg = regulator(sim.url, "festo_pgva", max_pressure_bar=0.2, overpressure_margin_bar=0.05)
        with reg:
            reg.start()
            other = ModbusTcpClient("127.0.0.1", port=sim.server.port)
            other.connect()
            other.write_register(4112, 300, device_id=1)  # 300 mbar from someone else
            other.close()
            assert wait_for(lambda: reg.error is not None)
            assert isinstance(reg.error, SafetyError) and "measured 0.3 bar is above" in str(reg.error)
            assert wait_for(lambda: sim.setpoint_bar == 0.0)


def test_configure_failure_vents_where_it_can(festo: RegulatorSim) -> None:
    festo.inject("exception", functions=(4,))
    reg = regulator(festo.url, "festo_pgva")
    reg.connect()
    try:
        with pytest.raises(RegulatorModbusError, match="FC04"):
            reg.configure()
        assert festo.writes and festo.writes[-1].values == (0,)  # the vent went out
    finally:
        reg.close()


def test_connect_failures_are_connection_errors(tmp_path: Path) -> None:
    with RegulatorSim("festo_pgva") as sim:
        port = sim.server.port
    with pytest.raises(DeviceConnectionError, match="cannot connect to tcp://127.0.0.1"):
        regulator(f"tcp://127.0.0.1:{port}", "festo_pgva").connect()
    with pytest.raises(DeviceConnectionError, match="cannot connect to rtu://"):
        regulator(f"rtu://{tmp_path}/ttyNONE", "alicat_pc").connect()


def test_tcp_reconnects_after_the_server_restarts() -> None:
    sim = RegulatorSim("festo_pgva").start()
    port = sim.server.port
    reg = regulator(sim.url, "festo_pgva")
    events: list[DeviceEvent] = []
    reg.subscribe(lambda s: events.append(s) if isinstance(s, DeviceEvent) else None)
    reg.connect()
    try:
        reg.set_pressure(0.1)
        sim.stop()
        sim = RegulatorSim("festo_pgva", port=port).start()
        reg.set_pressure(0.12)
        assert sim.setpoint_bar == pytest.approx(0.12)
        assert "reconnect" in [e.kind for e in events]
    finally:
        reg.close()
        sim.stop()


def test_reserve_bus_holds_off_other_threads(festo: RegulatorSim) -> None:
    with regulator(festo.url, "festo_pgva") as reg:
        done = threading.Event()
        with reg.reserve_bus():
            worker = threading.Thread(target=lambda: (reg.read_pressure(), done.set()))
            worker.start()
            assert not done.wait(0.1)  # the read waits for the reservation
            reg.set_pressure(0.1)  # the holder itself may use the bus
        worker.join(2.0)
        assert done.is_set()


def test_profiles_shipped_match_the_list() -> None:
    assert all(load_profile(p).name == p for p in PROFILES)


def test_poller_keeps_quiet_before_an_announced_write(festo: RegulatorSim) -> None:
    reg = regulator(festo.url, "festo_pgva", poll_rate_hz=100.0)
    measured: list[int] = []
    reg.subscribe(
        lambda s: (
            measured.append(s.t_host_ns) if isinstance(s, PressureSample) and s.kind == "measured" else None
        )
    )
    with reg:
        reg.start()
        deadline = time.monotonic_ns() + 300_000_000
        reg.announce_write(deadline, quiet_s=0.15)
        MONOTONIC.sleep_until_ns(deadline)
        reg.set_pressure(0.1)
        assert wait_for(lambda: any(t > deadline for t in measured))
    quiet = [
        t for t in measured if deadline - 130_000_000 <= t < deadline
    ]  # 20 ms for a read already on the wire
    assert quiet == [], [(t - deadline) / 1e6 for t in quiet]
    assert any(t < deadline - 150_000_000 for t in measured)  # it did poll before the quiet time
