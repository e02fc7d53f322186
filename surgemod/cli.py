"""The `surgemod` command: mode shapes, contact forces and force-texture videos from a session or video.

Example (a recorded session with a natural-motion phase, then pokes):

    surgemod modes session.mcap --mask organ.png --k 20 --out modes.npz
    surgemod estimate session.mcap --segment rest:release --modes modes.npz --roi 300,220,20,20 --out forces.csv
    surgemod texture session.mcap --segment rest:release --modes modes.npz --roi 300,220,20,20 --out overlay.mp4

Subcommands live in a registry: a new one (e.g. `surgemod evaluate`) is a `Subcommand` passed to
`register`, in this file or in a module listed in `EXTRA_SUBCOMMAND_MODULES`. User errors
(EstimatorError, unreadable files, bad arguments) print one line ``error: ...`` on stderr and
return exit code 2, with no traceback. A session whose damaged or torn records held events, or
frames of the selected span, is refused with one line naming the damage and exit code 4
(``--allow-damaged`` reads the intact part).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from rig.execution.errors import ExecutionError
from surgemod.errors import ConfigError, EstimatorError
from surgemod.robust import add_robust_arguments, robust_from_args
from surgemod.window import add_flow_window_argument

__all__ = ["Subcommand", "register", "SUBCOMMANDS", "EXTRA_SUBCOMMAND_MODULES", "build_parser", "main"]


@dataclass(frozen=True, kw_only=True)
class Subcommand:
    """One `surgemod NAME` subcommand: its help, how it declares arguments, and its handler."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
    description: str = ""


SUBCOMMANDS: dict[str, Subcommand] = {}
#: Modules imported by `build_parser` that call `register` (add "surgemod.evaluation.evaluate" here).
EXTRA_SUBCOMMAND_MODULES: tuple[str, ...] = ("surgemod.evaluation.evaluate",)


def register(cmd: Subcommand) -> Subcommand:
    """Add a subcommand to the registry (names are unique)."""
    if cmd.name in SUBCOMMANDS and SUBCOMMANDS[cmd.name] is not cmd:
        raise ValueError(f"surgemod subcommand {cmd.name!r} is registered twice")
    SUBCOMMANDS[cmd.name] = cmd
    return cmd


def out_file(value: str) -> Path:
    """argparse type of an output file: not a folder; its folder is created (with parents) before any work."""
    path = Path(value)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{path}: is a folder (--out names the output file here)")
    out_dir(str(path.parent))
    return path


def out_dir(value: str) -> Path:
    """argparse type of an output folder: created with its parents if missing, checked writable."""
    path = Path(value)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{path}: exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"{path}: cannot create the folder ({exc.strerror or exc})") from None
    if not os.access(path, os.W_OK):
        raise argparse.ArgumentTypeError(f"{path}: folder is not writable")
    return path


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one line on stderr and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


# --- shared options ---------------------------------------------------------------------------


def _add_input_arguments(p: argparse.ArgumentParser, *, default_segment: str) -> None:
    p.add_argument("input", help="a recorded session (.mcap) or a video file OpenCV can read")
    p.add_argument("--topic", help="camera topic (default /camera/color, then /camera/color/compressed)")
    p.add_argument(
        "--allow-damaged",
        action="store_true",
        help="read the intact part of a session whose damaged or torn records held events or frames "
        "of the selected span (default: refuse it with exit code 4)",
    )
    p.add_argument(
        "--segment",
        default=default_segment,
        help="phase span of a session, PHASE or FIRST:LAST (e.g. natural, rest:release); a phase runs to the "
        f"next phase event; 'all' = the whole clip (default: {default_segment})",
    )
    p.add_argument(
        "--start-s", type=float, help="keep frames from this time (s from the segment's first frame)"
    )
    p.add_argument(
        "--end-s", type=float, help="keep frames before this time (s from the segment's first frame)"
    )
    g = p.add_argument_group("optical flow and filtering")
    g.add_argument(
        "--flow", choices=["dis", "farneback", "raft"], default="dis", help="flow method (default dis)"
    )
    g.add_argument(
        "--dis-preset", choices=["ultrafast", "fast", "medium"], default="medium", help="DIS preset"
    )
    g.add_argument(
        "--no-fb-check", action="store_true", help="skip the forward-backward reliability test (2x faster)"
    )
    g.add_argument("--fb-coarser", type=int, choices=[0, 1, 2], default=1, metavar="N",
                   help="backward flow of the reliability test N pyramid levels coarser (default 1: half resolution)")
    add_flow_window_argument(g)
    g.add_argument("--raft-weights", type=Path, help="local torchvision raft_large weights (.pth); never downloaded")
    g.add_argument("--device", default="cpu", help="torch device for RAFT (cpu, cuda)")
    g.add_argument("--sigma-px", type=float, default=3.0, help="normalised-convolution sigma in px (default 3)")
    g.add_argument("--tool-mask-video", type=Path, help="mask video of the tool (bright = tool), same frames")
    g.add_argument("--tool-colour", help="tool colour range R,G,B:R,G,B (inclusive), e.g. 0,90,0:90,255,90")
    add_robust_arguments(p, tool=True)
    p.add_argument("--backend", choices=["numpy", "torch", "auto"], default="numpy", help="array backend")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _flow_config(a: argparse.Namespace):
    from surgemod.flow import FlowConfig

    return FlowConfig(
        method=a.flow,
        dis_preset=a.dis_preset,
        fb_check=not a.no_fb_check,
        fb_coarser=a.fb_coarser,
        window_margin_px=a.flow_window,
        raft_weights=a.raft_weights,
        device=a.device,
    )


def _filter_config(a: argparse.Namespace):
    from surgemod.filtering import FilterConfig

    return FilterConfig(sigma_px=a.sigma_px)


def _tool_mask(a: argparse.Namespace, clip=None):
    """The tool mask the options ask for; by default appearance, plus the arm pose when the session has one."""
    from surgemod.flow import ColourToolMask, VideoToolMask
    from surgemod.robust import InstrumentMask
    from surgemod.tool_pose import session_pose_tool_mask

    if a.tool_mask_video is not None:
        return VideoToolMask(a.tool_mask_video)
    if a.tool_colour:
        try:
            lo, hi = (tuple(int(v) for v in part.split(",")) for part in a.tool_colour.split(":"))
            assert len(lo) == 3 and len(hi) == 3
        except (ValueError, AssertionError):
            raise ConfigError("--tool-colour", a.tool_colour, "R,G,B:R,G,B with integers 0..255") from None
        return ColourToolMask(lo_rgb=lo, hi_rgb=hi)  # type: ignore[arg-type]
    if a.no_tool_detect:
        return None
    pose = None if clip is None else session_pose_tool_mask(a.input, clip.t_ns, also=InstrumentMask())
    return pose or InstrumentMask()


def _load_input(a: argparse.Namespace, *, auto_phase: str | None = None):
    """Load the clip and apply --segment / --start-s / --end-s (refusing damage in that span)."""
    from surgemod.clip import load_clip, select_span

    clip = select_span(
        load_clip(a.input, topic=a.topic, allow_damaged=True),
        segment=a.segment,
        start_s=a.start_s,
        end_s=a.end_s,
        auto_phase=auto_phase,
        allow_damaged=getattr(a, "allow_damaged", False),
    )
    for d in clip.damaged:
        print(f"warning: {a.input}: reading the intact part; damaged: {d.text}", file=sys.stderr)
    return clip


def _say(a: argparse.Namespace, text: str) -> None:
    if not a.quiet:
        print(text, file=sys.stderr)


# --- modes ------------------------------------------------------------------------------------


def _modes_args(p: argparse.ArgumentParser) -> None:
    _add_input_arguments(p, default_segment="auto")
    p.add_argument(
        "--mask",
        required=True,
        help="organ mask: an image file (non-zero = organ) or a polygon x1,y1;x2,y2;...",
    )
    p.add_argument("--k", type=int, default=20, help="number of frequency bins kept (default 20)")
    p.add_argument("--select", choices=["bins", "peaks"], default="bins",
                   help="first K bins, or the K strongest spectral peaks")  # fmt: skip
    p.add_argument("--window", choices=["hann", "none"], default="hann", help="temporal window before the FFT")
    p.add_argument("--no-depth", action="store_true",
                   help="RGB-only modes (u, v) even when the session has depth; by default a session with "
                   "/camera/depth gives RGB-D modes (u, v, w), and `estimate` then adds the normal force n")  # fmt: skip
    p.add_argument(
        "--full-fft", action="store_true", help="full FFT (memory O(N*T)) instead of the streaming K-bin DFT"
    )
    p.add_argument("--spectrum-png", type=Path, help="also plot the power spectrum with the K bins marked")
    p.add_argument("--out", type=out_file, required=True, help="output modes file (.npz)")


def _modes_run(a: argparse.Namespace) -> int:
    from surgemod.masks import parse_mask_arg
    from surgemod.modes import ModeConfig, check_clip_length
    from surgemod.pipeline import ModesPipelineConfig, compute_modes

    cfg = ModesPipelineConfig(
        modes=ModeConfig(k=a.k, selection=a.select, window=a.window),
        flow=_flow_config(a),
        filtering=_filter_config(a),
        robust=robust_from_args(a),
        streaming=not a.full_fft,
        backend=a.backend,
        depth=False if a.no_depth else None,
    )
    clip = _load_input(a, auto_phase="natural")
    mask = parse_mask_arg(a.mask, clip.frame_hw, what="organ mask")
    check_clip_length(clip.n_frames, a.k)
    modes = compute_modes(clip, mask, config=cfg, tool_mask=_tool_mask(a, clip), progress=not a.quiet)
    modes.save(a.out)
    if a.spectrum_png:
        from surgemod.plots import plot_spectrum

        plot_spectrum(
            modes.spectrum_freqs_hz, modes.power, modes.freqs_hz, a.spectrum_png, title=str(a.input)
        )
    _say(
        a,
        f"{a.out}: {modes.n_modes} {'RGB-D (u, v, w)' if modes.has_depth else 'RGB (u, v)'} modes over "
        f"{modes.n_pixels} px, {modes.freqs_hz.min():.3g}-{modes.freqs_hz.max():.3g} Hz",
    )
    return 0


# --- estimate ---------------------------------------------------------------------------------


def _solve_args(p: argparse.ArgumentParser, *, roi_required: bool) -> None:
    p.add_argument("--modes", type=Path, required=True, help="modes file written by `surgemod modes`")
    p.add_argument(
        "--roi",
        required=roi_required,
        help="region of interest: box x,y,w,h or polygon x1,y1;x2,y2;... (pixels)",
    )
    p.add_argument("--method", choices=["A", "B", "C", "disp", "vel", "acc"], default="A", help="force estimator (default A)")
    p.add_argument("--xi", type=float, default=0.1, help="modal damping ratio for B and C (default 0.1)")
    p.add_argument("--rcond", type=float, help="relative singular-value cut-off of the ROI basis (default 1e-2; 1e-6 = rank only)")
    p.add_argument("--residual", type=float, help="compliance of what the modes leave out, × the ROI basis's s0² (A, disp, "
                   "vel, acc; default 30; 0: the paper's inverse)")  # fmt: skip
    p.add_argument("--depth-roi-scale", type=float, help="RGB-D: n from the depth change of a region this "
                   "many times the ROI's size about its centre (depth is noisier than flow; default 2; 1: the ROI)")  # fmt: skip


def _estimate_config(a: argparse.Namespace):
    from surgemod.pipeline import EstimateConfig
    from surgemod.solve import SolveConfig

    kw = {} if a.rcond is None else {"rcond": a.rcond}
    kw |= {k: getattr(a, k) for k in ("residual", "depth_roi_scale") if getattr(a, k) is not None}
    return EstimateConfig(
        solve=SolveConfig(method=a.method, xi=a.xi, **kw),
        flow=_flow_config(a),
        filtering=_filter_config(a),
        robust=robust_from_args(a),
        backend=a.backend,
    )


def _estimate_args(p: argparse.ArgumentParser) -> None:
    _add_input_arguments(p, default_segment="all")
    _solve_args(p, roi_required=True)
    p.add_argument("--plot", type=Path, help="also plot the force against time (PNG)")
    p.add_argument(
        "--out",
        type=out_file,
        required=True,
        help="output CSV (t_ns,t_s,u,v,norm,reliable_fraction; with RGB-D modes also n,norm3) plus a JSON "
        "sidecar (same name, .json) saying what they are",
    )


def _estimate_run(a: argparse.Namespace) -> int:
    from surgemod.masks import Roi
    from surgemod.modes import ModeBasis
    from surgemod.pipeline import estimate_forces

    cfg = _estimate_config(a)
    modes = ModeBasis.load(a.modes)
    roi = Roi.parse(a.roi)
    clip = _load_input(a)
    result = estimate_forces(clip, modes, roi, config=cfg, tool_mask=_tool_mask(a, clip), progress=not a.quiet)
    result.write_csv(a.out)
    if a.plot:
        from surgemod.plots import plot_force_comparison

        t_s = (result.t_ns - result.t_ns[0]) / 1e9
        t0 = int(result.t_ns[0])
        ph = [e for e in clip.events if e.kind == "phase"]
        spans = [((e.t_ns - t0) / 1e9, ((ph[i + 1].t_ns if i + 1 < len(ph) else int(result.t_ns[-1])) - t0) / 1e9,
                  e.detail) for i, e in enumerate(ph)]  # fmt: skip
        plot_force_comparison(t_s, result.norm, a.plot, phases=spans, title=f"{a.input} method {a.method}", also=None if result.n is None else {"n": result.n})
    for warning in result.warnings():
        print(f"warning: {warning}", file=sys.stderr)
    _say(a, f"{a.out}: {len(result.t_ns)} frames, method {a.method}, peak |F| {float(result.norm.max()):.4g} (a.u.)")
    return 0


# --- texture ----------------------------------------------------------------------------------


def _texture_args(p: argparse.ArgumentParser) -> None:
    _add_input_arguments(p, default_segment="all")
    _solve_args(p, roi_required=False)
    p.add_argument("--grid-px", type=int, default=16, help="arrow grid spacing in px (default 16)")
    p.add_argument("--out", type=out_file, required=True, help="output video (.mp4)")


def _texture_run(a: argparse.Namespace) -> int:
    from surgemod.masks import Roi
    from surgemod.modes import ModeBasis
    from surgemod.overlay import render_texture_video

    cfg = _estimate_config(a)
    modes = ModeBasis.load(a.modes)
    roi = Roi.parse(a.roi) if a.roi else None
    clip = _load_input(a)
    res = render_texture_video(
        clip,
        modes,
        a.out,
        roi=roi,
        config=cfg,
        tool_mask=_tool_mask(a, clip),
        grid_px=a.grid_px,
        progress=not a.quiet,
    )
    _say(a, f"{res.path}: {res.n_frames} frames, colour-map top {res.scale:.4g} (a.u.)")
    return 0


register(
    Subcommand(
        name="modes",
        help="image-space mode shapes from a natural-motion clip",
        add_arguments=_modes_args,
        run=_modes_run,
        description="Optical flow from the first frame, filtering, rFFT, K bins rotated to real and orthonormalised over the mask.",
    )
)
register(
    Subcommand(
        name="estimate",
        help="contact force per frame in a region of interest",
        add_arguments=_estimate_args,
        run=_estimate_run,
        description="Force in image space (u right, v up, arbitrary units) from the flow and the mode shapes. "
        "Out-of-plane force is invisible to 2D flow.",
    )
)
register(
    Subcommand(
        name="texture",
        help="force-texture video (magnitude, arrows, contact force)",
        add_arguments=_texture_args,
        run=_texture_run,
        description="Per-pixel force textures over the organ mask drawn over the clip.",
    )
)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("surgebench")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser with every registered subcommand."""
    for mod in EXTRA_SUBCOMMAND_MODULES:
        importlib.import_module(mod)
    parser = _Parser(
        prog="surgemod",
        description="SurgeMOD: vision-based force estimation from image-space modes.",
        epilog="exit codes: 0 done; 2 bad input or arguments (one line 'error: ...'); 4 the session is "
        "damaged or torn where frames or events were recorded (one line naming it; --allow-damaged reads "
        "the intact part, `rig recover` rebuilds the file)",
    )
    parser.add_argument("--version", action="version", version=f"surgemod {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    for cmd in SUBCOMMANDS.values():
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.description or cmd.help)
        cmd.add_arguments(p)
        p.set_defaults(_run=cmd.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run `surgemod` with argv (default sys.argv[1:]); returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if "OPENBLAS_NUM_THREADS" in os.environ:  # the user chose
            return int(args._run(args))
        from surgemod.threads import blas_threads

        with blas_threads(1):  # small SVD/QR calls: OpenBLAS threads only add hand-off cost (threads.py)
            return int(args._run(args))
    except (EstimatorError, ExecutionError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return int(getattr(exc, "exit_code", 2))
    except OSError as exc:  # unreadable input, unwritable output
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # argparse (--help, usage errors)
        return int(exc.code or 0) if isinstance(exc.code, int) else 2


if __name__ == "__main__":
    # run the registry of the importable module, not this __main__ copy, so that subcommands
    # registered from other modules (surgemod.evaluation.evaluate) are found under `python -m surgemod.cli`
    from surgemod.cli import main as _main

    sys.exit(_main())
