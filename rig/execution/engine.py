"""The engine: runs :class:`~execution.tasks.Task` lists in this process or on a Dask cluster.

Why Dask ``distributed``: its scheduler already does what a hand-written pool would have to grow
(work stealing, retrying the tasks of a worker that died on another one, a dashboard, clusters on
Slurm through dask-jobqueue), and the same code runs on a laptop and a lab's cluster. Tasks are
submitted with ``pure=False`` (each runs once per submission) and results come back in the tasks'
order, so what a caller writes does not depend on which worker finished first.
"""

from __future__ import annotations

import contextlib
import logging
import platform
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from rig.execution.config import ExecutionConfig, load_slurm_settings
from rig.execution.errors import ClusterConfigError, SchedulerUnreachableError
from rig.execution.tasks import Ref, Task, TaskOutcome, call_task

__all__ = ["WORKER_CONFIG", "Engine", "open_engine"]

#: Dask settings of the local workers we start: our tasks are long, CPU-bound and allocate large
#: arrays. Dask's nanny sets MALLOC_TRIM_THRESHOLD_ for its workers, which also freezes glibc's
#: mmap threshold, so every large array is a fresh mmap with page faults (measured: 2-3x the CPU
#: time per task); its statistical profiler samples each task's stack every 10 ms. Both are off;
#: native thread pools stay at one thread per worker, as Dask's default.
WORKER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.nanny.pre-spawn-environ": {
        "OMP_NUM_THREADS": 1,
        "MKL_NUM_THREADS": 1,
        "OPENBLAS_NUM_THREADS": 1,
    },
}


class Engine:
    """Where tasks run; use :func:`open_engine` (a context manager) to get one.

    :param client: a ``distributed.Client``, or None to run every task in this process.
    :param mode: "in-process", "local", "scheduler" or "slurm" (for the manifest).
    """

    def __init__(self, config: ExecutionConfig, *, client: Any = None, mode: str = "in-process",
                 log: Callable[[str], None] | None = None) -> None:  # fmt: skip
        self.config = config
        self.client = client
        self.mode = mode
        self.log = log or (lambda line: print(line, file=sys.stderr, flush=True))

    # ------------------------------------------------------------------ what the manifest says
    @property
    def dashboard(self) -> str | None:
        """The Dask dashboard's address, when one is served (bokeh installed)."""
        if self.client is None:
            return None
        try:
            import bokeh  # noqa: F401 - the dashboard needs it
        except ImportError:
            return None
        return str(self.client.dashboard_link)

    def n_workers(self) -> int:
        """Workers the tasks can use now (1 in this process)."""
        if self.client is None:
            return 1
        return len(self.client.scheduler_info(n_workers=-1)["workers"])

    def describe(self) -> dict[str, Any]:
        """How the tasks are computed: mode, workers, scheduler, dashboard and software versions."""
        versions = {"python": platform.python_version()}
        scheduler = None
        if self.client is not None:
            import dask
            import distributed

            versions |= {"dask": dask.__version__, "distributed": distributed.__version__}
            scheduler = self.client.scheduler.address
        return {"mode": self.mode, "workers": self.n_workers(), "scheduler": scheduler, "dashboard": self.dashboard,
                "versions": versions}  # fmt: skip

    def banner(self) -> str:
        """One line for the terminal: where it runs and the dashboard."""
        if self.client is None:
            return "running in this process (--workers 1)"
        d = self.describe()
        dash = (
            f"; dashboard {d['dashboard']}"
            if d["dashboard"]
            else "; no dashboard (pip install bokeh for one)"
        )
        return f"running on {d['workers']} Dask worker(s), {self.mode} scheduler {d['scheduler']}{dash}"

    # ------------------------------------------------------------------ running
    def run(self, tasks: Sequence[Task], *, desc: str = "tasks",
            on_done: Callable[[TaskOutcome], None] | None = None) -> list[TaskOutcome]:  # fmt: skip
        """Run every task; one :class:`TaskOutcome` per task, in the tasks' order.

        ``on_done`` is called in this process as each task finishes (completion order), e.g. to
        rewrite a manifest. A Ctrl-C cancels what is queued and re-raises ``KeyboardInterrupt``.
        A :class:`~execution.tasks.Ref` must name an earlier task of ``tasks``.
        """
        keys = [t.key for t in tasks]
        if len(set(keys)) != len(keys):
            raise ValueError(f"task keys must be unique, got duplicates in {keys}")
        seen: set[str] = set()
        for t in tasks:
            missing = [r for r in t.refs if r not in seen]
            if missing:
                raise ValueError(f"task {t.key}: needs {missing}, which are not earlier tasks")
            seen.add(t.key)
        bar = _progress(len(tasks), desc, self.config.progress)
        done = on_done or (lambda _o: None)
        try:
            if self.client is None:
                return self._run_here(tasks, bar, done)
            return self._run_dask(tasks, bar, done)
        finally:
            bar.close()

    def write(self, line: str) -> None:
        """Print a line above the progress bar."""
        from tqdm import tqdm

        if self.config.progress:
            tqdm.write(line, file=sys.stderr)
        else:
            self.log(line)

    def _run_here(
        self, tasks: Sequence[Task], bar: Any, done: Callable[[TaskOutcome], None]
    ) -> list[TaskOutcome]:
        results: dict[str, TaskOutcome] = {}
        for t in tasks:
            args = tuple(results[a.key] if isinstance(a, Ref) else a for a in t.args)
            kwargs = {k: results[v.key] if isinstance(v, Ref) else v for k, v in t.kwargs.items()}
            results[t.key] = call_task(t.key, t.fn, args, kwargs)
            bar.update(1)
            done(results[t.key])
        return [results[t.key] for t in tasks]

    def _run_dask(
        self, tasks: Sequence[Task], bar: Any, done: Callable[[TaskOutcome], None]
    ) -> list[TaskOutcome]:
        from distributed import as_completed

        futures: dict[str, Any] = {}
        order: dict[Any, str] = {}
        for t in tasks:
            args = tuple(futures[a.key] if isinstance(a, Ref) else a for a in t.args)
            kwargs = {k: futures[v.key] if isinstance(v, Ref) else v for k, v in t.kwargs.items()}
            fut = self.client.submit(
                call_task, t.key, t.fn, args, kwargs, pure=False, key=f"{t.key}-{_token()}"
            )
            futures[t.key] = fut
            order[fut.key] = t.key
        results: dict[str, TaskOutcome] = {}
        try:
            for fut in as_completed(list(futures.values())):
                key = order[fut.key]
                results[key] = self._outcome(key, fut)
                bar.update(1)
                done(results[key])
        except BaseException:  # Ctrl-C (KeyboardInterrupt) or a lost scheduler: nothing keeps running for us
            with contextlib.suppress(Exception):
                self.client.cancel(list(futures.values()), force=True)
            raise
        return [results[t.key] for t in tasks]

    @staticmethod
    def _outcome(key: str, fut: Any) -> TaskOutcome:
        """The future's TaskOutcome; a task that could not finish (e.g. it killed every worker it ran on)."""
        try:
            return fut.result()
        except Exception as exc:  # noqa: BLE001 - KilledWorker, CancelledError: reported like a failing task
            return TaskOutcome(
                key=key, ok=False, error=f"{type(exc).__name__}: {exc}".splitlines()[0], worker=""
            )


def _token() -> str:
    import uuid

    return uuid.uuid4().hex[:12]


def _progress(total: int, desc: str, enabled: bool) -> Any:
    """One bar over the tasks with rate and ETA (tqdm), on stderr."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="task", file=sys.stderr, disable=not enabled, dynamic_ncols=True,
                bar_format="{desc}: {n_fmt}/{total_fmt} |{bar}| {elapsed} elapsed, ETA {remaining}")  # fmt: skip


@contextlib.contextmanager
def open_engine(
    config: ExecutionConfig | None = None, *, log: Callable[[str], None] | None = None
) -> Iterator[Engine]:
    """An :class:`Engine` for ``config``: started on entry (cluster, client), closed on exit."""
    cfg = config or ExecutionConfig(workers=1)
    if cfg.in_process:
        yield Engine(cfg, log=log)
        return
    try:
        import dask  # noqa: F401 - checked here, used by distributed
        from distributed import Client
    except ImportError as exc:  # pragma: no cover - a dependency
        raise ClusterConfigError(
            "--workers", "needs dask[distributed] (pip install 'dask[distributed]')"
        ) from exc
    with contextlib.ExitStack() as stack:
        if cfg.scheduler is not None:
            try:
                client = stack.enter_context(
                    Client(cfg.scheduler, timeout=f"{min(10.0, cfg.wait_workers_s)}s")
                )
            except (OSError, TimeoutError) as exc:
                raise SchedulerUnreachableError(cfg.scheduler, f"no scheduler answered ({exc})") from exc
            mode = "scheduler"
        elif cfg.cluster == "slurm":
            assert cfg.cluster_config is not None
            cluster = stack.enter_context(slurm_cluster(cfg.cluster_config))
            client = stack.enter_context(Client(cluster))
            mode = "slurm"
        else:
            from distributed import LocalCluster

            stack.enter_context(dask.config.set(WORKER_CONFIG))
            cluster = stack.enter_context(LocalCluster(n_workers=cfg.n_local_workers, threads_per_worker=1,
                                                       processes=True, silence_logs=logging.ERROR,
                                                       dashboard_address=":0"))  # a free port: never 8787's warning  # fmt: skip
            client = stack.enter_context(Client(cluster))
            mode = "local"
        if mode != "local":
            try:
                client.wait_for_workers(1, timeout=cfg.wait_workers_s)
            except TimeoutError as exc:
                raise SchedulerUnreachableError(client.scheduler.address, f"no worker joined within "
                                                                         f"{cfg.wait_workers_s:g} s") from exc  # fmt: skip
        yield Engine(cfg, client=client, mode=mode, log=log)


@contextlib.contextmanager
def slurm_cluster(path: Any) -> Iterator[Any]:
    """A ``dask_jobqueue.SLURMCluster`` from the cluster TOML, scaled (or adaptive) as it says."""
    from dask_jobqueue import SLURMCluster

    s = load_slurm_settings(path)
    try:
        cluster = SLURMCluster(**s.cluster_kwargs)
    except (TypeError, ValueError) as exc:
        raise ClusterConfigError(s.path, f"[slurm]: {exc}") from exc
    with cluster:
        if s.maximum_jobs is not None:
            cluster.adapt(minimum_jobs=s.minimum_jobs or 0, maximum_jobs=s.maximum_jobs)
        else:
            cluster.scale(jobs=s.jobs or 1)
        yield cluster
