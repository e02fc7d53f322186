"""Inputs of ``rig calibrate``: board options, the simulated scene, views and F/T readings read from files."""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from rig.errors import UserError
from rig.outputs import out_file

_SIM_CENTER_VIEW_M = (-0.105, -0.075, 0.45)  # board origin in the camera for the sim's centre pose


def _board_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--board", default="charuco", choices=["charuco", "chessboard"], help="pattern (default: %(default)s)"
    )
    p.add_argument(
        "--squares", default="7x5", help="squares across x down, not corners (default: %(default)s)"
    )
    p.add_argument("--square-mm", type=float, default=30.0, help="printed square side, mm (measure it)")
    p.add_argument("--marker-mm", type=float, default=22.0, help="ChArUco marker side, mm")
    p.add_argument("--dictionary", default="DICT_5X5_100", help="ArUco dictionary (default: %(default)s)")


def _board(args: argparse.Namespace) -> Any:
    from calibration.boards import BoardSpec

    try:
        sx, sy = (int(v) for v in args.squares.lower().split("x"))
        return BoardSpec(
            kind=args.board,
            squares_x=sx,
            squares_y=sy,
            square_m=args.square_mm / 1e3,
            marker_m=args.marker_mm / 1e3,
            dictionary=args.dictionary,
        )
    except ValueError as exc:
        raise UserError(f"board: {exc} (--squares is like 7x5)") from None


@contextmanager
def _sim_scene(board: Any) -> Iterator[tuple[Any, Any]]:
    """The MuJoCo calibration scene and its stepped device twins, started."""
    from calibration.boards import render_board
    from sim.calib_rig import CalibRig
    from sim.calib_scene import CalibScene

    with CalibScene(board_image=render_board(board)) as scene:
        rig = CalibRig(scene)
        for device in (rig.arm, rig.camera, rig.ft):
            device.connect()
            device.start()
        yield scene, rig


def _sim_frames(scene: Any, rig: Any, views: list[np.ndarray]) -> list[tuple[str, np.ndarray]]:
    from calibration.capture import capture_frames

    def pose_board(i: int) -> None:  # the operator moves the board; in sim we pose the tool
        scene.set_tool_pose(scene.tool_pose_for_board(views[i]))

    return capture_frames(rig.camera, n=len(views), before_each=pose_board, interval_s=0.0, idle=rig.run_for)


def _load_views(folder: Path) -> list[tuple[str, np.ndarray, list[float]]]:
    from calibration.intrinsics import load_images

    poses_file = folder / "poses.json"
    if not poses_file.is_file():
        raise UserError(
            f"{poses_file}: missing; write the arm pose of each image as {{name: [x,y,z,rx,ry,rz]}}"
        )
    try:
        poses = json.loads(poses_file.read_text())
    except json.JSONDecodeError as exc:
        raise UserError(f"{poses_file}: not JSON ({exc})") from None
    images = load_images(folder)
    missing = [name for name, _ in images if name not in poses]
    if missing:
        raise UserError(f"{poses_file}: no pose for {', '.join(missing)}")
    return [(name, image, _floats(poses[name], 6, f"{poses_file}[{name}]")) for name, image in images]


def _load_readings(path: Path) -> list[tuple[list[float], np.ndarray, np.ndarray]]:
    if not path.is_file():
        raise UserError(f"{path}: no such readings file")
    try:
        rows = json.loads(path.read_text())
        return [
            (
                _floats(r["pose"], 6, "pose"),
                np.array(_floats(r["force_n"], 3, "force_n")),
                np.array(_floats(r["torque_nm"], 3, "torque_nm")),
            )
            for r in rows
        ]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise UserError(
            f'{path}: expected a JSON list of {{"pose", "force_n", "torque_nm"}} ({exc!r})'
        ) from None


def _floats(value: Any, n: int, name: str) -> list[float]:
    try:
        out = [float(v) for v in (value.split(",") if isinstance(value, str) else value)]
    except (TypeError, ValueError):
        out = []
    if len(out) != n:
        raise UserError(f"{name}: expected {n} numbers, got {value!r}")
    return out


def _required(value: Any, flag: str) -> Any:
    if value is None:
        raise UserError(f"{flag} is required here")
    return value


def _out_path(value: str | Path) -> Path:
    return out_file(str(value))


def _load_or_new(path: Path) -> Any:
    from calibration.bundle import load_or_new

    return load_or_new(path)


def _load_existing(path: Path) -> Any:
    from calibration.bundle import CalibrationBundle

    return CalibrationBundle.load(path)
