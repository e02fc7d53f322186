"""A simulated dataset with the paper's design: two environments, natural-motion baselines, four experiments.

Each environment is one phantom (the silicone-like default, and a stiffer, darker, differently
textured "ex-vivo-like" one) seen by the same fixed camera. Per environment the generator records
a natural-motion baseline (the estimator's modal clip), the poking experiments of §Experiments in
static (no pumping) and pumping variants where the paper's tables have them (Phantom: Static and
Pumping × Normal and Shear; Ex-vivo: Static Normal and Shear, Pumping Normal), and a no-contact
control. Next to the sessions it writes what an evaluator needs and cannot get from the video:
the organ mask (the slab's top face projected through the phantom's camera), a calibration bundle
built from the phantom's **known** camera (intrinsics and extrinsics, not estimated: in the sim
the robot base frame is the MuJoCo world frame), and the tool geometry. ``manifest.json`` lists
every session with its seed, protocol overrides, contact points and outcome.

The plan (environments, sessions, seeds) is :mod:`rig.dataset.plan`. Layout::

    DIR/manifest.json
    DIR/<env>/calibration.json   DIR/<env>/organ_mask.png   DIR/<env>/<session>.mcap ...
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from rig.dataset.plan import ENVIRONMENTS, SIZES, DatasetConfig, Environment, SessionSpec, dataset_plan
from rig.dataset.plan import load_spec_protocol as _load
from rig.errors import UserError

__all__ = [
    "DATASET_FORMAT",
    "ENVIRONMENTS",
    "SIZES",
    "DatasetConfig",
    "DatasetResult",
    "Environment",
    "SessionSpec",
    "dataset_plan",
    "generate_dataset",
    "make_calibration_bundle",
    "organ_polygon_px",
]

os.environ.setdefault("MUJOCO_GL", "egl")

DATASET_FORMAT = "surgebench-dataset"
DATASET_VERSION = 1


# --------------------------------------------------------------------------- environment files


def organ_polygon_px(phantom: Any, *, inset_mm: float = 2.0) -> np.ndarray:
    """The slab's top face (inset by ``inset_mm`` from its edges) projected into the image, (4, 2) px."""
    from sim.phantom import SLAB_TOP_M

    h = 0.040 - inset_mm / 1000.0
    corners = np.array([[-h, -h, SLAB_TOP_M], [h, -h, SLAB_TOP_M], [h, h, SLAB_TOP_M], [-h, h, SLAB_TOP_M]])
    return phantom.project_world(corners)


def make_calibration_bundle(phantom: Any) -> Any:
    """A calibration bundle from the phantom's known camera: K, no distortion, T_base_cam, projection config.

    The projection reports the force the tool applies to the tissue (``negate``: the sim sensor reads
    the load on the tool), with the sensor axes equal to the tool axes (the sim's sensor frame).
    """
    from calibration.boards import BoardSpec
    from calibration.bundle import CalibrationBundle
    from calibration.handeye import HandEyeMethod, HandEyeResult
    from calibration.intrinsics import DistortionModel, IntrinsicsResult
    from calibration.projection import AxisMap, ProjectionConfig, ProjectionModel

    cfg = phantom.config
    rot, pos = phantom.camera_pose_world()
    t_base_cam = np.eye(4)
    t_base_cam[:3, :3], t_base_cam[:3, 3] = rot, pos
    intr = IntrinsicsResult(
        image_size=(cfg.width, cfg.height), camera_matrix=phantom.camera_matrix(), dist_coeffs=np.zeros(0),
        distortion=DistortionModel.NONE, rms_px=0.0, view_names=(), view_rms_px=(), rejected=(), board=BoardSpec(),
    )  # fmt: skip
    ext = HandEyeResult(
        T_base_cam=t_base_cam, T_tool_board=np.eye(4), method=HandEyeMethod.SHAH, refined=False, n_poses=0,
        rotation_residual_deg=(), translation_residual_mm=(), reprojection_rms_px=math.nan,
    )  # fmt: skip
    proj = ProjectionConfig(
        sensor_axes=AxisMap(axes=("+x", "+y", "+z")), model=ProjectionModel.PERSPECTIVE, negate=True
    )
    bundle = CalibrationBundle.new()
    for name, value in (("intrinsics", intr), ("extrinsics", ext), ("projection", proj)):
        bundle = bundle.with_section(name, value, now=bundle.created_utc)
    return replace(bundle, notes="sim: the phantom's known camera (sim.phantom camera_matrix / camera_pose_world), "
                                 "base frame = MuJoCo world frame; not estimated")  # fmt: skip


def _write_environment(root: Path, env: Environment, cfg: DatasetConfig) -> dict[str, Any]:
    """Calibration bundle and organ mask of one environment; returns its manifest entry."""
    import cv2

    from sim.phantom import Phantom, PhantomConfig

    h, w = cfg.image_hw
    phantom = Phantom(PhantomConfig(**_phantom_overrides(env, cfg)), render=False)
    try:
        bundle = make_calibration_bundle(phantom)
        poly = organ_polygon_px(phantom)
    finally:
        phantom.close()
    env_dir = root / env.name
    env_dir.mkdir(parents=True, exist_ok=True)
    bundle.save(env_dir / "calibration.json")
    mask = np.zeros((h, w), np.uint8)
    cv2.fillPoly(mask, [np.round(poly).astype(np.int32)], 255)
    cv2.imwrite(str(env_dir / "organ_mask.png"), mask)
    return {
        "description": env.description,
        "phantom": _phantom_overrides(env, cfg),
        "depth_scale": env.depth_scale,
        "calibration": f"{env.name}/calibration.json",
        "calibration_sha256": bundle.sha256,
        "calibration_source": "phantom known camera (intrinsics + extrinsics from sim.phantom, not estimated)",
        "organ_mask": f"{env.name}/organ_mask.png",
        "organ_polygon_px": np.round(poly, 3).tolist(),
        "organ_mask_source": "slab top face (z = 25 mm, inset 2 mm) projected through the known camera",
    }


def _phantom_overrides(env: Environment, cfg: DatasetConfig) -> dict[str, Any]:
    h, w = cfg.image_hw
    return {**env.phantom, "width": w, "height": h}


def _tool_geometry() -> dict[str, Any]:
    from sim.phantom import SLAB_TOP_M, TOOL_LENGTH_M

    return {
        "kind": "capsule",
        "radius_m": 0.005,
        "segment_tool_m": [[0.0, 0.0, 0.0], [0.0, 0.0, -0.150]],
        "tip_tool_m": [0.0, 0.0, -TOOL_LENGTH_M],
        "surface_z_m": SLAB_TOP_M,
        "note": "tool frame = flange frame of /arm/state (x, y, z mm; rx, ry, rz deg, extrinsic XYZ)",
    }


# --------------------------------------------------------------------------- generation


@dataclass(frozen=True, kw_only=True)
class DatasetResult:
    """Where the dataset went and how each session ended."""

    root: Path
    manifest: Path
    sessions: tuple[dict[str, Any], ...]
    wall_s: float

    @property
    def ok(self) -> bool:
        return all(s["status"] == "completed" for s in self.sessions)


def _session_entry(spec: SessionSpec, protocol: Any, result: Any, root: Path) -> dict[str, Any]:
    points = [list(t.point_mm) for _, _, t in protocol.iter_trials()]
    return {
        **asdict(spec),
        "overrides": list(spec.overrides),
        "file": str(result.path.relative_to(root)),
        "protocol_summary": protocol.summary(),
        "pumping": protocol.pumping.enabled,
        "pump_hz": protocol.pumping.freq_hz if protocol.pumping.enabled else None,
        "lead_in_s": protocol.lead_in_s,
        "rest_s": protocol.rest_s,
        "contact_points_mm": points,
        "trials": [t.to_mapping() for _, _, t in protocol.iter_trials()],
        "status": result.status,
        "session_s": round(result.session_s, 6),
        "wall_s": round(result.wall_s, 3),
        "pushes": [
            {
                "trial": p.trial,
                "force_n": round(p.force_n, 4),
                "depth_mm": round(p.depth_mm, 4),
                "settled": p.settled,
            }
            for p in result.pushes
        ],  # fmt: skip
    }


def generate_dataset(
    out_dir: str | Path,
    config: DatasetConfig | None = None,
    *,
    specs: Sequence[SessionSpec] | None = None,
    flat: bool = False,
    overwrite: bool = False,
    log: Callable[[str], None] | None = None,
) -> DatasetResult:
    """Record every session of the plan into ``out_dir`` and write ``manifest.json`` (sim bench only).

    :param specs: the sessions to record (default :func:`dataset_plan` of ``config``).
    :param flat: put the session files in ``out_dir`` itself instead of ``out_dir/<env>/``.
    :param overwrite: replace session files of the plan that already exist (else the recorder refuses).
    :param log: called with one line per session (default: stderr).
    """
    from rig.bench_config import load_bench_config
    from rig.protocol.run import run_protocol
    from rig.session.metadata import package_versions

    cfg = config or DatasetConfig()
    say = log or (lambda line: print(line, file=sys.stderr, flush=True))
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    plan = list(specs) if specs is not None else dataset_plan(cfg.size, seed=cfg.seed, natural_s=cfg.natural_s,
                                                              environments=cfg.environments)  # fmt: skip
    protocols = [_load(s) for s in plan]  # every override is checked before anything runs
    envs = list(dict.fromkeys(s.environment for s in plan))
    if any(s.environment not in ENVIRONMENTS for s in plan):
        raise UserError(f"unknown environment in {sorted(set(envs) - set(ENVIRONMENTS))}")
    for spec in plan:
        path = (root if flat else root / spec.environment) / f"{spec.name}.mcap"
        if path.exists():
            if not overwrite:
                raise UserError(f"{path}: exists; choose another --out or overwrite it (--force)")
            path.unlink()
    base = load_bench_config(None)
    t0 = time.perf_counter()
    env_entries: dict[str, Any] = {}
    benches: dict[str, Any] = {}
    for name in envs:
        env_entries[name] = _write_environment(root, ENVIRONMENTS[name], cfg)
        env_entries[name]["modes_session"] = next(
            (s.name for s in plan if s.environment == name and s.role == "modes"), None
        )
        benches[name] = replace(base, calibration=root / env_entries[name]["calibration"])
    entries: list[dict[str, Any]] = []
    for i, (spec, protocol) in enumerate(zip(plan, protocols, strict=True), start=1):
        env = ENVIRONMENTS[spec.environment]
        tags = {"environment": spec.environment, "dataset_role": spec.role, "variant": spec.variant,
                "force_type": spec.force_type or "", "experiment": spec.experiment, "dataset_seed": cfg.seed}  # fmt: skip
        result = run_protocol(protocol, benches[spec.environment], root if flat else root / spec.environment, seed=spec.seed,
                              phantom_overrides=_phantom_overrides(env, cfg), tags=tags, name=spec.name)  # fmt: skip
        entries.append(_session_entry(spec, protocol, result, root))
        say(f"[{i}/{len(plan)}] {spec.name}: {result.status}, {result.session_s:.1f} s simulated in "
            f"{result.wall_s:.1f} s ({protocol.summary()})")  # fmt: skip
        _write_manifest(
            root, cfg, env_entries, entries, time.perf_counter() - t0, package_versions(), complete=False
        )
    wall = time.perf_counter() - t0
    manifest = _write_manifest(root, cfg, env_entries, entries, wall, package_versions(), complete=True)
    return DatasetResult(root=root, manifest=manifest, sessions=tuple(entries), wall_s=wall)


def _write_manifest(root: Path, cfg: DatasetConfig, envs: dict[str, Any], sessions: list[dict[str, Any]],
                    wall_s: float, versions: dict[str, str], *, complete: bool) -> Path:  # fmt: skip
    """Write manifest.json atomically (after every session, so an interrupted run still lists what it has)."""
    doc = {
        "format": DATASET_FORMAT,
        "version": DATASET_VERSION,
        "complete": complete,
        "size": cfg.size,
        "seed": cfg.seed,
        "image_hw": list(cfg.image_hw),
        "natural_s": cfg.natural_s,
        "backend": "sim",
        "generator": "rig dataset --sim (rig/dataset/generate.py)",
        "seed_rule": "session i (0-based, recording order) uses seed * 1000 + i for the sim twins' noise",
        "tool": _tool_geometry(),
        "environments": envs,
        "sessions": sessions,
        "wall_s": round(wall_s, 1),
        "versions": versions,
    }
    path = root / "manifest.json"
    tmp = root / ".manifest.json.tmp"
    tmp.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path
