"""The tasks of a dataset evaluation, as a worker runs them: an environment's modes, one session's scores.

Each task reads what it needs from the dataset root (a local or shared folder, or an fsspec URL
fetched into a local cache first) and writes its per-clip series under a temporary folder next to
the report's ``series/``, moved into place once the session is scored, so an interrupted run leaves
only complete files. Values go back to the process that writes the report.
"""

from __future__ import annotations

import shutil
import tempfile
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from rig.execution.storage import TMP_PREFIX, Storage
from rig.execution.tasks import on_worker
from surgemod.evaluation.config import EnvContext, EvaluateConfig
from surgemod.evaluation.scoring import ClipScore, ControlScore

__all__ = ["EnvJob", "ScoreJob", "SessionScores", "environment_task", "score_task"]


@dataclass(frozen=True, kw_only=True)
class EnvJob:
    """An environment to prepare: its manifest entry, the tool, and the natural-motion session for its modes.

    :param root: the dataset (path or fsspec URL); ``manifest``: its parsed manifest.json.
    """

    root: str
    name: str
    manifest: dict[str, Any]
    base: dict[str, Any]
    config: EvaluateConfig


@dataclass(frozen=True, kw_only=True)
class ScoreJob:
    """One poke or control session to score; ``report``: the report root (path or URL) for its series.

    :param textures: also compute the force-texture frames of the figure (the environment's first poke).
    """

    root: str
    report: str
    spec: dict[str, Any]
    config: EvaluateConfig
    textures: bool = False


@dataclass(frozen=True, kw_only=True)
class SessionScores:
    """What scoring a session gave: clip scores (pokes) or a control score, and texture frames if asked."""

    session: str
    scores: tuple[ClipScore, ...] = ()
    control: ControlScore | None = None
    textures: Any = None


def _local_root(storage: Storage, rels: list[str], cache: Path) -> Path:
    return storage.fetch(rels, cache)


def _one_thread_on_a_worker() -> None:
    """On a Dask worker, OpenCV's thread pool to one thread: the cluster runs one task per core."""
    if on_worker():
        import cv2

        cv2.setNumThreads(1)


def environment_task(job: EnvJob) -> EnvContext:
    """The environment's calibration, camera, organ mask, tool and modes (from its natural-motion session)."""
    from surgemod.evaluation.evaluate import environment_modes, load_environment
    from surgemod.threads import blas_threads

    _one_thread_on_a_worker()
    storage = Storage.at(job.root)
    entry = job.manifest["environments"][job.name]
    with tempfile.TemporaryDirectory(prefix="surgemod-eval-") as cache, blas_threads(1):
        root = _local_root(
            storage, [entry["calibration"], entry["organ_mask"], job.base["file"]], Path(cache)
        )
        env = load_environment(root, job.name, job.manifest)
        return replace(env, modes=environment_modes(env, job.base, root, job.config))


def score_task(job: ScoreJob, env: EnvContext) -> SessionScores:
    """Score one session against its environment; its series CSVs are renamed into ``report/series``."""
    from surgemod.evaluation.scoring import score_control, score_session
    from surgemod.threads import blas_threads

    _one_thread_on_a_worker()
    storage, report = Storage.at(job.root), Storage.at(job.report)
    spec = job.spec
    work = (report.local_path() / f"{TMP_PREFIX}{uuid.uuid4().hex[:8]}-{spec['name']}" if report.is_local
            else Path(tempfile.mkdtemp(prefix="surgemod-eval-")))  # fmt: skip
    series = work / "series"  # the clip scores name their series "series/<clip>.csv"
    series.mkdir(parents=True)
    try:
        with blas_threads(1):
            root = _local_root(storage, [spec["file"]], work / "dataset")
            if spec["role"] == "control":
                out = SessionScores(
                    session=spec["name"], control=score_control(spec, env, root, job.config, series)
                )
            else:
                textures: dict[str, Any] | None = {} if job.textures else None
                scores = score_session(spec, env, root, job.config, series, textures)
                out = SessionScores(session=spec["name"], scores=tuple(scores),
                                    textures=(textures or {}).get(env.name))  # fmt: skip
        report.put_tree(series, "series")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out
