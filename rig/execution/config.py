"""Where tasks run, as options: ``--workers N``, ``--scheduler ADDRESS``, ``--cluster slurm --cluster-config TOML``.

The same options on ``rig dataset`` and ``surgemod evaluate``. ``--workers 1`` runs every task in
this process, one after another (no Dask at all); ``--workers N`` starts a local cluster of N
single-threaded worker processes (default: one per core this process may use); ``--scheduler``
joins a running cluster (``dask scheduler`` + ``dask worker``); ``--cluster slurm`` starts one
through dask-jobqueue with the ``[slurm]`` table of the TOML file as ``SLURMCluster`` arguments and
``[scale]`` saying how many jobs to ask for.
"""

from __future__ import annotations

import argparse
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from rig.execution.errors import ClusterConfigError

__all__ = [
    "ExecutionConfig",
    "SlurmSettings",
    "add_execution_arguments",
    "execution_config",
    "load_slurm_settings",
]

ClusterKind = Literal["slurm"]


def default_workers() -> int:
    """One worker per core this process may run on (the CPU affinity mask, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True, kw_only=True)
class ExecutionConfig:
    """How to run a set of independent tasks.

    :param workers: local worker processes (1: in this process, no Dask); None: one per core.
    :param scheduler: address of a running Dask scheduler (``tcp://host:8786``); excludes ``workers``.
    :param cluster: "slurm": start workers as Slurm jobs through dask-jobqueue (needs ``cluster_config``).
    :param cluster_config: TOML file with the ``[slurm]`` and ``[scale]`` tables.
    :param progress: show the progress bar (stderr).
    :param wait_workers_s: how long to wait for a first worker of a scheduler or Slurm cluster.
    """

    workers: int | None = None
    scheduler: str | None = None
    cluster: ClusterKind | None = None
    cluster_config: Path | None = None
    progress: bool = True
    wait_workers_s: float = 60.0

    def __post_init__(self) -> None:
        if self.workers is not None and (not isinstance(self.workers, int) or self.workers < 1):
            raise ClusterConfigError("--workers", f"expected an integer >= 1, got {self.workers!r}")
        if self.scheduler is not None and self.cluster is not None:
            raise ClusterConfigError("--scheduler", "give either --scheduler or --cluster, not both")
        if (self.scheduler is not None or self.cluster is not None) and self.workers is not None:
            raise ClusterConfigError(
                "--workers", "with --scheduler or --cluster the cluster decides the workers"
            )
        if self.scheduler is not None and not self.scheduler.strip():
            raise ClusterConfigError("--scheduler", "expected an address such as tcp://10.0.0.5:8786")
        if self.cluster is not None and self.cluster != "slurm":
            raise ClusterConfigError("--cluster", f"expected one of ['slurm'], got {self.cluster!r}")
        if self.cluster == "slurm" and self.cluster_config is None:
            raise ClusterConfigError("--cluster slurm", "needs --cluster-config TOML (the [slurm] settings)")
        if self.wait_workers_s <= 0:
            raise ClusterConfigError("wait_workers_s", f"expected > 0 s, got {self.wait_workers_s}")

    @property
    def n_local_workers(self) -> int:
        """The local worker count (``workers`` or one per core)."""
        return self.workers if self.workers is not None else default_workers()

    @property
    def in_process(self) -> bool:
        """True when every task runs in this process (one local worker, no scheduler or cluster)."""
        return self.scheduler is None and self.cluster is None and self.n_local_workers == 1


@dataclass(frozen=True, kw_only=True)
class SlurmSettings:
    """The cluster TOML: ``[slurm]`` keyword arguments of ``dask_jobqueue.SLURMCluster`` and how to scale.

    :param jobs: Slurm jobs to submit at once (``[scale] jobs``); or ``minimum_jobs`` / ``maximum_jobs``
        to let the cluster adapt between the two as tasks queue up.
    """

    path: Path
    cluster_kwargs: dict[str, Any]
    jobs: int | None = None
    minimum_jobs: int | None = None
    maximum_jobs: int | None = None


def load_slurm_settings(path: str | Path) -> SlurmSettings:
    """Read and check the cluster TOML (unknown tables, keys and bad counts name the key)."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ClusterConfigError(p, f"cannot read the cluster settings ({exc.strerror or exc})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ClusterConfigError(p, f"not TOML ({exc})") from exc
    unknown = sorted(set(doc) - {"slurm", "scale"})
    if unknown:
        raise ClusterConfigError(p, f"unknown table(s) {unknown}; expected [slurm] and [scale]")
    slurm = doc.get("slurm")
    if not isinstance(slurm, dict) or not slurm:
        raise ClusterConfigError(p, "needs a [slurm] table (queue, cores, memory, walltime, ...)")
    _check_slurm_keys(p, slurm)
    scale = doc.get("scale", {})
    allowed = {"jobs", "minimum_jobs", "maximum_jobs"}
    bad = sorted(set(scale) - allowed)
    if bad:
        raise ClusterConfigError(p, f"[scale]: unknown key(s) {bad}; expected some of {sorted(allowed)}")
    for key, value in scale.items():
        if (
            not isinstance(value, int)
            or isinstance(value, bool)
            or value < (0 if key == "minimum_jobs" else 1)
        ):
            raise ClusterConfigError(p, f"[scale] {key}: expected a job count, got {value!r}")
    if "jobs" in scale and ({"minimum_jobs", "maximum_jobs"} & set(scale)):
        raise ClusterConfigError(p, "[scale]: give jobs, or minimum_jobs/maximum_jobs (adaptive), not both")
    if "minimum_jobs" in scale and "maximum_jobs" not in scale:
        raise ClusterConfigError(p, "[scale]: minimum_jobs needs maximum_jobs")
    if scale.get("minimum_jobs", 0) > scale.get("maximum_jobs", 1 << 30):
        raise ClusterConfigError(p, "[scale]: minimum_jobs > maximum_jobs")
    jobs = scale.get("jobs", None if "maximum_jobs" in scale else 1)
    return SlurmSettings(path=p, cluster_kwargs=dict(slurm), jobs=jobs, minimum_jobs=scale.get("minimum_jobs"),
                         maximum_jobs=scale.get("maximum_jobs"))  # fmt: skip


def _check_slurm_keys(path: Path, slurm: dict[str, Any]) -> None:
    """Every [slurm] key must be a SLURMCluster / SLURMJob argument (a typo fails here, not in sbatch)."""
    import inspect

    try:
        from dask_jobqueue.core import Job, JobQueueCluster
        from dask_jobqueue.slurm import SLURMJob
    except ImportError as exc:  # pragma: no cover - a dependency
        raise ClusterConfigError(
            "--cluster slurm", "needs dask-jobqueue (pip install dask-jobqueue)"
        ) from exc
    names: set[str] = set()
    for fn in (SLURMJob.__init__, Job.__init__, JobQueueCluster.__init__):
        names |= {n for n, prm in inspect.signature(fn).parameters.items() if prm.kind is prm.KEYWORD_ONLY
                  or prm.kind is prm.POSITIONAL_OR_KEYWORD}  # fmt: skip
    names -= {"self", "scheduler", "name", "config_name", "job_cls"}
    bad = sorted(set(slurm) - names)
    if bad:
        raise ClusterConfigError(path, f"[slurm]: unknown key(s) {bad}; expected SLURMCluster arguments "
                                       f"such as {sorted(names & {'queue', 'account', 'cores', 'memory', 'processes', 'walltime'})}")  # fmt: skip


def add_execution_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the execution options (the same on every command that runs many tasks)."""
    g = parser.add_argument_group("where it runs (Dask)")
    g.add_argument("--workers", type=int, metavar="N",
                   help=f"local worker processes; 1 runs in this process (default: one per core, {default_workers()} here)")  # fmt: skip
    g.add_argument(
        "--scheduler", metavar="ADDRESS", help="run on an existing Dask cluster, e.g. tcp://10.0.0.5:8786"
    )
    g.add_argument("--cluster", choices=["slurm"], help="start workers as Slurm jobs (dask-jobqueue)")
    g.add_argument("--cluster-config", type=Path, metavar="TOML",
                   help="the cluster's settings: [slurm] SLURMCluster arguments, [scale] jobs")  # fmt: skip
    g.add_argument("--no-progress", action="store_true", help="no progress bar")


def execution_config(args: argparse.Namespace) -> ExecutionConfig:
    """The :class:`ExecutionConfig` of parsed :func:`add_execution_arguments` options."""
    return ExecutionConfig(workers=args.workers, scheduler=args.scheduler, cluster=args.cluster,
                           cluster_config=args.cluster_config, progress=not args.no_progress)  # fmt: skip
