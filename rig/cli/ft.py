"""``rig ft``: record, tare and simulate the SRI M3815A1 F/T sensor on its M8128 box.

Try the whole path without hardware (two terminals)::

    rig ft sim --rate 1000                         # prints /dev/pts/N; Ctrl-C stops
    rig ft stream --port /dev/pts/N --baud 921600 --rate 1000 --seconds 10 --out ft.mcap
    rig ft tare --port /dev/pts/N

On the bench: ``--port /dev/ttyUSB0`` (115200 baud carries at most 371 frames/s) or
``--port tcp://192.168.0.108:4008``. Errors print one line naming the port and the command and exit
with code 2; whatever was recorded before a failure stays readable.
"""

from __future__ import annotations

import argparse
import threading
import time
from pathlib import Path
from typing import Any

from drivers.base import DeviceConnectionError, WrenchSample
from drivers.sri.codec import CheckMode
from drivers.sri.config import BAUDS, SriConfig
from drivers.sri.driver import SriFtSensor
from rig.errors import UserError
from rig.outputs import out_file

__all__ = ["SriLinkLostError", "add_parser"]


def add_parser(subparsers: Any) -> None:
    """Add the ``ft`` subcommand group (stream, tare, sim)."""
    from rig.cli.live import add_live_arguments

    group = subparsers.add_parser(
        "ft", help="SRI F/T sensor: record a stream, tare, or run the M8128 simulator",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    sub = group.add_subparsers(dest="ft_command", metavar="ACTION")
    sub.required = True

    p = sub.add_parser(
        "stream", help="record the sensor alone to MCAP (/ft/wrench, events, counters)",
        description="Handshake, stream for --seconds and record every confirmed frame to /ft/wrench (MCAP "
        "sequence = package number); link losses, reconnects and package gaps go to /session/events, the "
        "frame/bad/lost counters to the ft_counters metadata record.",
    )  # fmt: skip
    _link_args(p)
    p.add_argument(
        "--rate", type=int, default=100, help="sample rate sent with AT+SMPF, Hz (default: %(default)s)"
    )
    p.add_argument("--seconds", type=float, required=True, help="how long to record, s")
    p.add_argument("--out", required=True, type=out_file, help="output .mcap path")
    p.add_argument("--stall-timeout", type=float, default=1.0,
                   help="no valid frame for this long = link lost, reconnect, s (default: %(default)s)")  # fmt: skip
    add_live_arguments(p)
    p.set_defaults(func=cmd_stream)

    p = sub.add_parser("tare", help="zero all six channels at the current load (AT+ADJZF)",
                       description="Stop any stream, send AT+ADJZF=1;1;1;1;1;1, then read one frame (AT+GOD) "
                       "and print it.")  # fmt: skip
    _link_args(p)
    p.set_defaults(func=cmd_tare)

    p = sub.add_parser(
        "sim", help="run the M8128 box simulator on a pseudo-terminal (or loopback TCP)",
        description="Start a protocol-level M8128 simulator streaming a scripted wrench, print the port to "
        "pass as --port, and run until Ctrl-C.",
    )  # fmt: skip
    p.add_argument("--tcp", action="store_true", help="serve TCP on 127.0.0.1 (the M8128 Ethernet port)")
    p.add_argument("--tcp-port", type=int, default=0, help="TCP port (default: a free one)")
    p.add_argument("--link", help="also keep a symlink to the pseudo-terminal at this path")
    p.add_argument("--rate", type=int, default=100, help="rate until the host sends AT+SMPF, Hz")
    p.add_argument("--noise", type=float, default=0.05, help="force noise std, N (default: %(default)s)")
    p.add_argument("--fault", action="append", default=[], metavar="NAME=P",
                   help="inject a fault: bit_flip_p, drop_byte_p, dup_byte_p, garbage_p, fake_frame_p "
                   "(probability per frame); repeatable")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="fault and noise seed")
    p.add_argument("--seconds", type=float, help="stop after this long instead of waiting for Ctrl-C")
    p.set_defaults(func=cmd_sim)


def _link_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", required=True, metavar="DEV",
                   help="serial device (/dev/ttyUSB0) or tcp://HOST:PORT (M8128 Ethernet)")  # fmt: skip
    p.add_argument("--baud", type=int, default=115200, help="serial baud rate, 8N1 (default: %(default)s)")
    p.add_argument("--check", choices=[m.value for m in CheckMode], default="SUM", help="frame check mode")
    p.add_argument(
        "--timeout", type=float, default=1.0, help="ACK timeout per command, s (default: %(default)s)"
    )


def _config(args: argparse.Namespace, **extra: Any) -> SriConfig:
    if args.baud not in BAUDS:
        raise UserError(f"--baud: expected one of {', '.join(map(str, BAUDS))}, got {args.baud}")
    try:
        return SriConfig(
            url=args.port, baud=args.baud, check=CheckMode(args.check), ack_timeout_s=args.timeout, **extra
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None


class SriLinkLostError(DeviceConnectionError):
    """The link was lost during a recording and not restored by its end."""


def cmd_stream(args: argparse.Namespace) -> int:
    from rig.cli.live import start_live
    from rig.record.recorder import Recorder

    if not args.seconds > 0:
        raise UserError(f"--seconds: expected a duration > 0, got {args.seconds}")
    out = Path(args.out)
    sensor = SriFtSensor(_config(args, rate_hz=args.rate, stall_timeout_s=args.stall_timeout))
    live = start_live(args)  # first: a port in use stops here, before the sensor is opened
    seen = {"samples": 0}

    def count(sample: object) -> None:
        if isinstance(sample, WrenchSample):
            seen["samples"] += 1

    try:
        sensor.connect()
        sensor.configure()
        meta = {"ft": sensor.describe(), "session": {"kind": "rig ft stream", "seconds": str(args.seconds)}}
        with Recorder(out, metadata=meta, live=live) as rec:
            rec.attach(sensor)
            sensor.subscribe(count)
            rec.event("ft_stream_start", f"{args.port} at {args.rate} Hz", source=sensor.name)
            sensor.start()
            try:
                threading.Event().wait(args.seconds)
            finally:
                sensor.stop()
                link_ok = sensor.link_up
                rec.add_metadata("ft_counters", sensor.counters)
                rec.event("ft_stream_stop", _summary(sensor), source=sensor.name)
    finally:
        sensor.close()
        if live is not None:
            live.close()
    if not link_ok:
        raise SriLinkLostError(
            f"{sensor} on {args.port}: link lost and not restored ({sensor.last_error}); "
            f"{seen['samples']} samples up to then are in {out}"
        )
    print(f"{out}: {seen['samples']} samples from {args.port}; {_summary(sensor)}")
    return 0


def _summary(sensor: SriFtSensor) -> str:
    c = sensor.counters
    return (
        f"frames {c['frames']}, lost {c['lost']} in {c['gaps']} gaps, bad {c['bad_frames']}, "
        f"unconfirmed {c['unconfirmed']}, reconnects {c['reconnects']}"
    )


def cmd_tare(args: argparse.Namespace) -> int:
    sensor = SriFtSensor(_config(args))
    try:
        sensor.connect()
        sensor.tare()
        sample = sensor.read_once()
    finally:
        sensor.close()
    force = ", ".join(f"{v:+.4f}" for v in sample.force_n)
    torque = ", ".join(f"{v:+.5f}" for v in sample.torque_nm)
    print(f"tared {args.port}; now F = ({force}) N, M = ({torque}) N·m (package {sample.seq})")
    return 0


_FAULT_FIELDS = ("bit_flip_p", "drop_byte_p", "dup_byte_p", "garbage_p", "fake_frame_p")


def _faults(specs: list[str]) -> Any:
    from sim.devices.sri_faults import SriFaults

    values: dict[str, float] = {}
    for spec in specs:
        name, sep, value = spec.partition("=")
        try:
            if not sep or name.strip() not in _FAULT_FIELDS:
                raise ValueError
            values[name.strip()] = float(value)
        except ValueError:
            raise UserError(
                f"--fault {spec!r}: expected NAME=P with NAME one of {', '.join(_FAULT_FIELDS)}"
            ) from None
    try:
        return SriFaults(**values)
    except ValueError as exc:
        raise UserError(f"--fault: {exc}") from None


def cmd_sim(args: argparse.Namespace) -> int:
    from sim.devices.sri import MAX_RATE_HZ, SriSimulator

    if not 1 <= args.rate <= MAX_RATE_HZ:
        raise UserError(f"--rate: expected 1..{MAX_RATE_HZ} Hz, got {args.rate}")
    sim = SriSimulator(
        rate_hz=args.rate, tcp=args.tcp, tcp_port=args.tcp_port, link_path=args.link,
        faults=_faults(args.fault), noise_n=args.noise, seed=args.seed,
    )  # fmt: skip
    try:
        sim.start()
    except OSError as exc:
        raise UserError(f"cannot start the M8128 simulator: {exc}") from None
    print(sim.port_path, flush=True)
    try:
        if args.seconds is not None:
            time.sleep(max(0.0, args.seconds))
        else:
            threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        sim.stop()
    if sim.error is not None:
        raise UserError(f"the M8128 simulator stopped: {type(sim.error).__name__}: {sim.error}")
    return 0
