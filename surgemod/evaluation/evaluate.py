"""``surgemod evaluate DIR``: score the estimator on a recorded dataset the way the paper does (§4.1).

Per environment the mode shapes come from its natural-motion session (organ mask from the dataset,
tool masked, whole pump periods); per poke session, and per contact point within it, the contact
force is estimated in a small ROI just in front of the contact (the tool hides the contact itself;
its pixels are masked and painted out before the flow) and compared with the F/T force projected
into image space (:mod:`surgemod.evaluation.groundtruth`), resampled to the frame times, z-scored: max NCC over
±``max_lag_s`` with its lag, then cosine, RMSE and MAE on the non-circular overlap at that lag
(:mod:`surgemod.evaluation.metrics`), for the norm, u and v. In pumping sessions the free pumping response,
learned from the clip's rest frames, is subtracted first (the uncompensated scores are kept too).
The per-session steps are in :mod:`surgemod.evaluation.scoring`; :mod:`surgemod.evaluation.report` writes the
paper's tables and figures. No-contact control sessions are estimated too: their force should stay
flat, and their spread is reported relative to the poke sessions'.

Each environment's modes and each session's scores are tasks of the execution layer
(:mod:`execution`; the worker side is :mod:`surgemod.evaluation.jobs`): in this process, on local
worker processes, a Dask scheduler or Slurm. Results are gathered in the manifest's order, so the
tables are the same bytes wherever they ran; ``run.json`` says how (``execution``). The force
textures of the figure come from each environment's first poke session.

Example::

    rig dataset --sim --out data --size small
    surgemod evaluate data --out data/report
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig.execution import (
    ExecutionConfig,
    Ref,
    Task,
    TaskOutcome,
    add_execution_arguments,
    execution_config,
    open_engine,
)
from rig.execution.storage import Storage
from surgemod.cli import Subcommand, out_dir, register
from surgemod.errors import InputFileError
from surgemod.evaluation.config import EnvContext, EvaluateConfig
from surgemod.evaluation.groundtruth import CameraModel, ToolGeometry, read_streams
from surgemod.evaluation.scoring import ClipScore, ControlScore
from surgemod.evaluation.segments import prepare, session_clip
from surgemod.flow import FlowConfig
from surgemod.masks import load_mask
from surgemod.modes import ModeBasis, ModeConfig
from surgemod.pipeline import ModesPipelineConfig, compute_modes
from surgemod.robust import add_robust_arguments, robust_from_args
from surgemod.solve import DEFAULT_DEPTH_ROI_SCALE, DEFAULT_RESIDUAL
from surgemod.window import add_flow_window_argument

__all__ = ["EvaluateConfig", "ClipScore", "ControlScore", "Evaluation", "evaluate_dataset", "load_manifest"]


@dataclass(frozen=True, kw_only=True, eq=False)
class Evaluation:
    """Everything an evaluation produced (the report files are written from it).

    :param textures: environment → (frames, (H, W, 2) force textures, titles, organ mask) for the figure.
    :param normal_gains: with depth, environment → {gain of n, calibration clip} (:mod:`surgemod.evaluation.normal_gain`).
    """

    root: Path
    out_dir: Path
    config: EvaluateConfig
    scores: tuple[ClipScore, ...]
    controls: tuple[ControlScore, ...]
    modes: dict[str, ModeBasis]
    skipped: tuple[str, ...]
    wall_s: float
    textures: dict[str, Any] = field(default_factory=dict)
    normal_gains: dict[str, dict[str, Any]] = field(default_factory=dict)


def load_manifest(root: str | Path | Storage) -> dict[str, Any]:
    """Read and check DIR/manifest.json of a dataset written by ``rig dataset`` (a path or fsspec URL)."""
    data = root if isinstance(root, Storage) else Storage.at(root)
    path = Path(data.path("manifest.json"))
    if not data.exists("manifest.json"):
        raise InputFileError(
            path, "no dataset manifest here (generate one with `rig dataset --sim --out DIR`)"
        )
    try:
        doc = json.loads(data.read_bytes("manifest.json"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputFileError(path, f"not a JSON manifest ({exc})") from exc
    if doc.get("format") != "surgebench-dataset" or doc.get("version") != 1:
        raise InputFileError(path, "not a surgebench-dataset version 1 manifest")
    return doc


def load_environment(root: Path, name: str, manifest: dict[str, Any]) -> EnvContext:
    """Calibration bundle, camera, organ mask and tool of one environment of the dataset."""
    from calibration.bundle import CalibrationBundle

    entry = manifest["environments"][name]
    bundle = CalibrationBundle.load(root / entry["calibration"])
    camera = CameraModel.from_bundle(bundle)
    w, h = camera.image_size
    mask = load_mask(root / entry["organ_mask"], (h, w), what=f"{name} organ mask")
    tool = manifest["tool"]
    return EnvContext(name=name, bundle=bundle, camera=camera, mask=mask, surface_z_m=float(tool["surface_z_m"]),
                      tool=ToolGeometry.from_dict(tool))  # fmt: skip


def environment_modes(env: EnvContext, spec: dict[str, Any], root: Path, cfg: EvaluateConfig) -> ModeBasis:
    """Mode shapes from the natural-motion session ``spec`` (its rest phase, tool masked and painted out)."""
    clip = session_clip(spec, root, cfg)
    lead = spec.get("lead_in_s")
    if lead:
        clip = clip.select_time(0.0, max(0.5, float(lead) - cfg.settle_s - 0.1))  # before the final vent
    if spec.get("pump_hz"):  # whole pump periods: the pump frequency falls on an rFFT bin (no leakage)
        period = clip.fps / float(spec["pump_hz"])
        n = int(round(period * np.floor(clip.n_frames / period)))
        if n >= 2 * cfg.k:
            clip = clip.slice(0, n)
    flow_clip, tool = prepare(clip, env, read_streams(root / spec["file"]), cfg)
    pipe = ModesPipelineConfig(modes=ModeConfig(k=cfg.k), flow=cfg.flow, robust=cfg.robust, depth=cfg.depth)
    return compute_modes(flow_clip, env.mask, config=pipe, tool_mask=tool)


def evaluate_dataset(
    root: str | Path,
    out_dir: str | Path | None = None,
    *,
    config: EvaluateConfig | None = None,
    execution: ExecutionConfig | None = None,
    log: Callable[[str], None] | None = None,
) -> Evaluation:
    """Score every completed poke session of the dataset at ``root``; write the report into ``out_dir``.

    ``root`` and ``out_dir`` may be paths or fsspec URLs; ``out_dir`` defaults to ``root/report``.
    The tables (Markdown and JSON) and figures are written by :func:`surgemod.evaluation.report.write_report`,
    the modes of each environment as ``modes_<env>.npz``, how it was computed into ``run.json``.
    Each environment's modes and each session's scores are tasks of ``execution`` (default: in this
    process); a failing session is listed in ``skipped`` with its error and the others go on.
    """
    from surgemod.evaluation.jobs import EnvJob, ScoreJob, environment_task, score_task
    from surgemod.evaluation.report import write_report

    cfg = config or EvaluateConfig()
    exe = execution or ExecutionConfig(workers=1, progress=False)
    data = Storage.at(root)
    report = Storage.at(out_dir if out_dir is not None else f"{data.url.rstrip('/')}/report")
    say = log or (lambda line: print(line, file=sys.stderr, flush=True))
    doc = load_manifest(data)
    t0 = time.perf_counter()
    wanted = [
        s
        for s in doc["sessions"]
        if cfg.only is None or s["role"] == "modes" or fnmatch.fnmatch(s["name"], cfg.only)
    ]
    skipped = [f"{s['name']}: {s['status']}" for s in wanted if s["status"] != "completed"]
    sessions = [s for s in wanted if s["status"] == "completed"]
    tasks: list[Task] = []
    env_of = {s["name"]: s["environment"] for s in sessions}
    for env_name, entry in doc["environments"].items():
        todo = [s for s in sessions if s["environment"] == env_name and s["role"] != "modes"]
        base = next((s for s in sessions if s["name"] == entry.get("modes_session")), None)
        if not todo:
            continue
        if base is None:
            skipped += [f"{s['name']}: no natural-motion session for {env_name}" for s in todo]
            continue
        tasks.append(Task(key=f"modes:{env_name}", fn=environment_task,
                          args=(EnvJob(root=data.url, name=env_name, manifest=doc, base=base, config=cfg),)))  # fmt: skip
        first_poke = next((s["name"] for s in todo if s["role"] == "poke"), None)
        for spec in todo:
            job = ScoreJob(root=data.url, report=report.url, spec=spec, config=cfg,
                           textures=cfg.plots and spec["name"] == first_poke)  # fmt: skip
            tasks.append(Task(key=spec["name"], fn=score_task, args=(job, Ref(f"modes:{env_name}"))))
    report.remove_temporaries([""])
    with open_engine(exe, log=say) as engine:
        if engine.client is not None:
            engine.write(engine.banner())
        info = engine.describe()

        def done(o: TaskOutcome) -> None:
            if not o.ok:
                line = f"{o.key}: FAILED: {o.error}"
            elif o.key.startswith("modes:"):
                m = o.value.modes
                line = (f"{o.key[6:]}: {m.n_modes} modes ({m.n_frames} frames, {m.freqs_hz.min():.2f}-"
                        f"{m.freqs_hz.max():.2f} Hz, {o.wall_s:.1f} s)")  # fmt: skip
            elif o.value.control is not None:
                line = f"{o.key}: no-contact control, predicted |F| std {o.value.control.pred_norm_std:.4g} ({o.wall_s:.1f} s)"
            else:
                line = "; ".join(
                    f"{c.clip_id}: CC norm {c.metrics['norm']['ncc']:.3f} (lag {c.metrics['norm']['lag_s']:+.2f} s), "
                    f"u {c.metrics['u']['ncc']:.3f}, v {c.metrics['v']['ncc']:.3f}"
                    for c in o.value.scores
                )
                line = f"{line or o.key + ': no clips'} ({o.wall_s:.1f} s)"
            engine.write(line) if exe.progress else say(line)

        try:
            outcomes = engine.run(tasks, desc="sessions", on_done=done)
        finally:
            report.remove_temporaries([""])
    scores: list[ClipScore] = []
    controls: list[ControlScore] = []
    modes: dict[str, ModeBasis] = {}
    textures: dict[str, Any] = {}
    for o in outcomes:  # the tasks' order (the manifest's), whatever order they finished in
        if not o.ok:
            skipped.append(f"{o.key}: {'not scored' if o.skipped else 'failed'}: {o.error}")
        elif o.key.startswith("modes:"):
            modes[o.key[6:]] = o.value.modes
        elif o.value.control is not None:
            controls.append(o.value.control)
        else:
            scores += o.value.scores
            if o.value.textures is not None:
                textures.setdefault(env_of[o.key], o.value.textures)
    controls = [_with_ratio(c, scores) for c in controls]
    gains: dict[str, dict[str, Any]] = {}
    if cfg.depth:  # n's scale against u and v, once per environment, before norm3 is scored
        from surgemod.evaluation.normal_gain import calibrate_norm3

        scores, gains = calibrate_norm3(scores, lambda rel: report.read_bytes(rel).decode("utf-8"),
                                        fps_of=lambda c: (c.n_frames - 1) / c.duration_s, max_lag_s=cfg.max_lag_s)  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="surgemod-report-") as tmp:
        local_out = report.local_path() if report.is_local else Path(tmp)
        for env_name, m in modes.items():
            m.save(local_out / f"modes_{env_name}.npz")
        ev = Evaluation(root=Path(data.root), out_dir=local_out, config=cfg, scores=tuple(scores), controls=tuple(controls),
                        modes=modes, skipped=tuple(skipped), wall_s=time.perf_counter() - t0, textures=textures,
                        normal_gains=gains)  # fmt: skip
        write_report(ev, doc)
        _record_execution(local_out / "run.json", info, outcomes)
        if not report.is_local:
            report.put_tree(local_out)
    return ev


def _record_execution(path: Path, info: dict[str, Any], outcomes: list[TaskOutcome]) -> None:
    """Add how the evaluation was computed (and each task's wall time and worker) to the report's run.json."""
    doc = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}
    doc["execution"] = {**info, "tasks": {o.key: o.timing() for o in outcomes}}
    tmp = path.with_name(f".tmp-{path.name}")
    tmp.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _with_ratio(c: ControlScore, scores: list[ClipScore]) -> ControlScore:
    pokes = [s.pred_norm_std for s in scores if s.environment == c.environment]
    if not pokes:
        return c
    return ControlScore(**{**asdict(c), "std_ratio": c.pred_norm_std / float(np.mean(pokes))})


# --------------------------------------------------------------------------- CLI


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "dataset", help="dataset folder or fsspec URL written by `rig dataset` (holds manifest.json)"
    )
    p.add_argument("--out", type=_report_location,
                   help="report folder (created if missing) or fsspec URL (default DATASET/report)")  # fmt: skip
    p.add_argument(
        "--method",
        choices=["A", "B", "C", "disp", "vel", "acc"],
        default="A",
        help="force estimator (default A)",
    )
    p.add_argument("--k", type=int, default=20, help="mode bins (default 20)")
    p.add_argument("--max-lag-s", type=float, default=1.0, help="NCC lag window, ± seconds (default 1)")
    p.add_argument("--roi-size-mm", type=float, default=8.0, help="ROI side on the tissue, mm (default 8)")
    p.add_argument(
        "--roi-offset-mm",
        type=float,
        default=7.0,
        help="ROI centre distance from the contact towards the camera, mm (default 7)",
    )
    p.add_argument(
        "--pump-compensation",
        choices=["pressure", "template", "none"],
        default="pressure",
        help="subtract the free pumping response learned from rest frames: from the recorded pressure "
        "(default), a template folded on the pump period, or none",
    )
    p.add_argument(
        "--no-paint-tool", action="store_true", help="do not paint the tool out of the frames before the flow"
    )
    p.add_argument(
        "--residual",
        type=float,
        default=DEFAULT_RESIDUAL,
        help=f"residual compliance of what the modes leave out, × s0² (default {DEFAULT_RESIDUAL:g}; 0: the paper's inverse)",
    )
    p.add_argument("--signal-fraction", type=float, default=0.1,
                   help="score u or v only where its projected std is at least this × the norm's (default 0.1)")  # fmt: skip
    p.add_argument(
        "--only", help="evaluate only the sessions whose name matches this glob (e.g. 'phantom_*')"
    )
    p.add_argument("--no-plots", action="store_true", help="tables only, no figures")
    p.add_argument("--depth", action="store_true",
                   help="RGB-D: modes over (u, v, w) from the sessions' /camera/depth; the tables gain n (into the "
                   "tissue, along the camera ray) and norm3 (default: RGB only, as the paper)")  # fmt: skip
    p.add_argument("--depth-roi-scale", type=float, default=DEFAULT_DEPTH_ROI_SCALE,
                   help=f"with --depth: n from the depth change of a region this many times the ROI's size (default "
                   f"{DEFAULT_DEPTH_ROI_SCALE:g}; 1: the ROI itself)")  # fmt: skip
    add_flow_window_argument(p)
    p.add_argument("--quiet", action="store_true", help="no per-session lines")
    add_robust_arguments(p)
    add_execution_arguments(p)


def _report_location(value: str) -> str:
    """argparse type of --out: a folder (created, checked writable) or an fsspec URL (checked by fsspec)."""
    if "://" in value and not value.startswith("file://"):
        return value
    return str(out_dir(value[len("file://") :] if value.startswith("file://") else value))


def _run(a: argparse.Namespace) -> int:
    data = Storage.at(a.dataset)
    if data.is_local and not data.local_path().is_dir():
        raise InputFileError(Path(a.dataset), "no such dataset directory")
    cfg = EvaluateConfig(k=a.k, method=a.method, max_lag_s=a.max_lag_s, roi_size_mm=a.roi_size_mm,
                         roi_offset_mm=a.roi_offset_mm, pump_compensation=a.pump_compensation,
                         paint_tool=not a.no_paint_tool, plots=not a.no_plots, only=a.only, residual=a.residual,
                         signal_fraction=a.signal_fraction, robust=robust_from_args(a), depth=a.depth,
                         depth_roi_scale=a.depth_roi_scale, flow=FlowConfig(window_margin_px=a.flow_window))  # fmt: skip
    report = Storage.at(a.out if a.out is not None else f"{data.url.rstrip('/')}/report")
    try:
        evaluate_dataset(a.dataset, report.url, config=cfg, execution=execution_config(a),
                         log=(lambda s: None) if a.quiet else None)  # fmt: skip
    except KeyboardInterrupt:  # the tasks are cancelled and the temporary files gone: only complete files
        print(f"interrupted: {report.url} holds no complete report; run it again", file=sys.stderr)
        return 130
    print(report.read_bytes("tables.md").decode("utf-8"))
    return 0


register(
    Subcommand(
        name="evaluate",
        help="score the estimator on a dataset: the paper's tables and figures",
        add_arguments=_args,
        run=_run,
        description="Modes from each environment's natural-motion session, contact force near each poke, compared "
        "with the F/T force projected into image space: max NCC (with lag), cosine, RMSE, MAE for the norm, u and "
        "v; tables (Markdown, JSON) and figures in the report directory.",
    )
)
