"""``rig dataset``: record the paper's experimental design on the simulated bench, for ``surgemod evaluate``.

    rig dataset --sim --out data --size small            # a handful of short sessions (a few minutes)
    rig dataset --sim --out data --size paper --seed 1   # 15 poke sessions per environment (~15 min)
    surgemod evaluate data                               # the paper's tables and figures

Two environments (a silicone-like phantom and a stiffer, differently textured ex-vivo-like one),
a natural-motion baseline each, the four experiments in static and pumping variants, no-contact
controls; seeds, protocol overrides and outcomes in DIR/manifest.json.
"""

from __future__ import annotations

import argparse
import os
import re
from pathlib import Path

from rig.errors import UserError
from rig.outputs import out_dir

os.environ.setdefault("MUJOCO_GL", "egl")


def _image_size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)x(\d+)", text.strip())
    if not m:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels, e.g. 320x240, got {text!r}")
    return int(m.group(2)), int(m.group(1))


def cmd_dataset(args: argparse.Namespace) -> int:
    """Generate the dataset; exit code 0 when every session completed, 1 otherwise."""
    from rig.dataset.generate import DatasetConfig, dataset_plan, generate_dataset

    if not args.sim:
        raise UserError("rig dataset records on the simulated bench only: pass --sim")
    out = Path(args.out)
    if (out / "manifest.json").exists() and not args.force:
        raise UserError(f"{out}: already holds a dataset (manifest.json); pass --force to overwrite it")
    kw = {} if args.image_size is None else {"image_hw": args.image_size}
    cfg = DatasetConfig(size=args.size, seed=args.seed, **kw)
    if args.dry_run:
        for s in dataset_plan(
            cfg.size, seed=cfg.seed, natural_s=cfg.natural_s, environments=cfg.environments
        ):
            print(f"{s.name:<40} {s.role:<8} seed {s.seed:<6} {s.protocol} {' '.join(s.overrides)}")
        return 0
    result = generate_dataset(out, cfg, overwrite=args.force)
    done = sum(s["status"] == "completed" for s in result.sessions)
    print(f"{out}: {done}/{len(result.sessions)} sessions completed in {result.wall_s:.0f} s; "
          f"manifest {result.manifest}; next: surgemod evaluate {out}")  # fmt: skip
    return 0 if result.ok else 1


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add ``rig dataset`` to the rig CLI."""
    p = subparsers.add_parser(
        "dataset", help="record a simulated dataset with the paper's design (for surgemod evaluate)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    p.add_argument("--sim", action="store_true", help="use the simulated bench (required)")
    p.add_argument(
        "--out", required=True, type=out_dir, help="output directory (sessions, calibration, masks, manifest.json)"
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
    p.add_argument("--dry-run", action="store_true", help="list the sessions and their seeds, record nothing")
    p.add_argument("--force", action="store_true", help="overwrite a dataset already in --out")
    p.set_defaults(func=cmd_dataset)
