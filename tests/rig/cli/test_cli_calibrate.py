"""``rig calibrate`` end to end on the sim, and its one-line errors."""

import json
import re

import cv2
import pytest

import rig.cli.main
from calibration.boards import BoardSpec, detect_board


@pytest.fixture
def rig_main(monkeypatch):
    """rig.cli.main.main with the calibrate group wired in, as the lead wires it."""
    if "rig.cli.calibrate" not in rig.cli.main.SUBCOMMAND_MODULES:
        monkeypatch.setattr(rig.cli.main, "SUBCOMMAND_MODULES", [*rig.cli.main.SUBCOMMAND_MODULES, "rig.cli.calibrate"])
    return rig.cli.main.main


def _numbers(text: str, pattern: str) -> list[float]:
    return [float(v) for v in re.search(pattern, text).groups()]


def test_sim_calibration_into_one_bundle(rig_main, tmp_path, capsys):
    out = str(tmp_path / "calib.json")
    assert rig_main(["calibrate", "intrinsics", "--sim", "--out", out]) == 0
    text = capsys.readouterr().out
    errs = _numbers(text, r"fx ([-+\d.]+) %, fy ([-+\d.]+) %, cx ([-+\d.]+) %, cy ([-+\d.]+) %")
    assert max(abs(e) for e in errs) < 1.0
    assert rig_main(["calibrate", "extrinsics", "--sim", "--n-poses", "8", "--out", out]) == 0
    rot, trans = _numbers(capsys.readouterr().out, r"rotation ([\d.]+)°, translation ([\d.]+) mm")
    assert rot < 0.5 and trans < 2.0
    assert rig_main(["calibrate", "ft", "--sim", "--out", out]) == 0
    (mass,) = _numbers(capsys.readouterr().out, r"mass ([-+\d.]+) %")
    assert abs(mass) < 5.0
    assert rig_main(["calibrate", "projection", "--sensor-axes", "+x,-y,-z", "--out", out]) == 0
    capsys.readouterr()
    assert (
        rig_main(["calibrate", "check", out, "--require", "intrinsics,extrinsics,ft_payload,projection"]) == 0
    )
    assert "— OK" in capsys.readouterr().out


def test_extrinsics_need_intrinsics_first(rig_main, tmp_path, capsys):
    out = str(tmp_path / "calib.json")
    assert rig_main(["calibrate", "projection", "--out", out]) == 0
    capsys.readouterr()
    assert rig_main(["calibrate", "extrinsics", "--sim", "--out", out]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "run `rig calibrate intrinsics" in err and len(err.splitlines()) == 1


def test_check_missing_bundle_is_one_line_exit_2(rig_main, tmp_path, capsys):
    assert rig_main(["calibrate", "check", str(tmp_path / "none.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no calibration bundle") and len(err.splitlines()) == 1
    assert rig_main(["calibrate", "check", str(tmp_path / "none.json"), "--override"]) == 0
    assert "warning: no calibration bundle" in capsys.readouterr().out


def test_check_stale_bundle(rig_main, tmp_path, capsys):
    out = str(tmp_path / "calib.json")
    assert rig_main(["calibrate", "projection", "--out", out]) == 0
    assert rig_main(["calibrate", "check", out, "--require", "projection", "--max-age-days", "1e-9"]) == 2
    assert "projection calibrated" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["calibrate", "intrinsics", "--images", "{tmp}", "--out", "{tmp}/b.json"], "no images"),
        (
            ["calibrate", "intrinsics", "--sim", "--squares", "7by5", "--out", "{tmp}/b.json"],
            "--squares is like 7x5",
        ),
        (
            ["calibrate", "projection", "--sensor-axes", "+x,+x,+z", "--out", "{tmp}/b.json"],
            "uses an axis twice",
        ),
        (["calibrate", "ft", "--readings", "{tmp}/r.json", "--out", "{tmp}/b.json"], "no such readings file"),
        (["calibrate", "check", "{tmp}/b.json", "--require", "lens"], "unknown section"),
        (["calibrate", "intrinsics", "--sim", "--out", "{tmp}"], "is a folder"),  # checked before any work
    ],
)
def test_bad_input_is_one_line_exit_2(rig_main, tmp_path, capsys, argv, match):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert rig_main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and match in err and len(err.splitlines()) == 1


def test_ft_from_a_readings_file(
    rig_main, tmp_path, capsys, center_pose=(300.0, 0.0, 300.0, 180.0, 0.0, 0.0)
):
    import numpy as np

    from calibration.ft_payload import payload_pose_sequence
    from calibration.handeye import pose_to_matrix

    center_pose = (300.0, 0.0, 300.0, 180.0, 0.0, 0.0)
    mass, com, bias = 0.3, np.array([0.0, 0.01, 0.04]), np.array([0.5, 0.2, -1.0])
    rows = []
    for pose in payload_pose_sequence(center_pose):
        g = pose_to_matrix(pose)[:3, :3].T @ [0, 0, -9.80665]
        rows.append(
            {"pose": list(pose), "force_n": list(mass * g + bias), "torque_nm": list(np.cross(com, mass * g))}
        )
    readings = tmp_path / "r.json"
    readings.write_text(json.dumps(rows))
    assert rig_main(["calibrate", "ft", "--readings", str(readings), "--out", str(tmp_path / "b.json")]) == 0
    assert re.search(r"mass 0\.3000 kg, CoM \[-?0\.0, 10\.0, 40\.0\] mm", capsys.readouterr().out)


def test_print_poses_and_board(rig_main, tmp_path, capsys):
    assert (
        rig_main(
            ["calibrate", "extrinsics", "--print-poses", "--center", "300,0,300,180,0,0", "--n-poses", "9"]
        )
        == 0
    )
    poses = json.loads(capsys.readouterr().out)
    assert len(poses) == 9 and all(len(p) == 6 for p in poses)
    png = tmp_path / "board.png"
    assert rig_main(["calibrate", "board", "--out", str(png), "--px-per-square", "60"]) == 0
    assert detect_board(cv2.imread(str(png), cv2.IMREAD_GRAYSCALE), BoardSpec()).n == 24
