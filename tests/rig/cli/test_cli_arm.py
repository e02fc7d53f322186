"""``rig arm`` subcommands against the simulator, through the argparse group they add."""

from __future__ import annotations

import argparse
import signal
import socket
import subprocess
import sys

import pytest

from drivers.base import DeviceConnectionError, SafetyError
from drivers.elfin.driver import ElfinMotionBlockedError
from rig.cli.arm import add_parser
from rig.errors import UserError
from sim.devices.elfin import ElfinSimConfig, ElfinSimulator


def run(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="rig")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["arm", *argv])
    return args.func(args)


def link(sim: ElfinSimulator) -> list[str]:
    return ["--host", sim.host, "--port", str(sim.port)]


def test_state_power_up_move_stop_reset(capsys):
    with ElfinSimulator() as sim:
        assert run("state", *link(sim)) == 0
        assert "fsm:    7 (Blackout48V)" in capsys.readouterr().out
        with pytest.raises(UserError, match="not ready .*rig arm power-up"):
            run("move", *link(sim), "--to", "0,0,200,0,0,0")
        assert run("power-up", *link(sim)) == 0
        assert "33 (StandBy)" in capsys.readouterr().out
        assert run("move", *link(sim), "--to", "0,0,200,0,0,0", "--speed", "50") == 0
        assert "z=200.000 mm" in capsys.readouterr().out
        assert run("move", *link(sim), "--to=-5,5,195,0,0,0", "--joint", "--speed", "20") == 0
        assert "x=-5.000 y=5.000 z=195.000" in capsys.readouterr().out
        assert run("stop", *link(sim)) == 0
        sim.inject_error(9)
        with pytest.raises(ElfinMotionBlockedError, match="error seen"):
            run("move", *link(sim), "--to", "0,0,200,0,0,0")
        assert run("reset", *link(sim)) == 0
        assert "33 (StandBy)" in capsys.readouterr().out


def test_move_outside_the_box_or_too_fast_is_refused_before_sending():
    with ElfinSimulator(ElfinSimConfig(powered=True)) as sim:
        with pytest.raises(SafetyError, match="outside the workspace"):
            run("move", *link(sim), "--to", "0,0,150,0,0,0")
        with pytest.raises(SafetyError, match="speed 80.0 mm/s"):
            run("move", *link(sim), "--to", "0,0,200,0,0,0", "--speed", "80", "--max-speed", "50")
        assert (
            run("move", *link(sim), "--to", "0,0,150,0,0,0", "--box=-10,-10,100,10,10,300", "--speed", "50")
            == 0
        )
        assert not [r for r in sim.requests if r.name == "WayPoint"][:-1]  # only the last, allowed move


def test_bad_arguments_are_usage_errors(capsys):
    with pytest.raises(SystemExit) as info:
        run("move", "--host", "h", "--to", "1,2,3")
    assert info.value.code == 2 and "--to needs 6 comma-separated numbers" in capsys.readouterr().err
    with pytest.raises(UserError, match="port must be"):
        run("state", "--host", "h", "--port", "0")
    with pytest.raises(UserError, match="workspace x"):
        run("move", "--host", "h", "--to", "0,0,0,0,0,0", "--box", "1,0,0,0,1,1")


def test_unreachable_controller_is_a_driver_error():
    with ElfinSimulator() as sim:
        port = sim.port
    with pytest.raises(DeviceConnectionError, match=f"127.0.0.1:{port}.*cannot connect"):
        run("state", "--host", "127.0.0.1", "--port", str(port), "--timeout-s", "0.5")


def test_sim_prints_its_address_and_exits_after_for_s(capsys):
    assert run("sim", "--powered", "--for-s", "0.05") == 0
    out = capsys.readouterr().out
    assert out.startswith("elfin simulator listening on 127.0.0.1:") and "FSM 33" in out


@pytest.mark.subprocess
def test_sim_runs_until_ctrl_c():
    script = (
        "import argparse, sys\n"
        "from rig.cli.arm import add_parser\n"
        "p = argparse.ArgumentParser(prog='rig'); add_parser(p.add_subparsers(dest='c', required=True))\n"
        "a = p.parse_args(['arm', 'sim']); sys.exit(a.func(a))\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        line = proc.stdout.readline()
        host, port = line.split(" listening on ")[1].split(" ")[0].split(":")
        with socket.create_connection((host, int(port)), timeout=5) as s:  # it really serves
            s.sendall(b"ReadCurFSM,0,;")
            assert s.recv(100) == b"ReadCurFSM,OK,7,;"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0 and "Traceback" not in err
