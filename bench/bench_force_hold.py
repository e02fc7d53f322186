"""Force holding at 4 N in sim: servo mode against the short-move fallback, side by side in one run.

The same protocol (4 N force pushes, each held on force) runs on the ``rig run --sim`` bench twice:
with the arm twin streaming one set-point per control period (servo mode, as the Elfin driver does
with StartServo + PushServoP), and with servo mode off, so the force loop falls back to a short
linear move whenever the last one has finished. Every figure is read back from the session file:

* the loop's achieved rate during the force holds: motion commands on ``/arm/command`` per second
  of lock phase (phases from ``/session/events``);
* the holding error: mean |Fz − 4 N| / 4 N over the lock phases (``/ft/wrench``), and the error of
  the mean, |mean Fz − 4 N| / 4 N.

With ``--protocol-sim`` the same pair also runs in real time on the protocol-level simulators
(:mod:`rig.simbench`): the real Elfin driver on loopback TCP against the controller simulator, which
refuses a move while moving, so the fallback waits for each short move to finish, as on the bench.

    python bench/bench_force_hold.py [--trials 3] [--lock-s 4] [--pumping] [--protocol-sim]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
import tomllib
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402

from rig.bench_config import DeviceSpec, load_bench_config  # noqa: E402
from rig.protocol.files import parse_protocol  # noqa: E402
from rig.protocol.run import run_protocol  # noqa: E402

TARGET_N = 4.0
PROTOCOL = """
[protocol]
name = "force_hold"
experiment = "custom"
description = "4 N force pushes, each held on force"
lead_in_s = 0.5
rest_s = 0.5

[pumping]
enabled = {pumping}

[defaults]
force_n = {target}
lock_s = {lock_s}
hold = "force"

{trials}
"""
MOTION = {"PushServoP", "MoveL", "WayPoint"}


def measure(path: Path) -> dict[str, float]:
    """Command rate and holding error over the lock phases of one session file."""
    phases: list[tuple[int, str]] = []
    commands: list[int] = []
    wrench: list[tuple[int, float]] = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        topics = ["/session/events", "/arm/command", "/ft/wrench"]
        for _schema, channel, message, msg in reader.iter_decoded_messages(topics=topics):
            if channel.topic == "/session/events" and msg.kind in ("phase", "session_end"):
                phases.append((message.log_time, msg.detail if msg.kind == "phase" else "end"))
            elif channel.topic == "/arm/command" and msg.command in MOTION:
                commands.append(message.log_time)
            elif channel.topic == "/ft/wrench":
                wrench.append((message.log_time, msg.wrench.force.z))
    locks = [(t, phases[i + 1][0]) for i, (t, name) in enumerate(phases[:-1]) if name == "lock"]
    lock_s = sum(b - a for a, b in locks) / 1e9
    n_cmd = sum(1 for t in commands if any(a <= t < b for a, b in locks))
    fz = [v for t, v in wrench if any(a <= t < b for a, b in locks)]
    if not fz:
        nan = float("nan")
        return {"locks": 0, "lock_s": 0.0, "rate_hz": nan, "mean_abs_err_pct": nan, "err_of_mean_pct": nan}
    mean = sum(fz) / len(fz)
    return {
        "locks": len(locks),
        "lock_s": lock_s,
        "rate_hz": n_cmd / lock_s,
        "mean_abs_err_pct": 100.0 * sum(abs(v - TARGET_N) for v in fz) / len(fz) / TARGET_N,
        "err_of_mean_pct": 100.0 * abs(mean - TARGET_N) / TARGET_N,
    }


REAL_BENCH = """
[bench]
name = "protocol-sim"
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
servo = {servo}

[devices.regulator]
type = "modbus_regulator"
url = "{regulator_url}"
profile = "festo_pgva"
max_pressure_bar = 0.3

[limits]
max_pressure_bar = 0.3
# real time on a shared 2-core machine: a control loop or a stream may go quiet for longer than the
# 0.1 s a real bench allows; the figures here are the loop's rate and force error, not the trips
stale_ft_s = 2.0
stale_arm_s = 2.0
stale_pressure_s = 2.0
watchdog_s = 2.0
"""


def run_protocol_sim(protocol, out: str, servo: bool):  # noqa: ANN001, ANN201 - bench script
    """One session of the real drivers on the protocol simulators; returns the session result."""
    from rig.bench_config import parse_bench_config
    from rig.protocol.runner import SessionRunner
    from rig.simbench import ProtocolSimBench, ProtocolSimBenchConfig
    from sim.phantom import PhantomConfig

    # the coarsest grid keeps the paced physics ahead of real time on a small machine
    with ProtocolSimBench(ProtocolSimBenchConfig(phantom=PhantomConfig(cellcount=(4, 4, 1)))) as sims:
        text = REAL_BENCH.format(ft_url=sims.ft_url, arm_host=sims.arm_host, arm_port=sims.arm_port,
                                 regulator_url=sims.regulator_url, servo=str(servo).lower())  # fmt: skip
        bench = parse_bench_config(tomllib.loads(text), source="<protocol-sim bench>")
        runner = SessionRunner(protocol, bench, out, sim=False, camera=False, name=f"real_{servo}")
        with runner:
            runner.devices["arm"].power_up()  # the operator's `rig arm power-up` before a session
            return runner.run()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=3)
    parser.add_argument("--lock-s", type=float, default=4.0)
    parser.add_argument("--pumping", action="store_true", help="pump the phantom at 2 Hz, 0.15 bar meanwhile")
    parser.add_argument("--protocol-sim", action="store_true", help="also run on the protocol simulators")
    parser.add_argument("--no-twin", action="store_true", help="skip the sim-twin pair (with --protocol-sim)")
    parser.add_argument(
        "--out", type=Path, default=None, help="keep the session files here (default: a temp dir)"
    )
    args = parser.parse_args()
    points = [(0.0, 0.0), (10.0, 0.0), (0.0, -10.0), (-10.0, 0.0), (0.0, 10.0)]
    trials = "\n".join(
        f"[[trials]]\npoint_mm = [{x}, {y}]\n"
        for x, y in (points[k % len(points)] for k in range(args.trials))
    )
    text = PROTOCOL.format(
        pumping=str(args.pumping).lower(), target=TARGET_N, lock_s=args.lock_s, trials=trials
    )
    protocol = parse_protocol(tomllib.loads(text), source="force_hold.toml", text=text)
    base = load_bench_config()
    arm = base.devices["arm"]
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        tmp = str(args.out or scratch)
        Path(tmp).mkdir(parents=True, exist_ok=True)
        twin = [("servo mode (PushServoP every period)", True), ("fallback: short moves", False)]
        for label, servo in [] if args.no_twin else twin:
            bench = replace(base, devices={**base.devices, "arm": DeviceSpec(
                role="arm", type="sim", options={**arm.options, "servo": servo})})  # fmt: skip
            t0 = time.perf_counter()
            result = run_protocol(protocol, bench, tmp, camera=False, seed=1, name=f"hold_{servo}")
            wall = time.perf_counter() - t0
            rows.append((label, result.status, measure(result.path), wall))
            print(f"  {label}: {result.status} {result.trip or ''} ({wall:.0f} s)", flush=True)
        if args.protocol_sim:
            for label, servo in (("Elfin driver, servo mode", True), ("Elfin driver, fallback", False)):
                t0 = time.perf_counter()
                result = run_protocol_sim(protocol, tmp, servo)
                rows.append((label + " (protocol sim)", result.status, measure(result.path),
                             time.perf_counter() - t0))  # fmt: skip
                print(f"  {label}: {result.status} {result.trip or ''}", flush=True)
    print(f"4 N force holds, {args.trials} trials × {args.lock_s:g} s, pumping {'on' if args.pumping else 'off'}, "
          f"control rate {base.control_rate_hz:g} Hz (sim twins in sim time, protocol sim in real time)")  # fmt: skip
    print(f"load average {' '.join(f'{x:.1f}' for x in os.getloadavg())} on {os.cpu_count()} cores")
    print(f"{'loop':<40}{'status':>10}{'rate Hz':>9}{'mean |err|':>12}{'err of mean':>13}{'wall s':>8}")
    for label, status, m, wall in rows:
        print(f"{label:<40}{status:>10}{m['rate_hz']:>9.1f}{m['mean_abs_err_pct']:>11.2f}%"
              f"{m['err_of_mean_pct']:>12.2f}%{wall:>8.1f}")  # fmt: skip
    for servo, fallback in zip(rows[::2], rows[1::2], strict=True):
        a, b = servo[2], fallback[2]
        print(
            f"{servo[0]} / fallback: rate ×{a['rate_hz'] / b['rate_hz']:.2f}, "
            f"mean |err| ×{a['mean_abs_err_pct'] / b['mean_abs_err_pct']:.2f}"
        )


if __name__ == "__main__":
    main()
