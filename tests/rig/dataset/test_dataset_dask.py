"""``rig dataset`` on the execution layer: sweeps, Ctrl-C, ``--resume``, the same files for any worker count."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rig.dataset import dataset_plan, result_view
from rig.dataset.sweep import apply_sweeps, parse_sweep
from rig.errors import UserError

RIG = [sys.executable, "-m", "rig.cli"]
#: two short sessions of the small plan (the 2 s natural-motion baselines of both environments) at 128×96
PART = ["dataset", "--sim", "--size", "small", "--image-size", "128x96", "--natural-s", "2", "--only", "*_natural",
        "--no-progress"]  # fmt: skip


def test_sweeps_record_the_product_under_derived_environments() -> None:
    from rig.dataset import ENVIRONMENTS

    plan = dataset_plan("small")
    sweeps = [parse_sweep("young_pa=2e5,4e5,8e5"), parse_sweep("texture_seed=0,1")]
    specs, envs = apply_sweeps(plan, ENVIRONMENTS, sweeps)
    assert len(specs) == 6 * len(plan) and len(envs) == 6 * 2 and len({s.name for s in specs}) == len(specs)
    env = envs["exvivo__young_pa-8e5__texture_seed-1"]
    assert (
        env.phantom == {"young_pa": 8e5, "texture_style": "exvivo", "texture_seed": 1}
        and env.base == "exvivo"
    )
    first = [s for s in specs if s.environment == "phantom__young_pa-2e5__texture_seed-0"]
    assert [s.name for s in first][0] == "phantom__young_pa-2e5__texture_seed-0_natural"
    assert [s.seed for s in first] == [
        s.seed for s in plan if s.environment == "phantom"
    ]  # same noise per combination
    with pytest.raises(UserError, match="--sweep young: not a phantom parameter"):
        parse_sweep("young=1,2")
    with pytest.raises(UserError, match="expected KEY=V1,V2"):
        parse_sweep("young_pa")
    with pytest.raises(UserError, match="poisson"):
        apply_sweeps(plan, ENVIRONMENTS, [parse_sweep("poisson=0.6")])


@pytest.mark.subprocess
def test_cli_dry_run_lists_the_sweep_and_bad_sweeps_are_one_line(tmp_path) -> None:
    run = subprocess.run([*RIG, "dataset", "--sim", "--out", str(tmp_path / "d"), "--dry-run",
                          "--sweep", "young_pa=2e5,4e5", "--sweep", "texture_seed=0,1"],
                         capture_output=True, text=True)  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert len(run.stdout.splitlines()) == 4 * len(dataset_plan("small"))
    assert "phantom__young_pa-4e5__texture_seed-1_control_pumping" in run.stdout
    bad = subprocess.run([*RIG, "dataset", "--sim", "--out", str(tmp_path / "d"), "--sweep", "nope=1"],
                         capture_output=True, text=True)  # fmt: skip
    assert (
        bad.returncode == 2 and bad.stderr.count("\n") == 1 and bad.stderr.startswith("error: --sweep nope")
    )


def _completed(manifest: Path) -> list[str]:
    try:
        doc = json.loads(manifest.read_text())
    except (OSError, json.JSONDecodeError):
        return []
    return [s["name"] for s in doc["sessions"] if s["status"] == "completed"]


@pytest.mark.slow
@pytest.mark.subprocess
def test_interrupted_dataset_resumes_with_only_the_missing_sessions(tmp_path) -> None:
    """Serial reference; a run stopped by Ctrl-C after its first session; --resume on 2 workers records the rest."""
    ref, part = tmp_path / "serial", tmp_path / "parallel"
    done = subprocess.run([*RIG, *PART, "--out", str(ref), "--workers", "1"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    proc = subprocess.Popen(
        [*RIG, *PART, "--out", str(part), "--workers", "1"], stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 300
    while not _completed(part / "manifest.json") and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    os.kill(proc.pid, signal.SIGINT)  # Ctrl-C
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    first = _completed(part / "manifest.json")
    doc = json.loads((part / "manifest.json").read_text())
    missing = [s["name"] for s in result_view(json.loads((ref / "manifest.json").read_text()))["sessions"]
               if s["name"] not in first]  # fmt: skip
    assert first and missing and not doc["complete"]
    assert not list(part.rglob(".tmp-*"))  # only complete files are left
    on_disk = sorted(p.stem for p in part.rglob("*.mcap"))
    assert set(first) <= set(on_disk)
    kept = {n: os.stat(next(part.rglob(f"{n}.mcap"))) for n in first}

    again = subprocess.run(
        [*RIG, *PART, "--out", str(part), "--workers", "2", "--resume"], capture_output=True, text=True
    )
    assert again.returncode == 0, again.stderr
    doc = json.loads((part / "manifest.json").read_text())
    assert (
        doc["complete"]
        and doc["execution"]["recorded"] == missing
        and doc["execution"]["kept"] == sorted(first)
    )
    for name, st in kept.items():  # not recorded twice: the same file, untouched
        now = os.stat(next(part.rglob(f"{name}.mcap")))
        assert (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns)
    # the same answer as the serial run: every session's content, the manifest's result part
    assert result_view(doc) == result_view(json.loads((ref / "manifest.json").read_text()))
    for env in ("phantom", "exvivo"):
        for f in ("calibration.json", "organ_mask.png"):
            assert (part / env / f).read_bytes() == (ref / env / f).read_bytes()


@pytest.mark.slow
def test_an_fsspec_url_gets_the_same_session_as_a_folder(tmp_path) -> None:
    """memory:// (no local path: the worker records locally, then uploads under a temporary name) vs a folder."""
    import fsspec

    from rig.dataset import DatasetConfig, SessionSpec, generate_dataset
    from rig.dataset.digest import content_sha256

    spec = SessionSpec(name="phantom_control_static", environment="phantom", role="control", protocol="natural_motion",
                       experiment="control", variant="static", overrides=("pumping.enabled=false", "protocol.lead_in_s=1"),
                       seed=5)  # fmt: skip
    cfg = DatasetConfig(image_hw=(96, 128), environments=("phantom",))
    url = "memory://surgebench-test-dataset"
    remote = generate_dataset(url, cfg, specs=[spec], log=lambda line: None)
    local = generate_dataset(tmp_path, cfg, specs=[spec], log=lambda line: None)
    assert remote.ok and local.ok and remote.root == url
    fs = fsspec.filesystem("memory")
    copy = tmp_path / "from_memory.mcap"
    copy.write_bytes(fs.cat_file("/surgebench-test-dataset/phantom/phantom_control_static.mcap"))
    assert content_sha256(copy) == content_sha256(tmp_path / "phantom" / "phantom_control_static.mcap")
    assert remote.sessions[0]["content_sha256"] == local.sessions[0]["content_sha256"]
    assert not [p for p in fs.find("/surgebench-test-dataset") if "/.tmp-" in p]
    assert json.loads(fs.cat_file("/surgebench-test-dataset/manifest.json"))["complete"]
    fs.rm("/surgebench-test-dataset", recursive=True)
