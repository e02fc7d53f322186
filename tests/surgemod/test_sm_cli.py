"""The `surgemod` CLI: modes → estimate → texture on videos and sessions; bad input is one line, exit 2."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas
import pytest
from sm_sessions import write_session, write_video

from surgemod import cli
from surgemod.pipeline import read_forces_csv

T0 = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def files(small_lattice, tmp_path_factory) -> dict[str, Path]:
    s = small_lattice
    d = tmp_path_factory.mktemp("cli")
    nat = write_video(d / "natural.avi", s.natural.frames)
    poke = write_video(d / "poke.avi", s.interaction.frames)
    mask = d / "mask.png"
    cv2.imwrite(str(mask), s.mask.astype(np.uint8) * 255)
    wrong = d / "wrong.png"
    cv2.imwrite(str(wrong), np.full((32, 48), 255, np.uint8))
    frames = np.concatenate([s.natural.frames, s.interaction.frames])
    t = (T0 + np.round(np.arange(len(frames)) * 1e9 / 30)).astype(np.int64)
    n0 = s.natural.n_frames
    events = [(int(t[0]), "phase", "natural"), (int(t[n0]), "phase", "rest"), (int(t[n0 + 5]), "phase", "push"),
              (int(t[n0 + 15]), "phase", "lock"), (int(t[n0 + 20]), "phase", "release")]  # fmt: skip
    session = write_session(d / "session.mcap", frames, t, events=events)
    no_cam = write_session(d / "nocam.mcap", None, None, wrench_ns=t[:10])
    return {
        "natural": nat,
        "poke": poke,
        "mask": mask,
        "wrong": wrong,
        "session": session,
        "nocam": no_cam,
        "dir": d,
    }


def _run(argv: list[str], capsys) -> tuple[int, str]:
    rc = cli.main([str(a) for a in argv])
    return rc, capsys.readouterr().err


def _one_line_error(rc: int, err: str, *needles: str) -> None:
    assert rc == 2, err
    assert err.startswith("error: ") and err.endswith("\n") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, err


def test_modes_estimate_texture_on_videos(files, small_lattice, capsys) -> None:
    d = files["dir"]
    rc, err = _run(["modes", files["natural"], "--mask", files["mask"], "--k", "5", "--out", d / "m.npz",
                    "--spectrum-png", d / "spec.png", "--quiet"], capsys)  # fmt: skip
    assert rc == 0, err
    assert (d / "m.npz").is_file() and (d / "spec.png").stat().st_size > 1000
    box = ",".join(map(str, small_lattice.roi_box(6)))
    rc, err = _run(["estimate", files["poke"], "--modes", d / "m.npz", "--roi", box, "--out", d / "f.csv",
                    "--plot", d / "f.png", "--quiet"], capsys)  # fmt: skip
    assert rc == 0, err
    out = read_forces_csv(d / "f.csv")
    assert len(out["t_ns"]) == small_lattice.interaction.n_frames
    np.testing.assert_allclose(out["norm"], np.hypot(out["u"], out["v"]), rtol=1e-6)
    assert out["norm"].max() > 0 and (d / "f.png").is_file()
    # a plain CSV (header first) that stock readers take with no options; what it is goes in the sidecar
    with open(d / "f.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["t_ns", "t_s", "u", "v", "norm", "reliable_fraction"] and len(rows) == len(out["t_ns"])
    frame = pandas.read_csv(d / "f.csv")
    assert list(frame.columns) == list(rows[0]) and frame["t_ns"].dtype == np.int64
    np.testing.assert_allclose(frame["norm"].to_numpy(), out["norm"])
    side = json.loads((d / "f.json").read_text())
    assert side["method"] == "A" and side["roi"].startswith("box ") and "u right" in side["columns"]["u"]
    assert side["lowpass_hz"] == 5.0 and "low-pass at 5 Hz" in side["note"]  # the default smoothing, said
    rc, err = _run(["estimate", files["poke"], "--modes", d / "m.npz", "--roi", box, "--out", d / "raw.csv",
                    "--no-lowpass", "--quiet"], capsys)  # fmt: skip
    assert rc == 0 and json.loads((d / "raw.json").read_text())["lowpass_hz"] is None
    raw = read_forces_csv(d / "raw.csv")
    assert not np.allclose(raw["u"], out["u"]) and np.corrcoef(raw["norm"], out["norm"])[0, 1] > 0.9
    rc, err = _run(
        ["texture", files["poke"], "--modes", d / "m.npz", "--roi", box, "--out", d / "o.mp4", "--quiet"],
        capsys,
    )
    assert rc == 0, err
    cap = cv2.VideoCapture(str(d / "o.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == small_lattice.interaction.n_frames
    cap.release()


def test_session_with_phases(files, capsys) -> None:
    d = files["dir"]
    rc, err = _run(
        ["modes", files["session"], "--mask", files["mask"], "--k", "5", "--out", d / "sm.npz"], capsys
    )
    assert rc == 0, err  # --segment auto picked the natural phase (60 frames)
    from surgemod.modes import ModeBasis

    assert ModeBasis.load(d / "sm.npz").n_frames == 60
    rc, err = _run(["estimate", files["session"], "--segment", "rest:release", "--modes", d / "sm.npz",
                    "--roi", "24,24,12,12", "--method", "C", "--out", d / "sf.csv", "--quiet"], capsys)  # fmt: skip
    assert rc == 0, err
    out = read_forces_csv(d / "sf.csv")
    assert len(out["t_ns"]) == 40 and out["t_ns"][0] == T0 + round(60 * 1e9 / 30)


def test_mask_of_wrong_size(files, capsys) -> None:
    rc, err = _run(
        ["modes", files["natural"], "--mask", files["wrong"], "--k", "5", "--out", files["dir"] / "x.npz"],
        capsys,
    )
    _one_line_error(rc, err, "48x32", "64x64")


def test_empty_roi(files, capsys) -> None:
    d = files["dir"]
    assert (
        _run(
            ["modes", files["natural"], "--mask", files["mask"], "--k", "5", "--out", d / "e.npz", "--quiet"],
            capsys,
        )[0]
        == 0
    )
    for roi, needle in (
        ("500,500,10,10", "outside"),
        ("10,10,0,5", "width 0"),
        ("0,0,3,3", "does not overlap"),
    ):
        rc, err = _run(
            ["estimate", files["poke"], "--modes", d / "e.npz", "--roi", roi, "--out", d / "e.csv"], capsys
        )
        _one_line_error(rc, err, "roi selects no pixels", needle)


def test_clip_shorter_than_2k_frames(files, capsys) -> None:
    rc, err = _run(
        ["modes", files["natural"], "--mask", files["mask"], "--k", "40", "--out", files["dir"] / "s.npz"],
        capsys,
    )
    _one_line_error(rc, err, "60 frames", "at least 80")


def test_session_without_camera_topic(files, capsys) -> None:
    rc, err = _run(
        ["modes", files["nocam"], "--mask", files["mask"], "--out", files["dir"] / "n.npz"], capsys
    )
    _one_line_error(rc, err, "no camera topic", "/ft/wrench")


def test_other_user_errors(files, capsys) -> None:
    d = files["dir"]
    rc, err = _run(
        ["estimate", files["poke"], "--modes", d / "nope.npz", "--roi", "1,1,4,4", "--out", d / "x.csv"],
        capsys,
    )
    _one_line_error(rc, err, "no such modes file")
    rc, err = _run(
        ["modes", files["natural"], "--mask", files["mask"], "--flow", "raft", "--out", d / "x.npz"], capsys
    )
    _one_line_error(rc, err, "RAFT", "torchvision", "nothing is downloaded")
    rc, err = _run(["estimate", files["poke"], "--roi", "1,1,4,4"], capsys)  # argparse: missing options
    _one_line_error(rc, err, "required")
    rc, err = _run(["modes", files["natural"], "--mask", "1,1;2,2", "--out", d / "x.npz"], capsys)
    _one_line_error(rc, err, "polygon")


def test_subcommand_registry_takes_a_new_command(capsys) -> None:
    seen = []

    def add(p) -> None:
        p.add_argument("dir")

    cmd = cli.Subcommand(
        name="evaluate-demo",
        help="a stand-in for `surgemod evaluate`",
        add_arguments=add,
        run=lambda a: seen.append(a.dir) or 0,
    )
    cli.register(cmd)
    try:
        assert cli.main(["evaluate-demo", "DATA"]) == 0 and seen == ["DATA"]
        assert {"modes", "estimate", "texture", "evaluate-demo"} <= set(cli.SUBCOMMANDS)
    finally:
        del cli.SUBCOMMANDS["evaluate-demo"]
    assert cli.main(["--help"]) == 0
    assert "estimate" in capsys.readouterr().out


@pytest.mark.subprocess
def test_real_process_exit_code_and_stderr(files) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "surgemod.cli", "modes", str(files["nocam"]), "--mask", str(files["mask"]), "--out", "x.npz"],
        capture_output=True, text=True, timeout=60, cwd=files["dir"],
    )  # fmt: skip
    assert proc.returncode == 2
    assert (
        proc.stderr.count("\n") == 1
        and proc.stderr.startswith("error: ")
        and "no camera topic" in proc.stderr
    )


def test_out_is_checked_before_any_work(files, tmp_path, capsys) -> None:
    d = files["dir"]
    # --out names a folder where a file is wanted: refused at once, before the (missing) input is read
    rc, err = _run(["estimate", tmp_path / "no-such-input.mcap", "--modes", d / "m.npz", "--roi", "1,1,4,4",
                    "--out", tmp_path], capsys)  # fmt: skip
    assert rc == 2 and "--out" in err and "is a folder" in err and "no-such-input" not in err, err
    assert err.count("\n") == 1
    # a file in folders that do not exist yet: they are made
    rc, err = _run(["modes", files["natural"], "--mask", files["mask"], "--k", "5",
                    "--out", tmp_path / "a" / "b" / "m.npz", "--quiet"], capsys)  # fmt: skip
    assert rc == 0, err
    assert (tmp_path / "a" / "b" / "m.npz").is_file()


def test_a_clip_with_no_motion_to_model_is_one_plain_line(tmp_path, capsys) -> None:
    frames = np.random.default_rng(0).integers(0, 256, (40, 48, 64, 3), dtype=np.uint8)  # no coherent motion
    video = write_video(tmp_path / "noise.avi", frames)
    rc, err = _run(["modes", video, "--mask", "5,5;60,5;60,40;5,40", "--k", "5", "--out", tmp_path / "m.npz",
                    "--quiet"], capsys)  # fmt: skip
    assert rc == 2 and err.count("\n") == 1 and "no motion" in err and "longer clip" in err, err
    assert not (tmp_path / "m.npz").exists()
