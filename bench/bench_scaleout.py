"""Benchmark: dataset generation and evaluation on 1 and 2 workers, side by side in one run (not in CI).

Records the dataset with ``--workers 1`` (in this process, today's path) and ``--workers 2`` (a
local Dask cluster of two processes), checks that the two manifests' result parts and every
session's content hash are equal, then evaluates it both ways and checks the tables are identical.
Prints wall times, the speed-up (goal >= 1.8x on 2 idle cores) and the cores each run kept busy (the
in-process run's OpenCV and OpenBLAS threads set the ceiling: cores / cores busy), and the engine's per-task cost:
scheduling no-op tasks on the 2-worker cluster against calling them in this process.

Run:  .venv/bin/python bench/bench_scaleout.py --size paper --out scaleout     (≈ 12 + 6 min × 1.5)
      .venv/bin/python bench/bench_scaleout.py --size small --out scaleout     (a few minutes)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def busy_cpu_s() -> float:
    """CPU seconds this machine has spent busy since boot, all cores, all processes (/proc/stat; steal not
    counted): its change over a run, over the run's wall time, is how many cores the run kept busy."""
    fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    user, nice, system, _idle, _iowait, irq, softirq = fields[:7]
    return (user + nice + system + irq + softirq) / os.sysconf("SC_CLK_TCK")


def timed(fn, *args, **kwargs) -> tuple[float, float]:  # noqa: ANN001 - any callable
    """(wall s, cores kept busy on average) of ``fn(*args, **kwargs)``."""
    c0, t0 = busy_cpu_s(), time.perf_counter()
    fn(*args, **kwargs)
    wall = time.perf_counter() - t0
    return wall, (busy_cpu_s() - c0) / wall


def noop(i: int) -> int:
    """The task of the overhead measurement."""
    return i


def overhead(n: int, workers: int) -> tuple[float, float, float]:
    """(cluster start s, per-task s on the cluster, per-task s in this process) for ``n`` no-op tasks."""
    from rig.execution import ExecutionConfig, Task, open_engine

    tasks = [Task(key=f"noop{i}", fn=noop, args=(i,)) for i in range(n)]
    with open_engine(ExecutionConfig(workers=1, progress=False)) as here:
        t0 = time.perf_counter()
        here.run(tasks)
        local = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    with open_engine(ExecutionConfig(workers=workers, progress=False)) as engine:
        start = time.perf_counter() - t0
        engine.run(tasks[:20])  # warm: the workers import the task's module once
        t0 = time.perf_counter()
        engine.run([Task(key=f"again{i}", fn=noop, args=(i,)) for i in range(n)])
        per = (time.perf_counter() - t0) / n
    return start, per, local


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", choices=["small", "paper"], default="paper", help="dataset size (default paper)")
    p.add_argument("--out", type=Path, default=Path("scaleout_bench"), help="working directory (replaced)")
    p.add_argument("--workers", type=int, default=2, help="the parallel run's worker count (default 2)")
    p.add_argument("--noop-tasks", type=int, default=500, help="no-op tasks for the overhead figure")
    p.add_argument("--skip-generation", action="store_true", help="evaluate the dataset already in OUT/w1")
    p.add_argument(
        "--only", action="append", metavar="GLOB", help="only the plan's sessions matching (repeatable)"
    )
    p.add_argument("--image-size", metavar="WxH", help="rendered frame size (default 320x240)")
    p.add_argument("--overhead-only", action="store_true", help="only the engine's per-task overhead")
    a = p.parse_args(argv)

    import fnmatch

    from rig.dataset import DatasetConfig, dataset_plan, generate_dataset, result_view
    from rig.execution import ExecutionConfig
    from surgemod.evaluation import EvaluateConfig, evaluate_dataset

    if a.overhead_only:
        start, per, local = overhead(a.noop_tasks, a.workers)
        print(f"engine: {a.workers}-worker cluster starts in {start:.2f} s; a no-op task costs {per * 1e3:.2f} ms "
              f"on it vs {local * 1e6:.1f} µs in this process ({a.noop_tasks} tasks; load {os.getloadavg()[0]:.1f})")  # fmt: skip
        return 0
    kw = {}
    if a.image_size:
        w, h = (int(v) for v in a.image_size.split("x"))
        kw["image_hw"] = (h, w)
    cfg = DatasetConfig(size=a.size, **kw)
    plan = dataset_plan(cfg.size, seed=cfg.seed, natural_s=cfg.natural_s, environments=cfg.environments)
    if a.only:
        plan = [s for s in plan if any(fnmatch.fnmatch(s.name, g) for g in a.only)]
    say = lambda line: None  # noqa: E731 - quiet runs
    rows = []
    if not a.skip_generation:
        shutil.rmtree(a.out, ignore_errors=True)
        times, cores = {}, {}
        for w in (1, a.workers):
            exe = ExecutionConfig(workers=w, progress=False)
            times[w], cores[w] = timed(generate_dataset, a.out / f"w{w}", cfg, specs=plan, execution=exe, log=say)
        docs = [
            result_view(json.loads((a.out / f"w{w}" / "manifest.json").read_text())) for w in (1, a.workers)
        ]
        rows.append(("generation", times[1], times[a.workers], docs[0] == docs[1], cores[1], cores[a.workers]))
    times, cores, tables = {}, {}, {}
    for w in (1, a.workers):
        times[w], cores[w] = timed(evaluate_dataset, a.out / "w1", a.out / f"report_w{w}",
                                   config=EvaluateConfig(plots=False),
                                   execution=ExecutionConfig(workers=w, progress=False), log=say)  # fmt: skip
        tables[w] = (a.out / f"report_w{w}" / "tables.json").read_bytes()
    rows.append(("evaluation", times[1], times[a.workers], tables[1] == tables[a.workers], cores[1], cores[a.workers]))
    start, per, local = overhead(a.noop_tasks, a.workers)

    print(
        f"\n{a.size} dataset ({len(plan)} sessions), {os.cpu_count()} CPUs (load average {os.getloadavg()[0]:.1f} at the end)"
    )
    print(f"{'step':<12}{'1 worker s':>12}{f'{a.workers} workers s':>14}{'speed-up':>10}  identical"
          f"{'cores busy, 1 worker':>22}{f'{a.workers} workers':>11}{'ceiling':>9}")  # fmt: skip
    for name, t1, tn, same, c1, cn in rows:
        # the in-process run's native thread pools (OpenCV, OpenBLAS, llvmpipe) already keep c1 cores busy:
        # os.cpu_count() / c1 is the most any number of single-threaded workers can gain on this machine
        print(f"{name:<12}{t1:>12.1f}{tn:>14.1f}{t1 / tn:>9.2f}x  {'yes' if same else 'NO':<9}"
              f"{c1:>22.2f}{cn:>11.2f}{(os.cpu_count() or 1) / c1:>8.2f}x")  # fmt: skip
    print(f"engine: {a.workers}-worker cluster starts in {start:.2f} s; a no-op task costs {per * 1e3:.2f} ms on it "
          f"vs {local * 1e6:.1f} µs in this process ({a.noop_tasks} tasks)")  # fmt: skip
    goal = all(r[1] / r[2] >= 1.8 for r in rows)
    print(f"goal >= 1.8x on 2 cores: {'met' if goal else 'NOT met'}")
    return 0 if all(r[3] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
