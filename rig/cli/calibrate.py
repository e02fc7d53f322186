"""``rig calibrate``: camera intrinsics, camera↔base extrinsics, F/T payload, and the bundle check.

Calibrate the simulated bench end to end into one bundle, then check it::

    rig calibrate intrinsics --sim --out calib.json
    rig calibrate extrinsics --sim --out calib.json
    rig calibrate ft --sim --out calib.json
    rig calibrate projection --sensor-axes +x,+y,+z --out calib.json
    rig calibrate check calib.json --max-age-days 7

On a real bench, ``--images DIR`` (board photos), ``--views DIR`` (photos plus ``poses.json``)
and ``--readings FILE`` replace ``--sim``; ``--print-poses`` prints the arm sequence to capture.
Each command adds or replaces its section of the ``--out`` bundle and keeps the others.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from rig.cli.calibrate_inputs import (
    _SIM_CENTER_VIEW_M,
    _board,
    _board_args,
    _floats,
    _load_existing,
    _load_or_new,
    _load_readings,
    _load_views,
    _out_path,
    _required,
    _sim_frames,
    _sim_scene,
)
from rig.errors import UserError
from rig.outputs import out_file


def add_parser(subparsers: Any) -> None:
    """Add the ``calibrate`` command group."""
    group = subparsers.add_parser(
        "calibrate",
        help="camera, extrinsic and F/T calibration into one bundle",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = group.add_subparsers(dest="calibrate_command", metavar="WHAT")
    sub.required = True

    p = sub.add_parser(
        "board",
        help="write a printable board image",
        description="Render the board definition as a PNG (square edges on pixel edges).",
    )
    _board_args(p)
    p.add_argument("--px-per-square", type=int, default=200, help="pixels per square (default: %(default)s)")
    p.add_argument("--out", required=True, type=out_file, help="output .png")
    p.set_defaults(func=cmd_board)

    p = sub.add_parser(
        "intrinsics",
        help="camera matrix and distortion from board images",
        description="Detect the board in each image, fit K and distortion with "
        "cv2.calibrateCamera, drop views whose reprojection error is too high "
        "and refit, and choose the distortion model.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", help="folder of board images (.png/.jpg)")
    src.add_argument(
        "--sim", action="store_true", help="render board views with the MuJoCo calibration scene"
    )
    _board_args(p)
    p.add_argument(
        "--distortion",
        default="auto",
        choices=["auto", "none", "radial2", "standard", "rational"],
        help="distortion model (default: %(default)s = lowest BIC)",
    )
    p.add_argument("--max-view-rms-px", type=float, default=1.0, help="drop views above this error, px")
    p.add_argument("--min-views", type=int, default=6, help="fewest usable views (default: %(default)s)")
    p.add_argument("--sim-views", type=int, default=12, help="views to render with --sim")
    p.add_argument("--seed", type=int, default=0, help="seed of the --sim board poses")
    p.add_argument("--out", required=True, type=out_file, help="bundle to create or update (.json)")
    p.set_defaults(func=cmd_intrinsics)

    p = sub.add_parser(
        "extrinsics",
        help="camera pose in the robot base (camera fixed, board on the tool)",
        description="Hand-eye calibration, eye-to-hand: PnP of the board in each view, "
        "OpenCV's closed-form solver, residuals per pose. Needs the intrinsics "
        "section in the bundle first.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--views", help="folder of images plus poses.json {image name: [x,y,z mm,rx,ry,rz deg]}")
    src.add_argument("--sim", action="store_true", help="drive the simulated arm through the pose sequence")
    src.add_argument(
        "--print-poses", action="store_true", help="print the arm pose sequence as JSON and exit"
    )
    p.add_argument("--center", help="centre pose for --print-poses: x,y,z,rx,ry,rz (mm, deg)")
    p.add_argument("--pivot-mm", default="0,0,80", help="point in the tool frame the tilts turn about")
    p.add_argument("--n-poses", type=int, default=12, help="poses in the sequence (default: %(default)s)")
    p.add_argument(
        "--method", default="shah", choices=["shah", "li", "tsai", "park", "horaud", "andreff", "daniilidis"]
    )
    p.add_argument(
        "--refine", action="store_true", help="refine on reprojection error (trusts arm translations)"
    )
    p.add_argument("--out", type=out_file, help="bundle to update (must hold intrinsics)")
    p.set_defaults(func=cmd_extrinsics)

    p = sub.add_parser(
        "ft",
        help="F/T bias, tool mass and centre of mass from static poses",
        description="Least-squares fit of force/torque bias, payload mass and centre of mass "
        "from averaged readings at several still, tilted poses.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--readings", help='JSON list of {"pose": [6], "force_n": [3], "torque_nm": [3]}')
    src.add_argument("--sim", action="store_true", help="read the simulated sensor at the pose sequence")
    src.add_argument(
        "--print-poses", action="store_true", help="print the arm pose sequence as JSON and exit"
    )
    p.add_argument("--center", help="centre pose for --print-poses: x,y,z,rx,ry,rz (mm, deg)")
    p.add_argument(
        "--sensor-axes", default="+x,+y,+z", help="sensor axes as tool axes (default: %(default)s)"
    )
    p.add_argument("--out", type=out_file, help="bundle to create or update")
    p.set_defaults(func=cmd_ft)

    p = sub.add_parser(
        "projection",
        help="store the force-projection settings (sensor axis map)",
        description="How sensor axes map to tool axes, and the projection model.",
    )
    p.add_argument("--sensor-axes", default="+x,+y,+z", help="e.g. +x,-y,-z: sensor x,y,z as tool axes")
    p.add_argument("--model", default="perspective", choices=["perspective", "weak"])
    p.add_argument("--negate", action="store_true", help="report the force on the tissue, not on the sensor")
    p.add_argument("--out", required=True, type=out_file, help="bundle to create or update")
    p.set_defaults(func=cmd_projection)

    p = sub.add_parser(
        "check",
        help="refuse a missing, incomplete, edited or stale bundle",
        description="The pre-run check: exit 0 when the bundle is complete and fresh; "
        "error (exit 2) otherwise, unless --override.",
    )
    p.add_argument("bundle", help="bundle file")
    p.add_argument(
        "--max-age-days", type=float, default=7.0, help="oldest allowed section (default: %(default)s)"
    )
    p.add_argument("--require", default="intrinsics,extrinsics", help="sections that must be present")
    p.add_argument("--override", action="store_true", help="report problems but exit 0")
    p.set_defaults(func=cmd_check)


# --------------------------------------------------------------------------- commands


def cmd_board(args: argparse.Namespace) -> int:
    import cv2

    from calibration.boards import render_board

    image = render_board(_board(args), px_per_square=args.px_per_square)
    out = _out_path(args.out)
    if not cv2.imwrite(str(out), image.pixels):
        raise UserError(f"{out}: could not write the image (use a .png name)")
    print(
        f"{out}: {image.pixels.shape[1]}x{image.pixels.shape[0]} px; print at {image.width_m * 1e3:.1f} mm wide"
    )
    return 0


def cmd_intrinsics(args: argparse.Namespace) -> int:
    from calibration.intrinsics import IntrinsicsConfig, calibrate_images, load_images

    board = _board(args)
    out = _out_path(args.out)
    bundle = _load_or_new(out)
    try:
        config = IntrinsicsConfig(
            distortion=args.distortion, min_views=args.min_views, max_view_rms_px=args.max_view_rms_px
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if args.sim:
        with _sim_scene(board) as (scene, rig):
            views = scene.sample_board_views(args.sim_views, seed=args.seed)
            frames = _sim_frames(scene, rig, views)
            truth = scene.camera_matrix
    else:
        frames, truth = load_images(args.images), None
    result = calibrate_images(frames, board=board, config=config)
    bundle.with_section("intrinsics", result).save(out)
    print(
        f"intrinsics ({board.describe()}): {len(result.view_names)} views used, {len(result.rejected)} rejected, "
        f"RMS {result.rms_px:.3f} px, distortion {result.distortion.value}"
    )
    print(
        f"  fx {result.fx:.2f}  fy {result.fy:.2f}  cx {result.cx:.2f}  cy {result.cy:.2f} px;  "
        f"dist {np.round(result.dist_coeffs, 5).tolist()}"
    )
    for rej in result.rejected:
        print(f"  rejected {rej.name}: {rej.reason}")
    if truth is not None:
        errs = [
            result.fx / truth[0, 0],
            result.fy / truth[1, 1],
            result.cx / truth[0, 2],
            result.cy / truth[1, 2],
        ]
        print(
            "  sim truth error: "
            + ", ".join(
                f"{n} {100 * (e - 1):+.3f} %" for n, e in zip(("fx", "fy", "cx", "cy"), errs, strict=True)
            )
        )
    print(f"wrote {out}")
    return 0


def cmd_extrinsics(args: argparse.Namespace) -> int:
    from calibration.boards import detect_board
    from calibration.handeye import HandEyeConfig, calibrate_handeye_views, pose_sequence, pose_to_matrix

    pivot = _floats(args.pivot_mm, 3, "--pivot-mm")
    if args.print_poses:
        center = _floats(_required(args.center, "--center"), 6, "--center")
        print(json.dumps(pose_sequence(center, n=args.n_poses, pivot_mm=pivot), indent=1))
        return 0
    out = _out_path(_required(args.out, "--out"))
    bundle = _load_existing(out)
    if bundle.intrinsics is None:
        raise UserError(f"{out}: no intrinsics section; run `rig calibrate intrinsics ... --out {out}` first")
    intrinsics = bundle.intrinsics
    config = HandEyeConfig(method=args.method, refine=args.refine)
    truth = None
    if args.sim:
        from calibration.capture import capture_handeye_views
        from calibration.handeye import matrix_to_pose
        from sim.calib_scene import make_pose

        with _sim_scene(intrinsics.board) as (scene, rig):
            center_pose = scene.tool_pose_for_board(make_pose(np.eye(3), _SIM_CENTER_VIEW_M))
            w, h = intrinsics.board.size_m
            pivot = tuple((scene.T_tool_board @ np.array([w / 2, h / 2, 0.0, 1.0]))[:3] * 1000.0)
            poses = pose_sequence(matrix_to_pose(center_pose), n=args.n_poses, pivot_mm=pivot)
            captured = capture_handeye_views(rig.arm, rig.camera, poses, settle_s=0.2, idle=rig.run_for)
            pairs = [(v.name, v.image, v.T_base_tool) for v in captured]
            truth = scene.T_base_cam
    else:
        pairs = [(name, image, pose_to_matrix(pose)) for name, image, pose in _load_views(Path(args.views))]
    views, missed = [], []
    for name, image, t_base_tool in pairs:
        detection = detect_board(image, intrinsics.board)
        (missed.append(name) if detection is None else views.append((detection, t_base_tool)))
    result = calibrate_handeye_views(views, intrinsics=intrinsics, config=config)
    bundle.with_section("extrinsics", result).save(out)
    print(f"extrinsics: {result.summary()}" + (f"; board not found in {', '.join(missed)}" if missed else ""))
    print(f"  camera in base: t = {np.round(result.T_base_cam[:3, 3] * 1e3, 2).tolist()} mm")
    if truth is not None:
        err = np.linalg.inv(truth) @ result.T_base_cam
        angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(err[:3, :3]) - 1) / 2))))
        print(
            f"  sim truth error: rotation {angle:.3f}°, translation {np.linalg.norm(err[:3, 3]) * 1e3:.2f} mm"
        )
    print(f"wrote {out}")
    return 0


def cmd_ft(args: argparse.Namespace) -> int:
    from calibration.ft_payload import fit_payload, payload_pose_sequence
    from calibration.handeye import matrix_to_pose, pose_to_matrix
    from calibration.projection import AxisMap

    if args.print_poses:
        center = _floats(_required(args.center, "--center"), 6, "--center")
        print(json.dumps(payload_pose_sequence(center), indent=1))
        return 0
    out = _out_path(_required(args.out, "--out"))
    bundle = _load_or_new(out)
    try:
        axes = AxisMap.parse(args.sensor_axes)
    except ValueError as exc:
        raise UserError(f"--sensor-axes: {exc}") from None
    truth = None
    if args.sim:
        from calibration.boards import BoardSpec
        from calibration.capture import capture_static_wrenches
        from sim.calib_scene import make_pose

        with _sim_scene(BoardSpec()) as (scene, rig):
            rig.camera.stop()
            center = matrix_to_pose(scene.tool_pose_for_board(make_pose(np.eye(3), _SIM_CENTER_VIEW_M)))
            static = capture_static_wrenches(rig.arm, rig.ft, payload_pose_sequence(center), idle=rig.run_for)
            readings = [(w.T_base_tool, w.force_n, w.torque_nm) for w in static]
            truth = scene.config.payload
    else:
        readings = [(pose_to_matrix(pose), f, t) for pose, f, t in _load_readings(Path(args.readings))]
    rot = np.array([t[:3, :3] @ axes.R_tool_sensor for t, _, _ in readings])
    result = fit_payload(rot, np.array([f for _, f, _ in readings]), np.array([t for _, _, t in readings]))
    bundle.with_section("ft_payload", result).save(out)
    print(f"ft payload: {result.summary()}")
    print(
        f"  bias force {np.round(result.force_bias_n, 3).tolist()} N, torque {np.round(result.torque_bias_nm, 4).tolist()} N·m"
    )
    if truth is not None:
        print(
            f"  sim truth error: mass {100 * (result.mass_kg / truth.mass_kg - 1):+.2f} %, CoM "
            f"{np.linalg.norm(result.com_m - np.array(truth.com_m)) * 1e3:.2f} mm"
        )
    print(f"wrote {out}")
    return 0


def cmd_projection(args: argparse.Namespace) -> int:
    from calibration.projection import AxisMap, ProjectionConfig

    out = _out_path(args.out)
    bundle = _load_or_new(out)
    try:
        config = ProjectionConfig(
            sensor_axes=AxisMap.parse(args.sensor_axes), model=args.model, negate=args.negate
        )
    except ValueError as exc:
        raise UserError(f"--sensor-axes: {exc}") from None
    bundle.with_section("projection", config).save(out)
    print(
        f"projection: sensor axes {','.join(config.sensor_axes.axes)}, {config.model.value}"
        f"{', negated' if config.negate else ''}; wrote {out}"
    )
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from calibration.bundle import SECTIONS, check_bundle

    require = [s.strip() for s in args.require.split(",") if s.strip()]
    unknown = [name for name in require if name not in SECTIONS]
    if unknown:
        raise UserError(
            f"--require: unknown section(s) {', '.join(unknown)}; choose from {', '.join(SECTIONS)}"
        )
    if not args.max_age_days > 0:
        raise UserError(f"--max-age-days must be > 0, got {args.max_age_days}")
    check = check_bundle(args.bundle, max_age_days=args.max_age_days, require=require, override=args.override)
    for problem in check.problems:
        print(f"warning: {problem} (overridden)")
    if check.bundle is not None:
        b = check.bundle
        print(
            f"{check.path}: sha256 {b.sha256[:16]}…, created {b.created_utc}, sections {', '.join(b.present) or 'none'}"
            + (" — OK" if check.ok else "")
        )
    return 0


# --------------------------------------------------------------------------- helpers






















