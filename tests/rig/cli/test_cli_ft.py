"""``rig ft`` end to end against the M8128 simulator: stream to MCAP, tare, sim, and bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages

import rig.cli.main
from drivers.sri.codec import Command
from sim.devices.sri import SriSimulator
from sim.devices.sri_faults import SriFaults


@pytest.fixture(autouse=True)
def ft_subcommand(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make sure ``rig.cli.main`` has the ft group (the lead wires it in permanently)."""
    modules = list(rig.cli.main.SUBCOMMAND_MODULES)
    if "rig.cli.ft" not in modules:
        modules.append("rig.cli.ft")
    monkeypatch.setattr(rig.cli.main, "SUBCOMMAND_MODULES", modules)


@pytest.fixture
def sim(tmp_path: Path):
    with SriSimulator(
        wrench_source=lambda t: (1.0, 2.0, 3.0, 0.5, 0.25, 0.125), link_path=tmp_path / "tty"
    ) as s:
        yield s


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = rig.cli.main.main(["ft", *args])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


def read_session(path: Path) -> tuple[list, list, dict[str, dict[str, str]]]:
    wrench = [m for m in read_ros2_messages(str(path), topics=["/ft/wrench"])]
    events = [m.ros_msg for m in read_ros2_messages(str(path), topics=["/session/events"])]
    with open(path, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    return wrench, events, meta


def test_stream_records_wrench_events_and_counters(sim: SriSimulator, tmp_path: Path, capsys) -> None:
    out = tmp_path / "ft.mcap"
    code, stdout, _ = run(
        [
            "stream",
            "--port",
            sim.port_path,
            "--baud",
            "921600",
            "--rate",
            "500",
            "--seconds",
            "1",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 0 and "lost 0 in 0 gaps" in stdout
    wrench, events, meta = read_session(out)
    assert len(wrench) > 100 and f"{len(wrench)} samples" in stdout
    sequences = [m.sequence_count for m in wrench]
    assert sequences == list(range(sequences[0], sequences[0] + len(sequences)))  # MCAP sequence = package
    first = wrench[0].ros_msg.wrench
    assert (first.force.x, first.force.y, first.force.z, first.torque.z) == (1.0, 2.0, 3.0, 0.125)
    assert json.loads(meta["ft_counters"]["lost"]) == 0
    assert json.loads(meta["ft_counters"]["frames"]) == len(wrench)
    assert meta["ft"]["rate_hz"] == "500" and meta["ft"]["url"] == sim.port_path
    assert {"ft_stream_start", "ft_stream_stop"} <= {e.kind for e in events}


def test_tare_prints_the_zeroed_reading(sim: SriSimulator, capsys) -> None:
    code, stdout, _ = run(["tare", "--port", sim.port_path], capsys)
    assert code == 0 and stdout.startswith(f"tared {sim.port_path}; now F = (+0.0000, +0.0000, +0.0000) N")
    assert str(Command(name="ADJZF", params="1;1;1;1;1;1")) in sim.commands


def test_wrong_port_path_exit_2(tmp_path: Path, capsys) -> None:
    missing = str(tmp_path / "ttyUSB7")
    code, _, err = run(
        ["stream", "--port", missing, "--seconds", "1", "--out", str(tmp_path / "x.mcap")], capsys
    )
    assert code == 2 and missing in one_line_error(err)
    assert not (tmp_path / "x.mcap").exists()


def test_port_answering_garbage_exit_2(sim: SriSimulator, capsys) -> None:
    sim.set_faults(SriFaults(babble=True))
    code, _, err = run(["tare", "--port", sim.port_path, "--timeout", "0.3"], capsys)
    line = one_line_error(err)
    assert (
        code == 2 and sim.port_path in line and "AT+GSD=STOP" not in line and "AT+ADJZF=1;1;1;1;1;1" in line
    )


def test_missing_ack_exit_2(sim: SriSimulator, tmp_path: Path, capsys) -> None:
    sim.set_faults(SriFaults(mute=frozenset({"DCKMD"})))
    args = ["stream", "--port", sim.port_path, "--baud", "921600", "--seconds", "1", "--timeout", "0.3"]
    code, _, err = run([*args, "--out", str(tmp_path / "x.mcap")], capsys)
    line = one_line_error(err)
    assert code == 2 and sim.port_path in line and "no ACK+DCKMD to AT+DCKMD=SUM" in line


def test_rate_too_high_for_baud_exit_2(sim: SriSimulator, tmp_path: Path, capsys) -> None:
    code, _, err = run(
        [
            "stream",
            "--port",
            sim.port_path,
            "--rate",
            "1000",
            "--seconds",
            "1",
            "--out",
            str(tmp_path / "x.mcap"),
        ],
        capsys,
    )
    assert code == 2 and "rate_hz=1000" in one_line_error(err) and "baud=115200" in err


def test_link_lost_mid_recording_exit_2_and_the_file_stays_readable(
    sim: SriSimulator, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "cut.mcap"
    timer = threading.Timer(0.7, sim.vanish)  # gone for good
    timer.start()
    try:
        code, _, err = run(
            ["stream", "--port", sim.port_path, "--baud", "921600", "--rate", "500", "--seconds", "2",
             "--stall-timeout", "0.3", "--timeout", "0.2", "--out", str(out)],
            capsys,
        )  # fmt: skip
    finally:
        timer.cancel()
    line = one_line_error(err)
    assert code == 2 and sim.port_path in line and "link lost and not restored" in line
    wrench, events, meta = read_session(out)
    assert len(wrench) > 50 and f"{len(wrench)} samples up to then are in {out}" in line
    assert "link_lost" in {e.kind for e in events}
    assert json.loads(meta["ft_counters"]["link_losses"]) == 1


def test_every_ft_command_has_help() -> None:
    for argv in (
        ["ft", "--help"],
        ["ft", "stream", "--help"],
        ["ft", "tare", "--help"],
        ["ft", "sim", "--help"],
    ):
        with pytest.raises(SystemExit) as exc:
            rig.cli.main.main(argv)
        assert exc.value.code == 0


def test_bad_fault_spec_exit_2(capsys) -> None:
    code, _, err = run(["sim", "--fault", "gremlins=1", "--seconds", "0"], capsys)
    assert code == 2 and "gremlins" in one_line_error(err)


@pytest.mark.subprocess
def test_sim_prints_its_port_and_stops_on_ctrl_c(capsys) -> None:
    code = (
        "import sys, rig.cli.main as c\n"
        "c.SUBCOMMAND_MODULES.append('rig.cli.ft') if 'rig.cli.ft' not in c.SUBCOMMAND_MODULES else None\n"
        "sys.exit(c.main(sys.argv[1:]))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[3])}
    proc = subprocess.Popen([sys.executable, "-c", code, "ft", "sim", "--rate", "200"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)  # fmt: skip
    try:
        assert proc.stdout is not None
        port = proc.stdout.readline().strip()
        assert port.startswith("/dev/pts/")
        code_, out, _ = run(["tare", "--port", port], capsys)
        assert code_ == 0 and out.startswith(f"tared {port}")
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=10)
        finally:  # a simulator that ignores Ctrl-C fails the test, and does not outlive it
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert proc.returncode == 0, err
