"""Errors of the execution layer: one base, subclasses that name the option or file and the fix."""

from __future__ import annotations

from pathlib import Path

__all__ = ["ClusterConfigError", "ExecutionError", "SchedulerUnreachableError"]


class ExecutionError(Exception):
    """Base of every execution-layer error (a user error: the CLIs print it on one line, exit 2)."""


class ClusterConfigError(ExecutionError, ValueError):
    """A bad ``--workers`` / ``--scheduler`` / ``--cluster`` option or cluster TOML entry."""

    def __init__(self, where: str | Path, message: str) -> None:
        self.where = str(where)
        super().__init__(f"{where}: {message}")


class SchedulerUnreachableError(ExecutionError, ConnectionError):
    """No Dask scheduler answered at the address, or it has no worker."""

    def __init__(self, address: str, detail: str) -> None:
        self.address = address
        super().__init__(f"--scheduler {address}: {detail}")
