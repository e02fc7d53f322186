"""``rig regulator`` end to end against the pymodbus simulator: pump to MCAP, vent, sim, and bad input."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from mcap_ros2.reader import read_ros2_messages

import rig.cli.main
from sim.devices.regulator import RegulatorSim


@pytest.fixture(autouse=True)
def regulator_subcommand(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make sure ``rig.cli.main`` has the regulator group (the lead wires it in permanently)."""
    modules = list(rig.cli.main.SUBCOMMAND_MODULES)
    if "rig.cli.regulator" not in modules:
        modules.append("rig.cli.regulator")
    monkeypatch.setattr(rig.cli.main, "SUBCOMMAND_MODULES", modules)


@pytest.fixture
def festo() -> Iterator[RegulatorSim]:
    with RegulatorSim("festo_pgva") as sim:
        yield sim


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = rig.cli.main.main(["regulator", *args])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


def test_help_lists_the_actions(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        rig.cli.main.main(["regulator", "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "pump" in out and "vent" in out and "sim" in out


def test_pump_records_setpoints_and_pressure(
    festo: RegulatorSim, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_file = tmp_path / "pump.mcap"
    code, out, err = run(["pump", "--modbus", festo.url, "--profile", "festo_pgva", "--seconds", "1.5",
                          "--out", str(out_file)], capsys)  # fmt: skip
    assert code == 0, err
    assert "6 setpoint writes" in out and "spectrum peak" in out
    assert festo.setpoint_bar == 0.0
    setpoints = list(read_ros2_messages(str(out_file), topics=["/regulator/setpoint"]))
    pressures = list(read_ros2_messages(str(out_file), topics=["/regulator/pressure"]))
    assert len(pressures) > 10
    values = [m.ros_msg.fluid_pressure for m in setpoints]
    assert values[:6] == pytest.approx([15000.0, 0.0] * 3)  # Pa
    # recorded edges keep their 250 ms spacing (the strict 5 ms check is in test_regulator_pump.py;
    # here 20 ms leaves room for an in-process simulator and a VM paused by its host)
    intervals = np.diff([m.log_time_ns for m in setpoints[:6]])
    assert np.all(np.abs(intervals - 250_000_000) <= 20_000_000), intervals


def test_vent(capsys: pytest.CaptureFixture[str]) -> None:
    with RegulatorSim("alicat_pc") as sim:
        code, out, _ = run(["vent", "--modbus", sim.url, "--profile", "alicat_pc"], capsys)
        assert code == 0 and "vented alicat_pc" in out
        assert sim.mode == "vent" and sim.writes[-1].values == (6, 3)


def test_unknown_profile(festo: RegulatorSim, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(["pump", "--modbus", festo.url, "--profile", "smc_itv", "--seconds", "1"], capsys)
    assert code == 2
    assert "shipped profile name (alicat_pc, festo_pgva, generic)" in one_line_error(err)
    assert festo.writes == []


@pytest.mark.parametrize("url", ["http://127.0.0.1:5020", "tcp://127.0.0.1:notaport", "rtu://ttyUSB0"])
def test_bad_url(url: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(["pump", "--modbus", url, "--profile", "festo_pgva", "--seconds", "1"], capsys)
    assert code == 2 and "bad Modbus URL" in one_line_error(err)


def test_nobody_listening(capsys: pytest.CaptureFixture[str]) -> None:
    with RegulatorSim("festo_pgva") as sim:
        url = sim.url
    code, _, err = run(["vent", "--modbus", url, "--profile", "festo_pgva"], capsys)
    assert code == 2 and "cannot connect" in one_line_error(err)
    code, _, err = run(["pump", "--modbus", url, "--profile", "festo_pgva", "--seconds", "1"], capsys)
    assert code == 2 and "no connection, nothing vented" in one_line_error(err)


def test_server_returning_exceptions_on_reads_is_vented(
    festo: RegulatorSim, capsys: pytest.CaptureFixture[str]
) -> None:
    festo.inject("exception", functions=(3, 4), exception_code=4)
    code, _, err = run(["pump", "--modbus", festo.url, "--profile", "festo_pgva", "--seconds", "1"], capsys)
    line = one_line_error(err)
    assert code == 2 and "Modbus exception 4 (device failure)" in line and "regulator vented" in line
    assert festo.writes and festo.writes[-1].values == (0,)


def test_server_returning_exceptions_to_everything(
    festo: RegulatorSim, capsys: pytest.CaptureFixture[str]
) -> None:
    festo.inject("exception", exception_code=4)
    code, _, err = run(["pump", "--modbus", festo.url, "--profile", "festo_pgva", "--seconds", "1"], capsys)
    line = one_line_error(err)
    assert code == 2 and "vent failed" in line


def test_server_returning_nothing(festo: RegulatorSim, capsys: pytest.CaptureFixture[str]) -> None:
    festo.inject("no_reply")
    code, _, err = run(["pump", "--modbus", festo.url, "--profile", "festo_pgva", "--seconds", "1",
                        "--timeout", "0.05"], capsys)  # fmt: skip
    line = one_line_error(err)
    assert code == 2 and "no reply to FC04" in line and "vent failed" in line


def test_server_stops_answering_mid_run_is_vented(
    festo: RegulatorSim, capsys: pytest.CaptureFixture[str]
) -> None:
    festo.inject("no_reply", functions=(4,))  # reads time out, writes (the vent) still work
    code, _, err = run(["pump", "--modbus", festo.url, "--profile", "festo_pgva", "--seconds", "1",
                        "--timeout", "0.05"], capsys)  # fmt: skip
    assert code == 2 and "regulator vented" in one_line_error(err)
    assert festo.setpoint_bar == 0.0


def test_waveform_above_max_pressure(festo: RegulatorSim, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(["pump", "--modbus", festo.url, "--profile", "festo_pgva", "--seconds", "1",
                        "--amplitude", "0.3"], capsys)  # fmt: skip
    assert code == 2 and "above --max-pressure 0.2 bar" in one_line_error(err)
    assert festo.writes == []


def test_bad_numbers(festo: RegulatorSim, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(["pump", "--modbus", festo.url, "--profile", "festo_pgva", "--seconds", "1",
                        "--freq", "0"], capsys)  # fmt: skip
    assert code == 2 and "SquareWave.freq_hz" in one_line_error(err)
    code, _, err = run(["pump", "--modbus", festo.url, "--profile", "festo_pgva", "--seconds", "1",
                        "--timeout", "-1"], capsys)  # fmt: skip
    assert code == 2 and "RegulatorConfig.timeout_s" in one_line_error(err)


@pytest.mark.subprocess
def test_sim_prints_its_address_and_stops_on_ctrl_c(capsys: pytest.CaptureFixture[str]) -> None:
    code = (
        "import sys, rig.cli.main as c\n"
        "c.SUBCOMMAND_MODULES.append('rig.cli.regulator') if 'rig.cli.regulator' not in c.SUBCOMMAND_MODULES else None\n"
        "sys.exit(c.main(sys.argv[1:]))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[3])}
    proc = subprocess.Popen([sys.executable, "-c", code, "regulator", "sim", "--profile", "alicat_pc"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)  # fmt: skip
    try:
        assert proc.stdout is not None
        url = proc.stdout.readline().strip()
        assert url.startswith("tcp://127.0.0.1:")
        code_, out, _ = run(["vent", "--modbus", url, "--profile", "alicat_pc"], capsys)
        assert code_ == 0 and "vented" in out
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=10)
        finally:  # a simulator that ignores Ctrl-C fails the test, and does not outlive it
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert proc.returncode == 0, err


def test_pump_a_table(festo: RegulatorSim, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    table = tmp_path / "beat.csv"
    table.write_text("t_s,pressure_bar\n0,0.1\n0.1,0.05\n0.2,0\n")
    code, out, err = run(["pump", "--modbus", festo.url, "--profile", "festo_pgva", "--seconds", "0.6",
                          "--table", str(table), "--period", "0.3"], capsys)  # fmt: skip
    assert code == 0, err
    assert "6 setpoint writes" in out
    assert [w.values for w in festo.writes[:6]] == [(100,), (50,), (0,)] * 2
    table.write_text("0,0\n0.1,x\n")
    code, _, err = run(["pump", "--modbus", festo.url, "--profile", "festo_pgva", "--seconds", "1",
                        "--table", str(table)], capsys)  # fmt: skip
    assert code == 2 and "expected two numbers" in one_line_error(err)
