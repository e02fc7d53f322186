"""Soak: an hour of the real drivers on their protocol simulators, with a fault every few minutes.

Not part of CI (an hour of wall time; a 10-minute version does not fit the suite's budget either).
The bench process runs what a session day runs: the SRI driver on a pseudo-terminal, the Elfin
driver on loopback TCP and the Modbus regulator driver, each against its protocol simulator, the
session runner with its safety supervisor, force loop and pumping, and the MCAP recorder. The
simulators and the paced MuJoCo phantom run in a child process, so the resident memory measured
is the bench's alone. A protocol of 1 mm pokes (held in position) loops with the phantom
pumped at 2 Hz (0.05 bar, so a held poke stays under the 30 N trip on the coarse grid); every ``--fault-every-s`` one fault from the cycle below is injected into a
simulator: Elfin link drop, stalled reply, corrupt reply, Fail reply; SRI stall and corrupt frames;
regulator silence and a slow reply.

Prints, as it goes and at the end: resident memory over time (and its growth over the run's last
50 minutes), queue high-water marks (recorder queue, sampled at 20 Hz), every fault with its
outage (the longest silence on the faulted stream that began within it) and recovery time (from
the fault's end to the end of that silence; silences under 2.5 sample periods count as none), the
sessions that tripped or failed and the operator-style recovery after each, and per simulator
the messages it sent against the messages the file holds, with those lost outside the faults'
windows (fault start to recovery + 0.5 s) counted on their own.

    nice -n 10 python bench/bench_soak.py --minutes 60 --out soak_out
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import sys
import threading
import time
import tomllib
from pathlib import Path
from typing import Any

from soak_report import RECORDS, FaultRecord, SessionLog, load_records, report, save_records, say

# ---------------------------------------------------------------------------------------- the child

#: what each fault does to which simulator, and how long it lasts (s) once injected
FAULT_CYCLE = (
    "arm_link_drop",
    "ft_stall",
    "arm_stall",
    "regulator_no_reply",
    "arm_corrupt",
    "ft_corrupt",
    "arm_fail",
    "regulator_slow",
)


def _inject(bench: Any, kind: str) -> float:
    """Apply one fault in the simulator process; returns how long it lasts (s)."""
    from sim.devices.sri_faults import SriFaults

    arm, ft, reg = bench.arm_sim, bench.ft_sim, bench.regulator_sim
    if kind == "arm_link_drop":
        arm.drop_connections()
        return 0.0
    if kind == "arm_stall":
        arm.stall_next_reply(command="ReadActPos", delay_s=1.5)  # past the driver's 1 s reply timeout
        return 1.5
    if kind == "arm_corrupt":
        arm.replace_next_reply(b"ReadActPos,OK,1.0,\xff\xfe,garbage,;", command="ReadActPos")
        return 0.0
    if kind == "arm_fail":
        arm.replace_next_reply(b"ReadRobotState,Fail,20018,;", command="ReadRobotState")
        return 0.0
    if kind == "ft_stall":  # shorter than the driver's 1 s stall timeout: a gap, not a lost link
        ft.stall(0.5)
        return 0.5
    if kind == "ft_corrupt":
        ft.set_faults(SriFaults(bit_flip_p=0.2, garbage_p=0.2))
        time.sleep(1.0)
        ft.set_faults(SriFaults())
        return 1.0
    if kind == "regulator_no_reply":
        reg.inject("no_reply", count=2)
        return 0.0
    if kind == "regulator_slow":  # past the driver's 0.1 s reply timeout: it retries
        reg.inject("slow", delay_s=0.25, count=1)
        return 0.25
    raise ValueError(f"unknown fault {kind!r}")


def _serve(conn: Any) -> None:
    """The child: the protocol-level sim bench, driven over ``conn`` until told to stop."""
    from gc_pauses import GcPauses

    from rig.simbench import ProtocolSimBench, ProtocolSimBenchConfig
    from sim.phantom import PhantomConfig

    gc_pauses = GcPauses().install()

    # the coarsest phantom grid: the soak is about drivers and files, and a 2-core machine shared
    # with other jobs must keep the paced physics ahead of real time
    bench = ProtocolSimBench(ProtocolSimBenchConfig(phantom=PhantomConfig(cellcount=(4, 4, 1)))).start()
    bench.arm_sim.keep_request_log = False  # the soak counts replies by time, not by request objects
    conn.send({"ft_url": bench.ft_url, "arm_host": bench.arm_host, "arm_port": bench.arm_port,
               "regulator_url": bench.regulator_url})  # fmt: skip
    try:
        while True:
            cmd, *args = conn.recv()
            if cmd == "fault":
                t0 = time.monotonic_ns()
                duration = _inject(bench, args[0])
                conn.send((t0, duration))
            elif cmd == "ledger":
                ledger = bench.ft_sim.ledger()
                conn.send({
                    "ft_intact": sorted(ledger.intact), "ft_damaged": len(ledger.damaged),
                    "ft_unsent": len(ledger.unsent), "ft_next": bench.ft_sim.next_index,
                    "arm_replies": list(bench.arm_sim.reply_times.get("ReadActPos", ())),
                    "regulator_reads": list(bench.regulator_sim.read_times),
                    "regulator_writes": [w.t_ns for w in bench.regulator_sim.writes],
                    "gc": list(gc_pauses.pauses),
                })  # fmt: skip
            elif cmd == "next_index":
                conn.send(bench.ft_sim.next_index)
            elif cmd == "stop":
                break
    finally:
        bench.stop()
        conn.send("stopped")


# ---------------------------------------------------------------------------------------- the parent


def _rss_mb() -> float:
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return math.nan


def _cpu_jiffies() -> tuple[int, int]:
    """(stolen, total) CPU time since boot from /proc/stat: what the hypervisor took from this VM."""
    with open("/proc/stat", encoding="ascii") as f:
        v = [int(x) for x in f.readline().split()[1:9]]
    return v[7], sum(v)


BENCH_TOML = """
[bench]
name = "soak"
control_rate_hz = 100.0

[devices.ft]
type = "sri_m8128"
url = "{ft_url}"
baud = 921600
rate_hz = 100

[devices.arm]
type = "elfin"
host = "{arm_host}"
port = {arm_port}

[devices.regulator]
type = "modbus_regulator"
url = "{regulator_url}"
profile = "festo_pgva"
max_pressure_bar = 0.3

[limits]
max_force_n = 30.0
max_pressure_bar = 0.3
# the faults below silence a stream for up to 1.5 s by design; the soak asks whether the drivers
# recover, so the staleness trips sit above the longest fault (a real bench keeps 0.1 s)
stale_ft_s = 5.0
stale_arm_s = 5.0
stale_pressure_s = 5.0
watchdog_s = 5.0
"""

PROTOCOL_TOML = """
[protocol]
name = "soak"
experiment = "custom"
description = "1 mm pokes held in position, looped, with the phantom pumped at 2 Hz"
lead_in_s = 1.0
rest_s = 1.0
repetitions = {repetitions}

[pumping]
enabled = true
freq_hz = 2.0
amplitude_bar = 0.05

[defaults]
point_mm = [0.0, 0.0]
depth_mm = 1.0
lock_s = 2.0
hold = "position"

[[trials]]
point_mm = [0.0, 0.0]

[[trials]]
point_mm = [10.0, -10.0]
"""


def _recover(bench: Any) -> None:
    """After a trip or an error: what the operator does, reset the arm and lift it home at a crawl."""
    from drivers.elfin import ElfinArm

    spec = bench.devices["arm"]
    try:
        with ElfinArm(spec.config, name="recovery") as arm:
            if arm.latched or arm.read_state().error or arm.read_state().estop:
                arm.reset()
            arm.stop_motion()
            arm.wait_until_idle(5.0)
            arm.move_linear(tuple(bench.geometry.home_pose), speed_mm_s=10.0)
            arm.wait_until_idle(30.0)
        say("        recovery: arm reset and back home")
    except Exception as exc:  # noqa: BLE001 - reported; the next session tries again
        say(f"        recovery failed: {type(exc).__name__}: {exc}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="soak length (default 60)")
    ap.add_argument("--fault-every-s", type=float, default=150.0, help="one fault this often (default 150 s)")
    ap.add_argument(
        "--sample-s", type=float, default=30.0, help="resident memory sample period (default 30 s)"
    )
    ap.add_argument("--out", type=Path, default=Path("soak_out"), help="where the session files go")
    ap.add_argument("--report-from", type=Path, metavar="OUT",
                    help="print the report of the soak run into OUT again (its soak_records.json), run nothing")  # fmt: skip
    args = ap.parse_args(argv)
    if args.report_from is not None:
        report(**load_records(args.report_from / RECORDS, args))
        return 0
    args.out.mkdir(parents=True, exist_ok=True)

    from gc_pauses import GcPauses

    from rig.bench_config import parse_bench_config
    from rig.protocol import load_protocol
    from rig.protocol.runner import SessionRunner

    gc_pauses = GcPauses().install()

    ctx = mp.get_context("spawn")
    conn, child_conn = ctx.Pipe()
    child = ctx.Process(target=_serve, args=(child_conn,), name="soak-sims", daemon=True)
    child.start()
    addresses = conn.recv()
    bench = parse_bench_config(tomllib.loads(BENCH_TOML.format(**addresses)), source="<soak bench>")
    # one push cycle is ~10 s; the session is given far more than the soak needs and aborted at the end
    proto_path = args.out / "soak.toml"
    proto_path.write_text(PROTOCOL_TOML.format(repetitions=int(args.minutes * 60 / 8) + 10), encoding="utf-8")
    protocol = load_protocol(proto_path)

    t_start = time.monotonic_ns()
    deadline = t_start + round(args.minutes * 60e9)
    rss: list[tuple[float, float]] = [(0.0, _rss_mb())]
    stolen: list[tuple[float, float]] = []  # (t_min, % of CPU time stolen over the sample period before)
    queue_high = {"recorder": 0}
    faults: list[FaultRecord] = []
    sessions: list[SessionLog] = []
    pipe_lock = threading.Lock()
    done = threading.Event()
    current: dict[str, Any] = {}
    say(f"soak: {args.minutes:g} min, a fault every {args.fault_every_s:g} s, files in {args.out}")
    say(f"{'t_min':>6} {'rss_mb':>8}  note")

    def sampler() -> None:
        next_rss = time.monotonic() + args.sample_s
        last_cpu = _cpu_jiffies()
        while not done.wait(0.05):
            runner = current.get("runner")
            rec = getattr(runner, "rec", None)
            if rec is not None:
                queue_high["recorder"] = max(queue_high["recorder"], rec._queue.qsize())  # noqa: SLF001
            if time.monotonic() >= next_rss:
                next_rss += args.sample_s
                t_min = (time.monotonic_ns() - t_start) / 60e9
                rss.append((t_min, _rss_mb()))
                cpu = _cpu_jiffies()
                stolen.append((t_min, 100.0 * (cpu[0] - last_cpu[0]) / max(1, cpu[1] - last_cpu[1])))
                last_cpu = cpu
                if len(rss) % 10 == 0:
                    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
                    say(
                        f"{t_min:6.1f} {rss[-1][1]:8.1f}  recorder queue high-water {queue_high['recorder']}; "
                        f"load average {load} on {os.cpu_count()} cores"
                    )

    def injector() -> None:
        n = 0
        next_t = time.monotonic_ns() + round(args.fault_every_s * 1e9 / 2)
        while not done.wait(0.2):
            now = time.monotonic_ns()
            if now >= deadline:
                runner = current.get("runner")
                if runner is not None:
                    runner.request_abort("soak time is up")
                return
            if now < next_t or current.get("runner") is None:
                continue
            kind = FAULT_CYCLE[n % len(FAULT_CYCLE)]
            with pipe_lock:
                conn.send(("fault", kind))
                t0, duration = conn.recv()
            faults.append(FaultRecord(kind=kind, t_ns=t0, duration_s=duration, session=len(sessions)))
            say(f"{(t0 - t_start) / 60e9:6.1f} {_rss_mb():8.1f}  fault {kind}")
            n += 1
            next_t += round(args.fault_every_s * 1e9)

    threads = [threading.Thread(target=sampler, daemon=True), threading.Thread(target=injector, daemon=True)]
    for t in threads:
        t.start()
    while time.monotonic_ns() < deadline - 30e9:
        with pipe_lock:
            conn.send(("next_index",))
            ft_first = conn.recv()
        runner = SessionRunner(
            protocol, bench, args.out, sim=False, camera=False, name=f"soak_{len(sessions):02d}"
        )
        t_open = time.monotonic_ns()
        try:
            runner.open()
            if (
                not sessions
            ):  # the operator powers the arm up once a day (`rig arm power-up`); so does the soak
                runner.devices["arm"].power_up()
            current["runner"] = runner
            offset = runner.rec.anchor.to_utc(0)  # log_time = monotonic + offset
            result = runner.run()
            status, trip = result.status, str(result.trip or "")
        except Exception as exc:  # noqa: BLE001 - a session error is a soak finding, not the end of the soak
            status, trip, offset = "error", f"{type(exc).__name__}: {exc}", 0
        finally:
            current.pop("runner", None)
            runner.close()
        sessions.append(SessionLog(index=len(sessions), path=runner.path, status=status, trip=trip,
                                   ft_first_index=ft_first, utc_minus_mono_ns=offset, t_open_ns=t_open,
                                   t_close_ns=time.monotonic_ns()))  # fmt: skip
        say(
            f"{(time.monotonic_ns() - t_start) / 60e9:6.1f} {_rss_mb():8.1f}  session {runner.path.name}: {status} {trip}"
        )
        if status != "completed" and time.monotonic_ns() < deadline - 30e9:
            _recover(bench)
        if status == "error":
            errors = sum(1 for x in sessions[-3:] if x.status == "error")
            if errors >= 3:
                say("three sessions in a row ended in an error: the soak stops here")
                break
            time.sleep(5.0)
    done.set()
    for t in threads:
        t.join()
    rss.append(((time.monotonic_ns() - t_start) / 60e9, _rss_mb()))
    with pipe_lock:
        conn.send(("ledger",))
        ledger = conn.recv()
        conn.send(("stop",))
        conn.recv()
    child.join(10)
    records = dict(rss=rss, queue_high=queue_high, faults=faults, sessions=sessions, ledger=ledger,
                   gc_bench=gc_pauses.pauses, stolen=stolen, deadline_ns=deadline)  # fmt: skip
    save_records(args.out / RECORDS, records)  # before the report: a report that fails can be re-run
    report(args, **records)
    return 0


if __name__ == "__main__":
    sys.exit(main())
