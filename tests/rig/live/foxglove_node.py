"""A real Foxglove WebSocket client in Node for the live tests, and the npm packages it needs.

The npm packages (``@foxglove/ws-protocol``'s ``FoxgloveClient``, ``@foxglove/rosmsg``,
``@foxglove/rosmsg2-serialization`` and ``ws``) are installed once with npm into a cache folder
keyed by their versions (``$SURGEBENCH_NPM_CACHE`` or ``~/.cache/surgebench-npm``), so a second run
needs no network.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

NPM_PACKAGES = (
    "@foxglove/ws-protocol@0.8.0",
    "@foxglove/rosmsg@5.0.5",
    "@foxglove/rosmsg2-serialization@3.1.0",
    "ws@8.23.3",
)
CLIENT_JS = Path(__file__).with_name("foxglove_client.js")


def npm_modules() -> Path:
    """``node_modules`` holding :data:`NPM_PACKAGES`, installed with npm when missing."""
    root = Path(os.environ.get("SURGEBENCH_NPM_CACHE", Path.home() / ".cache" / "surgebench-npm"))
    key = hashlib.sha1(" ".join(NPM_PACKAGES).encode()).hexdigest()[:12]
    folder = root / key
    modules = folder / "node_modules"
    done = folder / ".installed"
    if done.exists():
        return modules
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # two test processes must not install into one folder at once
        if not done.exists():
            npm = shutil.which("npm")
            if npm is None:
                raise RuntimeError("npm is not on PATH: the live tests need Node 20 and npm")
            (folder / "package.json").write_text(
                json.dumps({"name": "surgebench-live-tests", "private": True})
            )
            subprocess.run([npm, "install", "--no-audit", "--no-fund", "--no-save", *NPM_PACKAGES],
                           cwd=folder, check=True, capture_output=True, timeout=600)  # fmt: skip
            done.write_text(" ".join(NPM_PACKAGES))
    return modules


@dataclass
class NodeClient:
    """One running ``foxglove_client.js``; :meth:`result` waits for the server to close."""

    proc: subprocess.Popen[str]
    out: Path

    def result(self, timeout_s: float = 60.0) -> dict[str, Any]:
        _, err = self.proc.communicate(timeout=timeout_s)
        if self.proc.returncode != 0 or not self.out.exists():
            raise AssertionError(f"node client failed (exit {self.proc.returncode}): {err}")
        return json.loads(self.out.read_text())


def start_client(url: str, out: Path, *, stall_after: int = -1, stall_ms: int = 0) -> NodeClient:
    """Connect a Foxglove client to ``url``; it subscribes to everything and decodes every message."""
    env = {**os.environ, "NODE_PATH": str(npm_modules())}
    cmd = [
        "node",
        str(CLIENT_JS),
        url,
        str(out),
        "--stall-after",
        str(stall_after),
        "--stall-ms",
        str(stall_ms),
    ]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    return NodeClient(proc, out)


class StderrWatch:
    """Read a process's stderr on a thread (so it never blocks) and find the live URL in it."""

    def __init__(self, proc: subprocess.Popen[str]):
        self.lines: list[str] = []
        self._url: str | None = None
        self._found = threading.Event()
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            self.lines.append(line)
            if line.startswith("live: ws://") and self._url is None:
                self._url = line.split()[1]
                self._found.set()
        self._found.set()

    def url(self, timeout_s: float = 60.0) -> str:
        """The ``ws://`` URL the command printed (AssertionError with its stderr if it did not)."""
        self._found.wait(timeout_s)
        if self._url is None:
            raise AssertionError("no live URL printed:\n" + "".join(self.lines))
        return self._url

    def text(self) -> str:
        self._thread.join(30)
        return "".join(self.lines)
