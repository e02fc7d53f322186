"""Run independent tasks in this process, on a local Dask cluster, an existing scheduler or Slurm.

The one execution layer of ``rig dataset`` and ``surgemod evaluate``: each session (or clip) is a
:class:`Task`; :func:`open_engine` turns the ``--workers`` / ``--scheduler`` / ``--cluster`` options
(:class:`ExecutionConfig`) into an :class:`Engine`, and :meth:`Engine.run` returns one
:class:`TaskOutcome` per task, in the tasks' order whatever order they finished in. A task that
raises is an outcome with its error (the others go on); a task whose worker dies is retried on
another by the Dask scheduler. The package knows nothing of the bench or the estimator (an
import-linter contract says so), and imports Dask only when a cluster is asked for.

>>> from rig.execution import ExecutionConfig, Task, open_engine
>>> with open_engine(ExecutionConfig(workers=1, progress=False)) as engine:
...     [o.value for o in engine.run([Task(key="a", fn=abs, args=(-2,)), Task(key="b", fn=abs, args=(3,))])]
[2, 3]
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "ClusterConfigError",
    "Engine",
    "ExecutionConfig",
    "ExecutionError",
    "Ref",
    "Task",
    "TaskOutcome",
    "add_execution_arguments",
    "execution_config",
    "on_worker",
    "open_engine",
]

_WHERE = {
    "ClusterConfigError": "rig.execution.errors",
    "ExecutionError": "rig.execution.errors",
    "ExecutionConfig": "rig.execution.config",
    "add_execution_arguments": "rig.execution.config",
    "execution_config": "rig.execution.config",
    "Engine": "rig.execution.engine",
    "Ref": "rig.execution.tasks",
    "Task": "rig.execution.tasks",
    "TaskOutcome": "rig.execution.tasks",
    "open_engine": "rig.execution.engine",
    "on_worker": "rig.execution.tasks",
}


def __getattr__(name: str) -> Any:
    """Import a public name on first use (PEP 562): importing the package stays cheap."""
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'rig.execution' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
