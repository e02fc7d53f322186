"""A task (a function call with a stable key), a reference to another task's result, and an outcome.

:func:`call_task` is what runs on a worker (or in this process): it replaces each :class:`Ref` argument
by that task's value, times the call, and turns an exception into a failed :class:`TaskOutcome`
instead of raising, so one failing session is a line in the report and the others go on.
"""

from __future__ import annotations

import os
import socket
import sys
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Ref", "Task", "TaskOutcome", "call_task", "on_worker"]


@dataclass(frozen=True)
class Ref:
    """Stands for the value of the task ``key`` (an earlier task of the same run)."""

    key: str


@dataclass(frozen=True, kw_only=True)
class Task:
    """One independent unit of work: ``fn(*args, **kwargs)``.

    :param key: unique within a run and stable between runs (a session name), used in logs and manifests.
    :param args: positional arguments; a :class:`Ref` stands for an earlier task's value.
    :param kwargs: keyword arguments (:class:`Ref` allowed too).
    """

    key: str
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()
    kwargs: Mapping[str, Any] = field(default_factory=dict)

    @property
    def refs(self) -> tuple[str, ...]:
        """The keys of the tasks this one needs, in argument order."""
        return tuple(v.key for v in (*self.args, *self.kwargs.values()) if isinstance(v, Ref))


@dataclass(frozen=True, kw_only=True)
class TaskOutcome:
    """How one task ended and where.

    :param ok: the call returned (``value``); else ``error`` is one line and ``traceback`` the details.
    :param skipped: not run because a task it needs failed (``error`` names it).
    :param wall_s: the call's wall time on its worker, s (0 when skipped before starting).
    :param worker: the Dask worker address, or "in-process"; ``host`` / ``pid`` of that process.
    """

    key: str
    ok: bool
    value: Any = None
    error: str | None = None
    traceback: str | None = None
    skipped: bool = False
    wall_s: float = 0.0
    worker: str = "in-process"
    host: str = ""
    pid: int = 0

    def timing(self) -> dict[str, Any]:
        """What a manifest keeps of this outcome (no value): wall time, place, error."""
        out: dict[str, Any] = {
            "wall_s": round(self.wall_s, 3),
            "worker": self.worker,
            "host": self.host,
            "pid": self.pid,
        }
        if not self.ok:
            out["error"] = self.error
        return out


def on_worker() -> bool:
    """True inside a task running on a Dask worker (False in this process, ``--workers 1``).

    Tasks use it to keep native libraries to one thread per task on a worker: the cluster already
    runs one task per core, and thread pools of several processes on the same cores only spin.
    """
    return _worker_address() != "in-process"


def _worker_address() -> str:
    """This Dask worker's address, or "in-process" (Dask is not even imported then)."""
    if "distributed" not in sys.modules:
        return "in-process"
    from distributed import get_worker

    try:
        return str(get_worker().address)
    except ValueError:  # distributed is loaded, but this is not a worker
        return "in-process"


def call_task(
    key: str, fn: Callable[..., Any], args: tuple[Any, ...], kwargs: Mapping[str, Any]
) -> TaskOutcome:
    """Run one task: resolve its :class:`Ref` arguments (outcomes of the tasks it needs), call, time it."""
    place = {"worker": _worker_address(), "host": socket.gethostname(), "pid": os.getpid()}
    values: list[Any] = []
    for v in (*args, *kwargs.values()):
        if isinstance(v, TaskOutcome) and not v.ok:
            return TaskOutcome(
                key=key, ok=False, skipped=True, error=f"not run: {v.key} failed ({v.error})", **place
            )
        values.append(v.value if isinstance(v, TaskOutcome) else v)
    pos, kw = values[: len(args)], dict(zip(kwargs, values[len(args) :], strict=True))
    t0 = time.perf_counter()
    try:
        value = fn(*pos, **kw)
    except Exception as exc:  # noqa: BLE001 - a failing task is data: reported, the others go on
        if _while_interrupted(exc):  # an error raised while a Ctrl-C unwound the task: the Ctrl-C is what happened
            raise KeyboardInterrupt from exc
        return TaskOutcome(key=key, ok=False, error=f"{type(exc).__name__}: {exc}".splitlines()[0],
                           traceback=traceback.format_exc(), wall_s=time.perf_counter() - t0, **place)  # fmt: skip
    return TaskOutcome(key=key, ok=True, value=value, wall_s=time.perf_counter() - t0, **place)


def _while_interrupted(exc: BaseException) -> bool:
    """True when ``exc`` was raised while handling a KeyboardInterrupt (one is in its context chain)."""
    seen: set[int] = set()
    cause: BaseException | None = exc
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            return True
        seen.add(id(cause))
        cause = cause.__context__
    return False
