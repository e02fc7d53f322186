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
import bisect
import math
import multiprocessing as mp
import os
import sys
import threading
import time
import tomllib
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
FAULT_STREAM = {"arm": "arm", "ft": "ft", "regulator": "pressure"}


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


def _print(*args: Any) -> None:
    print(*args, flush=True)


@dataclass
class FaultRecord:
    """One injected fault: kind, host time (CLOCK_MONOTONIC ns), how long it lasted, which stream it hits."""

    kind: str
    t_ns: int
    duration_s: float
    session: int
    outage_s: float = math.nan
    recovery_s: float = math.nan

    @property
    def stream(self) -> str:
        return FAULT_STREAM[self.kind.split("_", 1)[0]]

    @property
    def end_ns(self) -> int:
        return self.t_ns + round(self.duration_s * 1e9)

    def window(self) -> tuple[int, int]:
        """Where losses are this fault's: from injection to its recovery plus 0.5 s (monotonic ns)."""
        recovery = self.recovery_s if math.isfinite(self.recovery_s) else 2.0
        return self.t_ns - 50_000_000, self.end_ns + round((recovery + 0.5) * 1e9)


@dataclass
class SessionLog:
    """One session file and what happened around it (times in host CLOCK_MONOTONIC ns)."""

    index: int
    path: Path
    status: str
    trip: str
    ft_first_index: int
    utc_minus_mono_ns: int
    t_open_ns: int
    t_close_ns: int


def _log_times(path: Path, topics: list[str]) -> dict[str, tuple[list[int], list[int]]]:
    """(log_time ns UTC, sequence) of every message on ``topics``, without decoding them."""
    from mcap.reader import make_reader

    out: dict[str, tuple[list[int], list[int]]] = {t: ([], []) for t in topics}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=topics):
            times, seqs = out[channel.topic]
            times.append(message.log_time)
            seqs.append(message.sequence)
    return out


def _outage(times: list[int], lo: int, hi: int) -> tuple[float, int | None]:
    """The longest silence (s) that begins in [lo, hi] on a stream, and when it ended.

    Silences under 2.5 median sample periods are the stream's normal jitter: (that, None).
    """
    i = max(0, bisect.bisect_left(times, lo) - 1)
    j = min(len(times) - 1, bisect.bisect_right(times, hi))
    best, end = 0.0, None
    for a, b in zip(times[i:j], times[i + 1 : j + 1], strict=False):
        if (b - a) / 1e9 > best:
            best, end = (b - a) / 1e9, b
    k = max(1, len(times) // 2)
    period = sorted(b - a for a, b in zip(times[k - 50 : k], times[k - 49 : k + 1], strict=False))[24] / 1e9
    return best, (end if best > 2.5 * period else None)


def _match(sent: list[int], got: list[int], *, within_ns: int) -> tuple[list[int], list[int]]:
    """Times in ``sent`` with no ``got`` time in [t, t + within_ns] left to pair with (both sorted), and
    the ``got`` times left unpaired."""
    lost, unpaired, j = [], [], 0
    for t in sent:
        while j < len(got) and got[j] < t:
            unpaired.append(got[j])
            j += 1
        if j < len(got) and got[j] - t <= within_ns:
            j += 1
        else:
            lost.append(t)
    return lost, unpaired + got[j:]


def _in_windows(t: int, windows: list[tuple[int, int]]) -> bool:
    return any(a <= t <= b for a, b in windows)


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
        _print("        recovery: arm reset and back home")
    except Exception as exc:  # noqa: BLE001 - reported; the next session tries again
        _print(f"        recovery failed: {type(exc).__name__}: {exc}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="soak length (default 60)")
    ap.add_argument("--fault-every-s", type=float, default=150.0, help="one fault this often (default 150 s)")
    ap.add_argument(
        "--sample-s", type=float, default=30.0, help="resident memory sample period (default 30 s)"
    )
    ap.add_argument("--out", type=Path, default=Path("soak_out"), help="where the session files go")
    args = ap.parse_args(argv)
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
    _print(f"soak: {args.minutes:g} min, a fault every {args.fault_every_s:g} s, files in {args.out}")
    _print(f"{'t_min':>6} {'rss_mb':>8}  note")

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
                    _print(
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
            _print(f"{(t0 - t_start) / 60e9:6.1f} {_rss_mb():8.1f}  fault {kind}")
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
        _print(
            f"{(time.monotonic_ns() - t_start) / 60e9:6.1f} {_rss_mb():8.1f}  session {runner.path.name}: {status} {trip}"
        )
        if status != "completed" and time.monotonic_ns() < deadline - 30e9:
            _recover(bench)
        if status == "error":
            errors = sum(1 for x in sessions[-3:] if x.status == "error")
            if errors >= 3:
                _print("three sessions in a row ended in an error: the soak stops here")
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
    report(args, rss, queue_high, faults, sessions, ledger, gc_pauses.pauses, stolen, deadline)
    return 0


def report(args: Any, rss: list[tuple[float, float]], queue_high: dict[str, int], faults: list[FaultRecord],
           sessions: list[SessionLog], ledger: dict[str, Any],
           gc_bench: list[tuple[int, int, float]], stolen: list[tuple[float, float]],
           deadline_ns: int) -> None:  # fmt: skip
    """Read the files back and print the soak's figures."""
    _print("\n== resident memory (bench process) ==")
    for t_min, mb in rss[:: max(1, len(rss) // 20)] + [rss[-1]]:
        _print(f"  {t_min:6.1f} min  {mb:8.1f} MB")
    # the last sample is taken after the session closed (the file's summary written): not the soak's growth
    running, closed = (rss[:-1], rss[-1]) if len(rss) > 2 else (rss, rss[-1])
    total_min = running[-1][0]
    span = min(50.0, total_min * 5 / 6)  # an hour's last 50 min; a shorter run's after its first sixth
    ref = next((mb for t, mb in running if t >= total_min - span), running[0][1])
    _print(
        f"  growth over the last {span:.0f} min while recording: "
        f"{100.0 * (running[-1][1] - ref) / ref:+.2f} % ({ref:.1f} -> {running[-1][1]:.1f} MB); "
        f"after the session closed: {closed[1]:.1f} MB"
    )
    _print("\n== queue high-water marks ==")
    for name, n in queue_high.items():
        _print(f"  {name}: {n} items (sampled at 20 Hz)")

    topics = ["/ft/wrench", "/arm/state", "/regulator/pressure", "/regulator/setpoint", "/arm/command"]
    ft_intact = ledger["ft_intact"]
    sent_tot = {"ft": 0, "arm": 0, "regulator": 0}
    got_tot = dict(sent_tot)
    lost_in, lost_out, missing_out = dict(sent_tot), dict(sent_tot), dict(sent_tot)
    lost_out_at: dict[str, list[float]] = {k: [] for k in sent_tot}  # soak minutes, for the report
    lost_out_mono: dict[str, list[int]] = {k: [] for k in sent_tot}  # host monotonic ns, against GC pauses
    t_first = sessions[0].t_open_ns if sessions else 0
    for s in sessions:
        if not s.path.exists() or s.utc_minus_mono_ns == 0:
            continue
        data = _log_times(s.path, topics)
        off = s.utc_minus_mono_ns
        mine = [f for f in faults if f.session == s.index]
        for f in mine:  # recovery from the file: the longest silence on the stream around the fault
            times = data[
                {"ft": "/ft/wrench", "arm": "/arm/state", "pressure": "/regulator/pressure"}[f.stream]
            ][0]
            gap, gap_end = _outage(times, f.t_ns + off - 100_000_000, f.end_ns + off + 500_000_000)
            f.outage_s = gap
            f.recovery_s = 0.0 if gap_end is None else max(0.0, (gap_end - off - f.end_ns) / 1e9)
        windows = [(a + off, b + off) for a, b in (f.window() for f in mine)]
        # F/T: the box's ledger of frames sent intact against the packages in the file
        times, seqs = data["/ft/wrench"]
        if seqs:
            unwrapped, wraps = [], 0
            for a, b in zip([seqs[0], *seqs], seqs, strict=False):
                wraps += 1 if b < a else 0
                unwrapped.append(b + 65536 * wraps)
            k0 = bisect.bisect_left(ft_intact, s.ft_first_index)
            base = next(i for i in ft_intact[k0:] if i % 65536 == seqs[0]) - seqs[0]
            got = {u + base for u in unwrapped}
            lo, hi = base + unwrapped[0], base + unwrapped[-1]
            sent = ft_intact[bisect.bisect_left(ft_intact, lo) : bisect.bisect_right(ft_intact, hi)]
            sent_tot["ft"] += len(sent)
            got_tot["ft"] += len(got)
            u_list = [u + base for u in unwrapped]
            for i in sent:
                if i in got:
                    continue
                t = times[min(len(times) - 1, bisect.bisect_left(u_list, i))]
                inside = _in_windows(t, windows)
                (lost_in if inside else lost_out)["ft"] += 1
                if not inside:
                    lost_out_at["ft"].append((t - off - t_first) / 60e9)
                    lost_out_mono["ft"].append(t - off)
        for name, sim_times, topic in (("arm", ledger["arm_replies"], "/arm/state"),
                                       ("regulator", ledger["regulator_reads"], "/regulator/pressure")):  # fmt: skip
            got_t = data[topic][0]
            if not got_t:
                continue
            # up to the soak's end: a reply in flight as the session is aborted and closed is not a loss
            last = min(got_t[-1], deadline_ns + off)
            sent = [t + off for t in sim_times if got_t[0] - 200_000_000 <= t + off <= last]
            lost, unpaired = _match(sent, got_t, within_ns=100_000_000)
            missing = set(_match(lost, unpaired, within_ns=2_000_000_000)[0])  # not even 2 s late
            sent_tot[name] += len(sent)
            got_tot[name] += bisect.bisect_right(got_t, last)
            for t in lost:
                inside = _in_windows(t, windows)
                (lost_in if inside else lost_out)[name] += 1
                if not inside and t in missing:
                    missing_out[name] += 1
                if not inside:
                    lost_out_at[name].append((t - off - t_first) / 60e9)
                    lost_out_mono[name].append(t - off)
        cmds = data["/arm/command"][0]
        _print(f"\n  {s.path.name}: {s.status} {s.trip}; /arm/command {len(cmds)} messages")
    _print("\n== messages: sent by the simulator vs in the file ==")
    _print(
        "  (a reply is lost when the file logs none within 100 ms of its send; 'of them missing': none within 2 s)"
    )
    _print(f"  {'stream':<12}{'sent':>10}{'in file':>10}{'lost in fault windows':>24}{'lost outside':>14}"
           f"{'of them missing':>17}")  # fmt: skip
    for name, label in (("ft", "SRI frames"), ("arm", "Elfin poses"), ("regulator", "Modbus reads")):
        missing = "-" if name == "ft" else str(missing_out[name])  # F/T frames are matched by package number
        _print(f"  {label:<12}{sent_tot[name]:>10}{got_tot[name]:>10}{lost_in[name]:>24}{lost_out[name]:>14}"
               f"{missing:>17}")  # fmt: skip
    _print(
        f"  SRI ledger: {ledger['ft_damaged']} frames damaged on purpose, {ledger['ft_unsent']} unsent (stalls)"
    )
    for name, at in lost_out_at.items():
        if at:
            per_min = Counter(int(t) for t in at)  # every one, by the soak minute it fell in
            _print(f"  {name} lost outside the fault windows, by minute (min: count): "
                   + ", ".join(f"{m}: {n}" for m, n in sorted(per_min.items())))  # fmt: skip
    _print_gc(gc_bench, ledger.get("gc", []), lost_out_mono, t_first)
    _print_stolen(stolen, lost_out_at, args.sample_s)
    _print("\n== faults ==")
    _print(f"  {'t_min':>6}  {'fault':<22}{'lasts_s':>8}{'outage_s':>10}{'recovery_s':>12}")
    t0 = sessions[0].t_open_ns if sessions else 0
    for f in faults:
        _print(
            f"  {(f.t_ns - t0) / 60e9:6.1f}  {f.kind:<22}{f.duration_s:>8.1f}{f.outage_s:>10.3f}{f.recovery_s:>12.3f}"
        )
    worst = max((f.recovery_s for f in faults if math.isfinite(f.recovery_s)), default=math.nan)
    _print(
        f"  worst recovery: {worst:.3f} s over {len(faults)} faults; sessions: "
        + ", ".join(f"{s.path.name} {s.status}" for s in sessions)
    )


def _print_gc(gc_bench: list[tuple[int, int, float]], gc_sims: list[tuple[int, int, float]],
              lost_out_mono: dict[str, list[int]], t_first: int) -> None:  # fmt: skip
    """Full collections in each process, and which losses outside the faults' windows lie beside one."""
    from gc_pauses import near

    _print("\n== garbage collections: the full ones (generation 2) and any younger one of 5 ms or more ==")
    for label, pauses in (("bench", gc_bench), ("simulators", gc_sims)):
        full = [d for _s, g, d in pauses if g == 2]
        _print(f"  {label}: {len(full)} full, longest {1e3 * max(full, default=0.0):.0f} ms; "
               f"{len(pauses) - len(full)} younger ones of 5 ms or more; over 20 ms at (min, gen, ms): "
               + ", ".join(f"{(s - t_first) / 60e9:.2f} {g} {1e3 * d:.0f}" for s, g, d in pauses if d > 0.02))  # fmt: skip
    for name, ts in lost_out_mono.items():
        if not ts:
            continue
        by_bench = sum(near(gc_bench, t, before_ns=50_000_000, after_ns=250_000_000) for t in ts)
        by_sims = sum(near(gc_sims, t, before_ns=50_000_000, after_ns=250_000_000) for t in ts)
        _print(f"  {name}: of {len(ts)} lost outside the fault windows, {by_bench} lie beside a bench collection "
               f"and {by_sims} beside a simulators' one (a pause from 50 ms before to 250 ms after)")  # fmt: skip


def _print_stolen(
    stolen: list[tuple[float, float]], lost_out_at: dict[str, list[float]], sample_s: float
) -> None:
    """CPU time the hypervisor took from this VM, over the run and around each loss outside the fault windows."""
    if not stolen:
        return
    values = sorted(v for _t, v in stolen)
    _print(f"\n== CPU stolen by the hypervisor (per {sample_s:g} s sample) ==")
    _print(f"  median {values[len(values) // 2]:.1f} %, max {values[-1]:.1f} %; samples over 20 %: "
           + ", ".join(f"{t:.1f} min {v:.0f} %" for t, v in stolen if v > 20.0))  # fmt: skip
    for name, at in lost_out_at.items():
        if at:  # the sample whose period holds the loss
            near = [next((v for t, v in stolen if t >= m), math.nan) for m in at]
            _print(f"  {name}: stolen in the periods of its losses outside the fault windows: "
                   + ", ".join(f"{v:.0f} %" for v in near[:20]))  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
