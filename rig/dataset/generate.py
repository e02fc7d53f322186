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
every session with its seed, protocol overrides, contact points, outcome and content hashes.

Sessions are independent tasks of the execution layer (:mod:`execution`): in this process, on a
local Dask cluster, an existing scheduler or Slurm; the files do not depend on which
(:mod:`rig.dataset.digest`). Only this process writes the manifest: after every finished session,
so an interrupted run lists what it has and ``resume=True`` records only the rest.

The plan (environments, sessions, seeds) is :mod:`rig.dataset.plan`; sweeps :mod:`rig.dataset.sweep`;
one session's recording :mod:`rig.dataset.record`. Layout::

    DIR/manifest.json
    DIR/<env>/calibration.json   DIR/<env>/organ_mask.png   DIR/<env>/<session>.mcap ...
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from rig.dataset.digest import spec_sha256
from rig.dataset.environment import environment_files, tool_geometry
from rig.dataset.manifest import DATASET_FORMAT, DATASET_VERSION, read_manifest, write_manifest
from rig.dataset.plan import ENVIRONMENTS, DatasetConfig, Environment, SessionSpec, dataset_plan
from rig.dataset.plan import load_spec_protocol as _load
from rig.dataset.record import SessionJob, record_session
from rig.dataset.sweep import apply_sweeps
from rig.errors import UserError
from rig.execution import ExecutionConfig, Task, TaskOutcome, open_engine
from rig.execution.storage import Storage
from sim.depth import DEPTH_MODEL

__all__ = ["SIM_EPOCH_UTC_NS", "DatasetResult", "generate_dataset"]

os.environ.setdefault("MUJOCO_GL", "egl")

#: UTC of simulated time 0 in every dataset session (2025-01-01T00:00:00Z): a fixed epoch, so a
#: session's bytes are a function of its spec (the wall-clock time of the run is in the manifest)
SIM_EPOCH_UTC_NS = 1_735_689_600_000_000_000
SIM_EPOCH_UTC = "2025-01-01T00:00:00Z"


@dataclass(frozen=True, kw_only=True)
class DatasetResult:
    """Where the dataset went and how each session ended.

    :param recorded: the sessions recorded by this run (the others were complete already, ``resume``).
    """

    root: Path | str
    manifest: Path | str
    sessions: tuple[dict[str, Any], ...]
    recorded: tuple[str, ...]
    wall_s: float

    @property
    def ok(self) -> bool:
        return all(s["status"] == "completed" for s in self.sessions)


def _request(spec: SessionSpec, env: Environment, phantom: dict[str, Any], realism: str,
             depth: bool = True) -> dict[str, Any]:  # fmt: skip
    """What a session file is a function of (its hash decides whether ``resume`` may keep the file).

    Without depth the request says so; with it (the default) it names the simulator's depth model
    (:data:`sim.depth.DEPTH_MODEL`), so ``resume`` records again a session whose depth an older model made.
    """
    return {"spec": {**asdict(spec), "overrides": list(spec.overrides)}, "phantom": phantom,
            "depth_scale": env.depth_scale, "epoch_utc_ns": SIM_EPOCH_UTC_NS, "format": DATASET_VERSION,
            "camera_realism": realism} | ({"depth_model": DEPTH_MODEL} if depth else {"camera_depth": False})  # fmt: skip


def generate_dataset(
    out_dir: str | Path,
    config: DatasetConfig | None = None,
    *,
    specs: Sequence[SessionSpec] | None = None,
    flat: bool = False,
    overwrite: bool = False,
    resume: bool = False,
    execution: ExecutionConfig | None = None,
    log: Callable[[str], None] | None = None,
) -> DatasetResult:
    """Record every session of the plan into ``out_dir`` (a path or fsspec URL) and write ``manifest.json``.

    :param specs: the sessions to record (default :func:`dataset_plan` of ``config``, with its sweeps).
    :param flat: put the session files in ``out_dir`` itself instead of ``out_dir/<env>/``.
    :param overwrite: replace session files of the plan that already exist (else the recorder refuses).
    :param resume: keep the sessions the manifest lists as completed whose files still have the
        recorded hash and were asked the same (``spec_sha256``); record the others.
    :param execution: where the sessions are recorded (default: in this process, one after another).
    :param log: called with one line per session (default: stderr, above the progress bar).
    """
    cfg = config or DatasetConfig()
    exe = execution or ExecutionConfig(workers=1, progress=False)
    storage = Storage.at(out_dir)
    base_plan = list(specs) if specs is not None else dataset_plan(cfg.size, seed=cfg.seed, natural_s=cfg.natural_s,
                                                                   environments=cfg.environments)  # fmt: skip
    unknown = sorted({s.environment for s in base_plan} - set(ENVIRONMENTS))
    if unknown:
        raise UserError(f"unknown environment in {unknown}")
    plan, envs = apply_sweeps(base_plan, ENVIRONMENTS, cfg.sweeps)
    for s in plan:
        _load(s)  # every override is checked before anything runs
    h, w = cfg.image_hw
    view = {} if cfg.view == "overhead" else {"view": cfg.view}  # overhead: PhantomConfig's own default
    phantoms = {name: {**view, **env.phantom, "width": w, "height": h} for name, env in envs.items()}  # a swept view wins
    folder = {name: "" if flat else name for name in envs}
    requests = {s.name: spec_sha256(_request(s, envs[s.environment], phantoms[s.environment], cfg.realism, cfg.depth))
                for s in plan}  # fmt: skip
    kept = _complete_sessions(storage, plan, requests) if resume else {}
    for spec in plan:
        rel = f"{folder[spec.environment]}/{spec.name}.mcap".lstrip("/")
        if spec.name not in kept and storage.exists(rel):
            if not (overwrite or resume):
                raise UserError(
                    f"{storage.path(rel)}: exists; choose another --out, --resume or overwrite it (--force)"
                )
            storage.remove(rel)
    storage.remove_temporaries(sorted(set(folder.values())))  # what an interrupted run left
    t0 = time.perf_counter()
    started_utc = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    env_entries = {}
    for name, env in envs.items():
        env_entries[name] = environment_files(
            storage, env, phantoms[name], folder=name, created_utc=SIM_EPOCH_UTC, realism=cfg.realism
        )
        env_entries[name]["modes_session"] = next(
            (s.name for s in plan if s.environment == name and s.role == "modes"), None
        )
    entries: dict[str, dict[str, Any]] = dict(kept)
    timings: dict[str, dict[str, Any]] = {}
    todo = [s for s in plan if s.name not in kept]
    by_name = {s.name: s for s in plan}
    say = log or (lambda line: print(line, file=sys.stderr, flush=True))
    if kept:
        say(f"resume: {len(kept)} of {len(plan)} sessions complete (hashes match), recording {len(todo)}")
    info: dict[str, Any] = {}

    def manifest(complete: bool) -> str:
        ordered = [entries[s.name] for s in plan if s.name in entries]
        execution_doc = {**info, "started_utc": started_utc, "wall_s": round(time.perf_counter() - t0, 1),
                         "recorded": [s.name for s in todo if s.name in timings], "kept": sorted(kept),
                         "tasks": {k: timings[k] for k in sorted(timings)}}  # fmt: skip
        return write_manifest(
            storage, _manifest_doc(cfg, env_entries, ordered, complete=complete, execution=execution_doc)
        )

    tasks = [Task(key=s.name, fn=record_session, args=(SessionJob(
        spec=s, out=storage.url, folder=folder[s.environment], calibration=env_entries[s.environment]["calibration"],
        phantom=phantoms[s.environment], dataset_seed=cfg.seed, epoch_utc_ns=SIM_EPOCH_UTC_NS, realism=cfg.realism,
        depth=cfg.depth, spec_sha256=requests[s.name]),)) for s in todo]  # fmt: skip
    try:
        with open_engine(exe, log=say) as engine:
            info.update(engine.describe())
            if engine.client is not None:
                engine.write(engine.banner())

            def done(outcome: TaskOutcome) -> None:
                timings[outcome.key] = outcome.timing()
                spec = by_name[outcome.key]
                if outcome.ok:
                    entries[spec.name] = outcome.value
                    line = (f"{spec.name}: {outcome.value['status']}, {outcome.value['session_s']:.1f} s simulated "
                            f"in {outcome.wall_s:.1f} s ({outcome.value['protocol_summary']})")  # fmt: skip
                else:  # reported in the manifest with its error; the other sessions go on
                    entries[spec.name] = {**asdict(spec), "overrides": list(spec.overrides), "status": "failed",
                                          "error": outcome.error, "spec_sha256": requests[spec.name]}  # fmt: skip
                    line = f"{spec.name}: FAILED: {outcome.error}"
                engine.write(line) if exe.progress else say(line)
                manifest(complete=False)

            manifest(complete=False)
            engine.run(tasks, desc="sessions", on_done=done)
    finally:  # also on Ctrl-C, once the workers are gone: only complete files stay
        storage.remove_temporaries(sorted(set(folder.values())))
    path = manifest(complete=all(s.name in entries for s in plan))
    local = storage.is_local
    return DatasetResult(root=storage.local_path() if local else storage.url, manifest=Path(path) if local else path,
                         sessions=tuple(entries[s.name] for s in plan), recorded=tuple(s.name for s in todo),
                         wall_s=time.perf_counter() - t0)  # fmt: skip


def _complete_sessions(
    storage: Storage, plan: Sequence[SessionSpec], requests: dict[str, str]
) -> dict[str, dict[str, Any]]:
    """Entries of an earlier run to keep: completed, same request hash, file on disk with the recorded hash."""
    doc = read_manifest(storage)
    if doc is None:
        return {}
    old = {s.get("name"): s for s in doc.get("sessions", [])}
    kept = {}
    for spec in plan:
        e = old.get(spec.name)
        if not e or e.get("status") != "completed" or e.get("spec_sha256") != requests[spec.name]:
            continue
        if storage.exists(e["file"]) and storage.sha256(e["file"]) == e.get("file_sha256"):
            kept[spec.name] = e
    return kept


def _manifest_doc(cfg: DatasetConfig, envs: dict[str, Any], sessions: list[dict[str, Any]], *, complete: bool,
                  execution: dict[str, Any]) -> dict[str, Any]:  # fmt: skip
    from rig.session.metadata import package_versions

    return {
        "format": DATASET_FORMAT,
        "version": DATASET_VERSION,
        "complete": complete,
        "size": cfg.size,
        "seed": cfg.seed,
        "image_hw": list(cfg.image_hw),
        "natural_s": cfg.natural_s,
        "camera_realism": cfg.realism,
        "camera_view": cfg.view,
        "camera_depth": cfg.depth,
        "sweeps": [{"key": s.key, "values": list(s.texts)} for s in cfg.sweeps],
        "backend": "sim",
        "generator": "rig dataset --sim (rig/dataset/generate.py)",
        "seed_rule": "session i (0-based, recording order of the plan) uses seed * 1000 + i for the sim twins' noise; "
                     "swept copies of a session keep its seed",
        "epoch_utc": SIM_EPOCH_UTC,
        "tool": tool_geometry(),
        "environments": envs,
        "sessions": sessions,
        "versions": package_versions(),
        "execution": execution,
    }  # fmt: skip
