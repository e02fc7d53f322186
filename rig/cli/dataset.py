"""``rig dataset``: record the paper's experimental design on the simulated bench, for ``surgemod evaluate``.

    rig dataset --sim --out data --size small            # a handful of short sessions (a few minutes)
    rig dataset --sim --out data --size paper --seed 1   # 15 poke sessions per environment
    rig dataset --sim --out data --resume                # after an interruption: record only what is missing
    rig dataset --sim --out sweep --sweep young_pa=2e5,4e5,8e5 --sweep texture_seed=0,1   # the product
    rig dataset --sim --out near --view oblique --environments phantom,inclusion   # close view, stiff nodule
    surgemod evaluate data                               # the paper's tables and figures

Two environments (a silicone-like phantom and a stiffer, differently textured ex-vivo-like one),
a natural-motion baseline each, the four experiments in static and pumping variants, no-contact
controls (``--environments`` adds ``inclusion``, a slab with a stiff nodule; ``--view oblique`` puts
the camera close and low); seeds, protocol overrides, outcomes, hashes and how it was computed in DIR/manifest.json.
Sessions are recorded in parallel (``--workers``, default one per core), on a Dask cluster
(``--scheduler``) or on Slurm (``--cluster slurm --cluster-config TOML``); the files are the same.
"""

from __future__ import annotations

import argparse
import fnmatch
import os
import re

from rig.errors import UserError

os.environ.setdefault("MUJOCO_GL", "egl")


def _image_size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)x(\d+)", text.strip())
    if not m:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels, e.g. 320x240, got {text!r}")
    return int(m.group(2)), int(m.group(1))


def _environments(text: str) -> tuple[str, ...]:
    """``phantom,exvivo`` → a tuple of known environment names (argparse type)."""
    from rig.dataset import ENVIRONMENTS

    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in ENVIRONMENTS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"expected names of {', '.join(ENVIRONMENTS)} separated by commas, got {text!r}")
    return names


def cmd_dataset(args: argparse.Namespace) -> int:
    """Generate the dataset; exit code 0 when every session completed, 1 otherwise, 130 on Ctrl-C."""
    from rig.dataset import ENVIRONMENTS, DatasetConfig, dataset_plan, generate_dataset
    from rig.dataset.sweep import apply_sweeps, parse_sweep
    from rig.execution import execution_config
    from rig.execution.storage import Storage

    if not args.sim:
        raise UserError("rig dataset records on the simulated bench only: pass --sim")
    out = Storage.at(args.out)
    if out.exists("manifest.json") and not (args.force or args.resume or args.dry_run):
        raise UserError(f"{args.out}: already holds a dataset (manifest.json); pass --resume to complete it "
                        "or --force to overwrite it")  # fmt: skip
    kw = {} if args.image_size is None else {"image_hw": args.image_size}
    if args.natural_s is not None:
        kw["natural_s"] = args.natural_s
    if args.environments is not None:
        kw["environments"] = args.environments
    sweeps = tuple(parse_sweep(s) for s in args.sweep or ())
    cfg = DatasetConfig(size=args.size, seed=args.seed, sweeps=sweeps, realism=args.realism, view=args.view,
                        depth=not args.no_depth, **kw)  # fmt: skip
    plan = dataset_plan(cfg.size, seed=cfg.seed, natural_s=cfg.natural_s, environments=cfg.environments)
    if args.only:
        plan = [s for s in plan if any(fnmatch.fnmatch(s.name, g) for g in args.only)]
        if not plan:
            raise UserError(f"--only {' '.join(args.only)}: no session of the {cfg.size} plan matches")
    if args.dry_run:
        for s in apply_sweeps(plan, ENVIRONMENTS, sweeps)[0]:
            print(f"{s.name:<40} {s.role:<8} seed {s.seed:<6} {s.protocol} {' '.join(s.overrides)}")
        return 0
    execution = execution_config(args)
    try:
        result = generate_dataset(args.out, cfg, specs=plan, overwrite=args.force, resume=args.resume,
                                  execution=execution)  # fmt: skip
    except KeyboardInterrupt:
        print(f"interrupted: the complete sessions are listed in {out.path('manifest.json')}; "
              f"rerun with --resume to record the rest", file=__import__("sys").stderr)  # fmt: skip
        return 130
    done = sum(s["status"] == "completed" for s in result.sessions)
    failed = [
        f"{s['name']} ({s.get('error') or s['status']})"
        for s in result.sessions
        if s["status"] != "completed"
    ]
    print(f"{args.out}: {done}/{len(result.sessions)} sessions completed ({len(result.recorded)} recorded now) in "
          f"{result.wall_s:.0f} s; manifest {result.manifest}; next: surgemod evaluate {args.out}")  # fmt: skip
    if failed:
        print("not completed: " + "; ".join(failed))
    return 0 if result.ok else 1


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add ``rig dataset`` to the rig CLI."""
    from rig.dataset import ENVIRONMENTS
    from rig.execution import add_execution_arguments
    from sim.views import CAMERA_VIEWS

    p = subparsers.add_parser(
        "dataset", help="record a simulated dataset with the paper's design (for surgemod evaluate)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    p.add_argument("--sim", action="store_true", help="use the simulated bench (required)")
    p.add_argument(
        "--out",
        required=True,
        help="output directory or fsspec URL (sessions, calibration, masks, manifest.json)",
    )
    p.add_argument(
        "--size",
        choices=["small", "paper"],
        default="small",
        help="small: a handful of short sessions; paper: 15 poke sessions per environment (default small)",
    )
    p.add_argument("--seed", type=int, default=0, help="base seed; session i uses seed*1000+i (default 0)")
    p.add_argument(
        "--image-size", type=_image_size, metavar="WxH", help="rendered frame size (default 320x240)"
    )
    p.add_argument(
        "--natural-s", type=float, metavar="S", help="length of each natural-motion baseline, s (default 7)"
    )
    p.add_argument("--realism", choices=["clean", "realistic"], default="realistic",
                   help="the simulated camera: realistic (shot/read noise, gain flicker, vignetting, blur, lens "
                        "distortion, JPEG, a swaying mount) or clean (the renders as they are); default realistic")  # fmt: skip
    p.add_argument("--no-depth", action="store_true",
                   help="record colour only, no /camera/depth (smaller files, faster to record; enough for the "
                        "RGB-only estimator; default: depth too)")  # fmt: skip
    p.add_argument("--view", choices=sorted(CAMERA_VIEWS), default="overhead",
                   help="where the camera stands: overhead (the bench camera) or oblique (close and low, the "
                        "tissue filling the frame, the tool's shaft crossing it); default overhead")  # fmt: skip
    p.add_argument("--environments", type=_environments, metavar="NAME,...",
                   help=f"which environments to record, of {', '.join(ENVIRONMENTS)} (default phantom,exvivo: "
                        "the paper's; inclusion is a slab with a stiff nodule)")  # fmt: skip
    p.add_argument("--sweep", action="append", metavar="KEY=V1,V2",
                   help="record the plan once per value of a phantom parameter (repeat: the product)")  # fmt: skip
    p.add_argument(
        "--only",
        action="append",
        metavar="GLOB",
        help="record only the plan's sessions matching (repeatable)",
    )
    p.add_argument("--resume", action="store_true",
                   help="keep the sessions already complete (same request, file hash unchanged), record the rest")  # fmt: skip
    p.add_argument("--dry-run", action="store_true", help="list the sessions and their seeds, record nothing")
    p.add_argument("--force", action="store_true", help="overwrite a dataset already in --out")
    add_execution_arguments(p)
    p.set_defaults(func=cmd_dataset)
