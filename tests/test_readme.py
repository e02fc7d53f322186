"""The README's commands work as written: ``sh`` blocks run in an empty folder, ``text`` blocks parse.

A README example that breaks is a new user's first error, so every command in it is exercised:
the ``sh`` blocks are run in order in one fresh temporary folder (later blocks use what earlier
ones wrote, as a reader following along would), with the project's ``rig`` and ``surgemod`` on
PATH. The ``text`` block lists commands that need hardware or take minutes; each of its lines is
parsed by the real ``rig`` / ``surgemod`` argument parser, so a renamed option fails here. The two
``make`` commands are checked with ``make -n`` (CI itself runs ``make test``).
"""

from __future__ import annotations

import csv
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)


def blocks(lang: str) -> list[str]:
    """The README's fenced code blocks of one info string, in order."""
    return [body for tag, body in FENCE.findall(README.read_text(encoding="utf-8")) if tag == lang]


def commands(block: str) -> list[str]:
    """The command lines of a block, without comments."""
    return [line.split("#", 1)[0].strip() for line in block.splitlines() if line.split("#", 1)[0].strip()]


def make_block() -> str:
    (block,) = [b for b in blocks("sh") if commands(b) and all(c.startswith("make ") for c in commands(b))]
    return block


def test_readme_starts_with_the_two_commands():
    first = FENCE.search(README.read_text(encoding="utf-8"))
    assert first is not None and commands(first.group(2)) == ["make demo", "make test"]
    assert first.group(2) == make_block()


def test_make_targets_exist():
    for cmd in commands(make_block()):
        proc = subprocess.run([*shlex.split(cmd), "-n"], cwd=ROOT, capture_output=True, text=True)
        assert proc.returncode == 0, f"{cmd} -n: {proc.stderr}"


def test_reference_commands_parse_with_the_real_command_lines(tmp_path, monkeypatch):
    from rig.cli.main import build_parser as rig_parser
    from surgemod.cli import build_parser as surgemod_parser

    monkeypatch.chdir(tmp_path)  # --out types create folders: keep them here
    lines = [c for b in blocks("text") for c in commands(b)]
    assert len(lines) >= 10
    parsers = {"rig": rig_parser(), "surgemod": surgemod_parser()}
    for line in lines:
        prog, *argv = shlex.split(line)
        assert prog in parsers, line
        args = parsers[prog].parse_args(argv)
        assert getattr(args, "func", None) or getattr(args, "_run", None), line


@pytest.mark.slow
@pytest.mark.subprocess
def test_runnable_blocks_run_as_written_in_an_empty_folder(tmp_path):
    runnable = [b for b in blocks("sh") if b != make_block()]
    assert len(runnable) >= 2
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    env.setdefault("MUJOCO_GL", "egl")
    assert not any(tmp_path.iterdir())
    for block in runnable:
        proc = subprocess.run(
            ["bash", "-e", "-o", "pipefail", "-c", block],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
        )
        assert proc.returncode == 0, f"README block failed:\n{block}\n--- stderr:\n{proc.stderr[-3000:]}"
    # what the walkthrough says it leaves behind
    with open(tmp_path / "results" / "forces.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    # the simulated camera records depth, so the README's modes are RGB-D and the CSV has n and norm3 too
    assert list(rows[0]) == ["t_ns", "t_s", "u", "v", "norm", "reliable_fraction", "n", "norm3"]
    assert len(rows) > 100 and all(float(r["norm"]) >= 0 for r in rows)
    assert all(float(r["norm3"]) >= float(r["norm"]) for r in rows)
    assert (tmp_path / "results" / "forces.json").is_file() and (tmp_path / "results" / "forces.png").stat().st_size > 1000
    assert list((tmp_path / "sessions").glob("force_scale_*.mcap"))
