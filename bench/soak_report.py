"""The soak's report: the records it keeps while it runs, and what it prints once it has read the files back.

Split from ``bench_soak.py`` (which runs the soak); the times are host CLOCK_MONOTONIC ns unless named.
"""

from __future__ import annotations

import bisect
import json
import math
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

FAULT_STREAM = {"arm": "arm", "ft": "ft", "regulator": "pressure"}
RECORDS = "soak_records.json"  # what the report reads besides the session files, kept beside them


def say(*args: Any) -> None:
    """Print and flush at once: the soak runs for an hour, usually into a log file."""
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


def save_records(path: Path, records: dict[str, Any]) -> None:
    """The soak's records (the simulators' ledger, faults, sessions, samples) as JSON, for ``--report-from``."""
    doc = {k: v for k, v in records.items() if k not in ("faults", "sessions")}
    doc["faults"] = [asdict(f) for f in records["faults"]]
    doc["sessions"] = [asdict(s) | {"path": str(s.path)} for s in records["sessions"]]
    path.write_text(json.dumps(doc), encoding="utf-8")


def load_records(path: Path, args: Any) -> dict[str, Any]:
    """:func:`report`'s arguments from a file :func:`save_records` wrote."""
    doc = json.loads(path.read_text(encoding="utf-8"))
    # a session file is found beside the records, wherever the folder has moved since
    doc["sessions"] = [SessionLog(**(s | {"path": path.parent / Path(s["path"]).name})) for s in doc["sessions"]]
    doc["faults"] = [FaultRecord(**f) for f in doc["faults"]]
    return {"args": args, **doc}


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


def report(args: Any, rss: list[tuple[float, float]], queue_high: dict[str, int], faults: list[FaultRecord],
           sessions: list[SessionLog], ledger: dict[str, Any],
           gc_bench: list[tuple[int, int, float]], stolen: list[tuple[float, float]],
           deadline_ns: int) -> None:  # fmt: skip
    """Read the files back and print the soak's figures."""
    say("\n== resident memory (bench process) ==")
    for t_min, mb in rss[:: max(1, len(rss) // 20)] + [rss[-1]]:
        say(f"  {t_min:6.1f} min  {mb:8.1f} MB")
    # the last sample is taken after the session closed (the file's summary written): not the soak's growth
    running, closed = (rss[:-1], rss[-1]) if len(rss) > 2 else (rss, rss[-1])
    total_min = running[-1][0]
    span = min(50.0, total_min * 5 / 6)  # an hour's last 50 min; a shorter run's after its first sixth
    ref = next((mb for t, mb in running if t >= total_min - span), running[0][1])
    say(
        f"  growth over the last {span:.0f} min while recording: "
        f"{100.0 * (running[-1][1] - ref) / ref:+.2f} % ({ref:.1f} -> {running[-1][1]:.1f} MB); "
        f"after the session closed: {closed[1]:.1f} MB"
    )
    say("\n== queue high-water marks ==")
    for name, n in queue_high.items():
        say(f"  {name}: {n} items (sampled at 20 Hz)")

    topics = ["/ft/wrench", "/arm/state", "/regulator/pressure", "/regulator/setpoint", "/arm/command"]
    ft_intact = ledger["ft_intact"]
    sent_tot = {"ft": 0, "arm": 0, "regulator": 0}
    got_tot = dict(sent_tot)
    lost_in, lost_out, missing_out = dict(sent_tot), dict(sent_tot), dict(sent_tot)
    lost_out_at: dict[str, list[float]] = {k: [] for k in sent_tot}  # soak minutes, for the report
    lost_out_mono: dict[str, list[int]] = {k: [] for k in sent_tot}  # host monotonic ns, against GC pauses
    missing_at: dict[str, list[str]] = {k: [] for k in sent_tot}  # each missing one outside, with its neighbours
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
                    k = bisect.bisect_left(got_t, t)  # the file's messages around it, and the simulator's sends
                    before = (t - got_t[k - 1]) / 1e6 if k else math.nan
                    after = (got_t[k] - t) / 1e6 if k < len(got_t) else math.nan
                    i = bisect.bisect_left(sent, t)
                    sends = ", ".join(f"{(x - t) / 1e6:+.0f}" for x in sent[max(0, i - 3) : i + 4])
                    missing_at[name].append(f"{(t - off - t_first) / 60e9:.4f} min: the file's last message "
                                            f"{before:.0f} ms before, next {after:.0f} ms after; "
                                            f"the simulator's sends around it (ms): {sends}")  # fmt: skip
                if not inside:
                    lost_out_at[name].append((t - off - t_first) / 60e9)
                    lost_out_mono[name].append(t - off)
        cmds = data["/arm/command"][0]
        say(f"\n  {s.path.name}: {s.status} {s.trip}; /arm/command {len(cmds)} messages")
    say("\n== messages: sent by the simulator vs in the file ==")
    say(
        "  (a reply is lost when the file logs none within 100 ms of its send; 'of them missing': none within 2 s)"
    )
    say(f"  {'stream':<12}{'sent':>10}{'in file':>10}{'lost in fault windows':>24}{'lost outside':>14}"
           f"{'of them missing':>17}")  # fmt: skip
    for name, label in (("ft", "SRI frames"), ("arm", "Elfin poses"), ("regulator", "Modbus reads")):
        missing = "-" if name == "ft" else str(missing_out[name])  # F/T frames are matched by package number
        say(f"  {label:<12}{sent_tot[name]:>10}{got_tot[name]:>10}{lost_in[name]:>24}{lost_out[name]:>14}"
               f"{missing:>17}")  # fmt: skip
    say(
        f"  SRI ledger: {ledger['ft_damaged']} frames damaged on purpose, {ledger['ft_unsent']} unsent (stalls)"
    )
    for name, at in lost_out_at.items():
        if at:
            per_min = Counter(int(t) for t in at)  # every one, by the soak minute it fell in
            say(f"  {name} lost outside the fault windows, by minute (min: count): "
                   + ", ".join(f"{m}: {n}" for m, n in sorted(per_min.items())))  # fmt: skip
    for name, lines in missing_at.items():
        for line in lines[:20]:
            say(f"  {name} missing outside the fault windows at {line}")
    _print_gc(gc_bench, ledger.get("gc", []), lost_out_mono, t_first)
    _print_stolen(stolen, lost_out_at, args.sample_s)
    say("\n== faults ==")
    say(f"  {'t_min':>6}  {'fault':<22}{'lasts_s':>8}{'outage_s':>10}{'recovery_s':>12}")
    t0 = sessions[0].t_open_ns if sessions else 0
    for f in faults:
        say(
            f"  {(f.t_ns - t0) / 60e9:6.1f}  {f.kind:<22}{f.duration_s:>8.1f}{f.outage_s:>10.3f}{f.recovery_s:>12.3f}"
        )
    worst = max((f.recovery_s for f in faults if math.isfinite(f.recovery_s)), default=math.nan)
    say(
        f"  worst recovery: {worst:.3f} s over {len(faults)} faults; sessions: "
        + ", ".join(f"{s.path.name} {s.status}" for s in sessions)
    )


def _print_gc(gc_bench: list[tuple[int, int, float]], gc_sims: list[tuple[int, int, float]],
              lost_out_mono: dict[str, list[int]], t_first: int) -> None:  # fmt: skip
    """Full collections in each process, and which losses outside the faults' windows lie beside one."""
    from gc_pauses import near

    say("\n== garbage collections: the full ones (generation 2) and any younger one of 5 ms or more ==")
    for label, pauses in (("bench", gc_bench), ("simulators", gc_sims)):
        full = [d for _s, g, d in pauses if g == 2]
        say(f"  {label}: {len(full)} full, longest {1e3 * max(full, default=0.0):.0f} ms; "
               f"{len(pauses) - len(full)} younger ones of 5 ms or more; over 20 ms at (min, gen, ms): "
               + ", ".join(f"{(s - t_first) / 60e9:.2f} {g} {1e3 * d:.0f}" for s, g, d in pauses if d > 0.02))  # fmt: skip
    for name, ts in lost_out_mono.items():
        if not ts:
            continue
        by_bench = sum(near(gc_bench, t, before_ns=50_000_000, after_ns=250_000_000) for t in ts)
        by_sims = sum(near(gc_sims, t, before_ns=50_000_000, after_ns=250_000_000) for t in ts)
        say(f"  {name}: of {len(ts)} lost outside the fault windows, {by_bench} lie beside a bench collection "
               f"and {by_sims} beside a simulators' one (a pause from 50 ms before to 250 ms after)")  # fmt: skip


def _print_stolen(
    stolen: list[tuple[float, float]], lost_out_at: dict[str, list[float]], sample_s: float
) -> None:
    """CPU time the hypervisor took from this VM, over the run and around each loss outside the fault windows."""
    if not stolen:
        return
    values = sorted(v for _t, v in stolen)
    say(f"\n== CPU stolen by the hypervisor (per {sample_s:g} s sample) ==")
    say(f"  median {values[len(values) // 2]:.1f} %, max {values[-1]:.1f} %; samples over 20 %: "
           + ", ".join(f"{t:.1f} min {v:.0f} %" for t, v in stolen if v > 20.0))  # fmt: skip
    for name, at in lost_out_at.items():
        if at:  # the sample whose period holds the loss
            near = [next((v for t, v in stolen if t >= m), math.nan) for m in at]
            say(f"  {name}: stolen in the periods of its losses outside the fault windows: "
                   + ", ".join(f"{v:.0f} %" for v in near[:20]))  # fmt: skip
