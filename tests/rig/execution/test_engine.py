"""The execution layer: task order, failures, references, local Dask workers, options, storage, Slurm TOML."""

from __future__ import annotations

import os

import pytest

from rig.execution import ExecutionConfig, Ref, Task, open_engine
from rig.execution.config import load_slurm_settings
from rig.execution.errors import ClusterConfigError, ExecutionError
from rig.execution.storage import Storage


def square(x: int) -> int:
    """A task: x², except 3 fails (a session that raises)."""
    if x == 3:
        raise ValueError("three is bad")
    return x * x


def pid_of(_x: int) -> int:
    return os.getpid()


def plus(a: int, b: int) -> int:
    return a + b


def _tasks() -> list[Task]:
    return [Task(key=f"s{i}", fn=square, args=(i,)) for i in range(6)] + [
        Task(key="sum", fn=plus, args=(Ref("s1"), Ref("s2"))),
        Task(key="after_bad", fn=plus, args=(Ref("s3"),), kwargs={"b": 1}),
    ]


def _check(outcomes: list) -> None:
    assert [o.key for o in outcomes] == [f"s{i}" for i in range(6)] + ["sum", "after_bad"]  # the tasks' order
    assert [o.value for o in outcomes[:6]] == [0, 1, 4, None, 16, 25] and outcomes[6].value == 5
    bad, after = outcomes[3], outcomes[7]
    assert not bad.ok and bad.error == "ValueError: three is bad" and "square" in bad.traceback
    assert not after.ok and after.skipped and "s3 failed" in after.error
    assert all(
        o.ok for i, o in enumerate(outcomes) if i not in (3, 7)
    )  # one failure does not stop the others


def test_in_process_runs_in_order_and_reports_failures() -> None:
    seen: list[str] = []
    with open_engine(ExecutionConfig(workers=1, progress=False)) as engine:
        assert engine.client is None and engine.describe()["mode"] == "in-process"
        out = engine.run(_tasks(), on_done=lambda o: seen.append(o.key))
        assert {o.pid for o in engine.run([Task(key="p", fn=pid_of, args=(0,))])} == {os.getpid()}
    _check(out)
    assert seen == [o.key for o in out] and all(o.worker == "in-process" for o in out)


def cleanup_fails_after_ctrl_c(_x: int) -> int:
    """A task whose clean-up raises while a Ctrl-C unwinds it (as joining an unstarted thread did)."""
    try:
        raise KeyboardInterrupt
    finally:
        raise RuntimeError("cannot join thread before it is started")


def test_an_error_raised_while_a_ctrl_c_unwinds_a_task_is_the_ctrl_c() -> None:
    with open_engine(ExecutionConfig(workers=1, progress=False)) as engine, pytest.raises(KeyboardInterrupt):
        engine.run([Task(key="t", fn=cleanup_fails_after_ctrl_c, args=(0,))])
    with open_engine(ExecutionConfig(workers=1, progress=False)) as engine:  # a plain error is still data
        assert engine.run([Task(key="bad", fn=square, args=(3,))])[0].error == "ValueError: three is bad"


@pytest.mark.slow
@pytest.mark.subprocess
def test_local_cluster_gives_the_same_outcomes_from_other_processes() -> None:
    with open_engine(ExecutionConfig(workers=2, progress=False)) as engine:
        info = engine.describe()
        assert info["mode"] == "local" and info["workers"] == 2 and info["scheduler"].startswith("tcp://")
        assert "distributed" in info["versions"]
        out = engine.run(_tasks())
        pids = {o.value for o in engine.run([Task(key=f"p{i}", fn=pid_of, args=(i,)) for i in range(8)])}
    _check(out)
    assert os.getpid() not in pids and all(o.worker.startswith("tcp://") for o in out)


def test_task_keys_and_references_are_checked() -> None:
    with open_engine(ExecutionConfig(workers=1, progress=False)) as engine:
        with pytest.raises(ValueError, match="unique"):
            engine.run([Task(key="a", fn=abs, args=(1,)), Task(key="a", fn=abs, args=(2,))])
        with pytest.raises(ValueError, match="b: needs \\['later'\\]"):
            engine.run([Task(key="b", fn=abs, args=(Ref("later"),)), Task(key="later", fn=abs, args=(1,))])


def test_options_name_the_conflict() -> None:
    with pytest.raises(ClusterConfigError, match="--workers: expected an integer >= 1"):
        ExecutionConfig(workers=0)
    with pytest.raises(ClusterConfigError, match="either --scheduler or --cluster"):
        ExecutionConfig(scheduler="tcp://x:1", cluster="slurm")
    with pytest.raises(ClusterConfigError, match="--cluster-config"):
        ExecutionConfig(cluster="slurm")
    with pytest.raises(ClusterConfigError, match="the cluster decides"):
        ExecutionConfig(workers=2, scheduler="tcp://x:1")
    assert ExecutionConfig(workers=1).in_process and not ExecutionConfig(scheduler="tcp://x:1").in_process
    assert issubclass(ClusterConfigError, ExecutionError)


def test_unreachable_scheduler_is_one_error(tmp_path) -> None:
    import socket

    with socket.socket() as s:  # a port with nobody listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ExecutionError, match=f"--scheduler tcp://127.0.0.1:{port}: no scheduler answered"):
        with open_engine(
            ExecutionConfig(scheduler=f"tcp://127.0.0.1:{port}", wait_workers_s=1.0, progress=False)
        ):
            pass


def readme_slurm_toml() -> str:
    """The cluster TOML the README shows (its only ``toml`` block)."""
    import re
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[3] / "README.md").read_text(encoding="utf-8")
    (block,) = re.findall(r"^```toml\n(.*?)^```", readme, re.S | re.M)
    return block


def test_slurm_settings_make_a_job_script(tmp_path) -> None:
    """The README's TOML: [slurm] is SLURMCluster's arguments, giving the job script dask-jobqueue would submit."""
    from dask_jobqueue import SLURMCluster

    text = readme_slurm_toml()
    path = tmp_path / "slurm.toml"
    path.write_text(text)
    s = load_slurm_settings(path)
    assert s.jobs == 4 and s.cluster_kwargs["cores"] == 16
    with SLURMCluster(**s.cluster_kwargs) as cluster:  # starts a scheduler here; submits nothing until scaled
        script = cluster.job_script()
    assert "#SBATCH -p cpu" in script and "#SBATCH -A mylab" in script and "#SBATCH -t 04:00:00" in script
    assert "source /shared/surgebench/.venv/bin/activate" in script and "--nworkers 16" in script
    assert """PRE_SPAWN_ENVIRON='{"OMP_NUM_THREADS": 1, "OPENBLAS_NUM_THREADS": 1}'""" in script
    path.write_text(text.replace("queue =", "queeue ="))
    with pytest.raises(ClusterConfigError, match=r"\[slurm\]: unknown key\(s\) \['queeue'\]"):
        load_slurm_settings(path)
    path.write_text(text.replace("jobs = 4", "jobs = 0"))
    with pytest.raises(ClusterConfigError, match=r"\[scale\] jobs: expected a job count, got 0"):
        load_slurm_settings(path)


@pytest.mark.parametrize("url", ["local", "memory://surgebench-test-storage"])
def test_storage_writes_whole_files_and_clears_temporaries(tmp_path, url) -> None:
    s = Storage.at(tmp_path / "root" if url == "local" else url)
    s.write_bytes("env/a.bin", b"abc")
    local = tmp_path / "x.bin"
    local.write_bytes(b"xyz")
    s.put_file(local, "env/b.bin")
    s.write_bytes("env/.tmp-dead-c.bin", b"half")  # what an interrupted writer leaves
    assert s.read_bytes("env/a.bin") == b"abc" and s.read_bytes("env/b.bin") == b"xyz"
    assert s.remove_temporaries(["env"]) == ["env/.tmp-dead-c.bin"] and not s.exists("env/.tmp-dead-c.bin")
    fetched = s.fetch(["env/a.bin"], tmp_path / "cache")
    assert (fetched / "env/a.bin").read_bytes() == b"abc"
    assert s.sha256("env/a.bin") == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    assert s.is_local == (url == "local")
