"""``surgemod evaluate`` on a real Dask cluster: a ``dask scheduler`` and two ``dask worker`` processes.

The cluster is started from the venv's ``dask`` command on 127.0.0.1 with free ports (the scheduler
writes its address to a file); the dataset and its serial evaluation are the session's shared
fixtures (tests/surgemod/conftest.py). The tables must be byte-identical to the serial run's, also
when a worker is SIGKILLed while it scores a session (the scheduler retries the task on the other).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.subprocess]

DASK = str(Path(sys.executable).with_name("dask"))


@pytest.fixture
def cluster(tmp_path):
    """A scheduler and two single-threaded workers (no nanny: a killed worker stays dead), as processes."""
    from distributed import Client

    sched_file = tmp_path / "scheduler.json"
    logs = (tmp_path / "dask.log").open("w")
    common = {
        "stdout": logs,
        "stderr": subprocess.STDOUT,
        "env": {**os.environ, "MUJOCO_GL": "egl", "DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False"},
    }
    procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(sched_file)], **common)]  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not sched_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        for _ in range(2):
            procs.append(subprocess.Popen([DASK, "worker", address, "--nthreads", "1", "--no-nanny",
                                           "--host", "127.0.0.1", "--no-dashboard"], **common))  # fmt: skip
        client = Client(address, timeout="60s")
        client.wait_for_workers(2, timeout=120)
        yield address, client
        client.close()
    finally:  # test processes: no graceful shutdown needed (a slow one only lengthens the test)
        for p in procs:
            p.kill()
            p.wait()
        logs.close()


def _evaluate(dataset: Path, out: Path, address: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "surgemod.cli", "evaluate", str(dataset), "--out", str(out), "--no-plots",
           "--quiet", "--no-progress", "--scheduler", address]  # fmt: skip
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _tables(out: Path) -> tuple[bytes, bytes]:
    return (out / "tables.json").read_bytes(), (out / "tables.md").read_bytes()


def test_evaluate_on_a_scheduler_matches_the_serial_run(
    phantom_dataset, evaluation, cluster, tmp_path
) -> None:
    address, _client = cluster
    proc = _evaluate(phantom_dataset, tmp_path / "report", address)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert _tables(tmp_path / "report") == _tables(evaluation.out_dir)
    assert sorted(p.name for p in (tmp_path / "report" / "series").iterdir()) == sorted(
        p.name for p in (evaluation.out_dir / "series").iterdir()
    )
    run = json.loads((tmp_path / "report" / "run.json").read_text())["execution"]
    assert run["mode"] == "scheduler" and run["scheduler"] == address and run["workers"] == 2
    assert {t["worker"] for t in run["tasks"].values()} <= set(_client.scheduler_info()["workers"])
    assert set(run["tasks"]) == {
        "modes:phantom",
        *(s.clip_id for s in evaluation.scores),
        "phantom_control_static",
    }


def test_a_worker_killed_mid_run_changes_nothing(phantom_dataset, evaluation, cluster, tmp_path) -> None:
    address, client = cluster
    pids = client.run(os.getpid)  # worker address → pid
    proc = _evaluate(phantom_dataset, tmp_path / "report", address)
    victim, killed = None, []
    deadline = time.monotonic() + 300
    while victim is None and proc.poll() is None and time.monotonic() < deadline:
        busy = {w: keys for w, keys in client.processing().items()
                if any(not str(k).startswith("modes:") for k in keys)}  # fmt: skip
        if busy:  # a worker is scoring a session: kill it in the middle
            victim = sorted(busy)[0]
            os.kill(pids[victim], signal.SIGKILL)
            killed = [str(k).rsplit("-", 1)[0] for k in busy[victim]]  # Dask key = "<session>-<token>"
        else:
            time.sleep(0.05)
    out, err = proc.communicate(timeout=600)
    assert victim is not None, "no worker was seen scoring a session"
    assert proc.returncode == 0, err
    assert _tables(tmp_path / "report") == _tables(evaluation.out_dir)
    run = json.loads((tmp_path / "report" / "run.json").read_text())["execution"]
    assert killed and all(run["tasks"][k]["worker"] not in ("", victim) for k in killed)  # retried elsewhere
    assert not [p for p in (tmp_path / "report").rglob(".tmp-*")]
