"""The ``rig`` command line end to end: record a sim session, inspect it, and refuse bad input."""

import json
import subprocess
import sys

import pytest

from rig.cli.main import main


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "s.mcap"
    assert main(["record", "--sim", "--seconds", "3", "--out", str(out), "--quiet"]) == 0
    return out


def test_inspect_lists_every_stream_at_its_rate(recorded, capsys):
    assert main(["inspect", str(recorded), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    rates = {t["topic"]: t["rate_hz"] for t in info["topics"]}
    assert rates["/camera/color"] == pytest.approx(30.0, rel=0.02)
    assert rates["/ft/wrench"] == pytest.approx(300.0, rel=0.02)
    assert rates["/arm/state"] == pytest.approx(100.0, rel=0.02)
    assert rates["/regulator/pressure"] == pytest.approx(50.0, rel=0.02)
    assert "/regulator/setpoint" in rates and "/session/events" in rates
    assert info["duration_s"] == pytest.approx(3.0, abs=0.05)


@pytest.mark.parametrize("content", [None, b"", b"\x89MCAP0\r\n" + b"garbage" * 10, b"not an mcap file"])
def test_inspect_bad_file_is_one_line_exit_2(tmp_path, content):
    path = tmp_path / "bad.mcap"
    if content is not None:
        path.write_bytes(content)
    proc = subprocess.run([sys.executable, "-m", "rig.cli", "inspect", str(path)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: ") and len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr


def test_every_command_has_help():
    for argv in (["--help"], ["demo", "--help"], ["record", "--help"], ["inspect", "--help"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 0


@pytest.mark.slow
def test_demo_records_and_summarises(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "rig.cli", "demo", "--out", str(tmp_path), "--seconds", "4",
                           "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    for topic in ("/camera/color", "/ft/wrench", "/arm/state", "/regulator/pressure"):
        assert topic in proc.stdout
    assert (tmp_path / "demo.mcap").exists()


def test_out_folders_are_created_and_bad_outs_refused_before_work(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    # a folder --out (rig run) is created with its parents
    assert main(["run", "natural_motion", "--sim", "--quick", "--no-camera", "--out", "sessions/a/b"]) == 0
    assert list((tmp_path / "sessions" / "a" / "b").glob("natural_motion_*.mcap"))
    # a file --out (rig record) gets its folder made
    assert main(["record", "--sim", "--seconds", "1", "--no-poke", "--out", "new/s.mcap", "--quiet"]) == 0
    assert (tmp_path / "new" / "s.mcap").stat().st_size > 0
    capsys.readouterr()
    # a file where a folder is wanted, and a folder where a file is wanted: one line, exit 2, nothing made
    (tmp_path / "afile").write_text("x")
    assert main(["run", "no_such_protocol", "--sim", "--out", "afile"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: afile: exists and is not a folder") and err.count("\n") == 1
    assert main(["record", "--sim", "--out", "sessions"]) == 2
    assert "is a folder" in capsys.readouterr().err


def test_version_is_the_package_version(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"rig {version('surgebench')}"
