"""``rig regulator``: pump, vent and simulate a Modbus proportional pressure regulator.

Try it without hardware (two terminals)::

    rig regulator sim --profile festo_pgva                 # prints tcp://127.0.0.1:PORT; Ctrl-C stops
    rig regulator pump --modbus tcp://127.0.0.1:PORT --profile festo_pgva --seconds 10 --out pump.mcap
    rig regulator vent --modbus tcp://127.0.0.1:PORT --profile festo_pgva

On the bench: ``--modbus rtu:///dev/ttyUSB0?baud=19200 --profile alicat_pc``. Errors print one line and
exit with code 2; whenever a connection exists the regulator is vented first.
"""

from __future__ import annotations

import argparse
import contextlib
import threading
from pathlib import Path
from typing import Any

from drivers.base import DriverError
from drivers.regulator.driver import ModbusRegulator, RegulatorConfig
from drivers.regulator.profile import load_profile, shipped_profiles
from drivers.regulator.waveform import SineWave, SquareWave, TableWave, load_table_csv
from rig.errors import UserError
from rig.outputs import out_file

__all__ = ["add_parser"]

_PROFILE_HELP = "register profile: a shipped name ({}) or a path to a .toml file"


def add_parser(subparsers: Any) -> None:
    """Add the ``regulator`` subcommand group (pump, vent, sim)."""
    from rig.cli.live import add_live_arguments

    group = subparsers.add_parser(
        "regulator", help="drive a Modbus pressure regulator (pump a waveform, vent, simulate)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    sub = group.add_subparsers(dest="regulator_command", metavar="ACTION")
    sub.required = True
    profiles = _PROFILE_HELP.format(", ".join(shipped_profiles()))

    p = sub.add_parser(
        "pump", help="pump a waveform (default 2 Hz, 0.15 bar square) and report its timing",
        description="Write a setpoint waveform on absolute monotonic deadlines, poll the measured pressure, "
        "optionally record both to MCAP (/regulator/setpoint, /regulator/pressure), then vent. Prints the "
        "write-time offsets from the ideal edge times and the spectrum peak of the measured pressure.",
    )  # fmt: skip
    _link_args(p, profiles)
    p.add_argument("--seconds", type=float, required=True, help="how long to pump, s")
    p.add_argument(
        "--waveform", choices=("square", "sine"), default="square", help="shape (default: %(default)s)"
    )
    p.add_argument("--freq", type=float, default=2.0, help="frequency, Hz (default: %(default)s)")
    p.add_argument(
        "--amplitude", type=float, default=0.15, help="peak-to-peak amplitude, bar (default: %(default)s)"
    )
    p.add_argument("--offset", type=float, default=0.0, help="low level, bar (default: %(default)s)")
    p.add_argument("--duty", type=float, default=0.5, help="square wave high fraction (default: %(default)s)")
    p.add_argument(
        "--table", help="CSV of 't_s,pressure_bar' rows to play instead (step; repeats with --period)"
    )
    p.add_argument("--period", type=float, help="repeat period of --table, s")
    p.add_argument("--max-pressure", type=float, default=0.2,
                   help="hard limit: setpoints above it are refused before sending, bar (default: %(default)s)")  # fmt: skip
    p.add_argument(
        "--poll-rate", type=float, default=50.0, help="measured pressure poll rate, Hz (default: %(default)s)"
    )
    p.add_argument("--out", type=out_file, help="record to this .mcap file")
    add_live_arguments(p)
    p.set_defaults(func=cmd_pump)

    p = sub.add_parser("vent", help="vent the regulator (setpoint 0 and its exhaust command)",
                       description="Connect, write setpoint 0, run the profile's vent command, disconnect.")  # fmt: skip
    _link_args(p, profiles)
    p.set_defaults(func=cmd_vent)

    p = sub.add_parser(
        "sim", help="serve a simulated regulator on loopback TCP or a pseudo-terminal",
        description="Run a pymodbus server implementing a profile's registers, the pressure following the "
        "setpoint with a first-order lag. Prints the --modbus address to use, runs until Ctrl-C.",
    )  # fmt: skip
    p.add_argument("--profile", required=True, help=profiles)
    p.add_argument("--transport", choices=("tcp", "rtu"), default="tcp", help="default: %(default)s")
    p.add_argument("--port", type=int, default=0, help="TCP port (default: a free one)")
    p.add_argument(
        "--tau-ms", type=float, default=30.0, help="pressure time constant, ms (default: %(default)s)"
    )
    p.set_defaults(func=cmd_sim)


def _link_args(p: argparse.ArgumentParser, profiles: str) -> None:
    p.add_argument("--modbus", required=True, metavar="URL",
                   help="tcp://HOST:PORT or rtu:///dev/ttyUSB0?baud=19200 (optional &parity=E&id=N)")  # fmt: skip
    p.add_argument("--profile", required=True, help=profiles)
    p.add_argument(
        "--timeout", type=float, default=0.1, help="reply timeout per try, s (default: %(default)s)"
    )


def _config(args: argparse.Namespace, **extra: Any) -> RegulatorConfig:
    try:
        return RegulatorConfig(url=args.modbus, profile=args.profile, timeout_s=args.timeout, **extra)
    except ValueError as exc:
        if isinstance(exc, DriverError):
            raise
        raise UserError(str(exc)) from None


def _waveform(args: argparse.Namespace) -> SquareWave | SineWave | TableWave:
    try:
        if args.table:
            return load_table_csv(Path(args.table), period_s=args.period)
        if args.waveform == "sine":
            return SineWave(freq_hz=args.freq, amplitude_bar=args.amplitude, offset_bar=args.offset)
        return SquareWave(
            freq_hz=args.freq, amplitude_bar=args.amplitude, duty=args.duty, offset_bar=args.offset
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _vent_note(regulator: ModbusRegulator) -> str:
    if not regulator.connected:
        return "no connection, nothing vented"
    try:
        regulator.vent()
    except DriverError as exc:
        return f"vent failed: {exc}"
    return "regulator vented"


def cmd_pump(args: argparse.Namespace) -> int:
    from drivers.regulator.pump import Pump
    from rig.cli.live import start_live

    if not args.seconds > 0:
        raise UserError(f"--seconds: expected a duration > 0, got {args.seconds}")
    waveform = _waveform(args)
    config = _config(args, max_pressure_bar=args.max_pressure, poll_rate_hz=args.poll_rate)
    regulator = ModbusRegulator(config)
    if waveform.max_bar > config.max_pressure_bar:
        raise UserError(
            f"waveform peak {waveform.max_bar:g} bar is above --max-pressure {config.max_pressure_bar:g} bar"
        )
    live = start_live(args)  # first: a port in use stops here, before the regulator is opened
    recorder: Any = contextlib.nullcontext()
    if args.out:
        from rig.record.recorder import Recorder

        meta = {"regulator": {"url": args.modbus, "profile": regulator.profile.name, "waveform": repr(waveform),
                              "max_pressure_bar": str(config.max_pressure_bar)}}  # fmt: skip
        recorder = Recorder(args.out, metadata=meta, live=live)
    try:
        with recorder as rec:
            if rec is not None:
                rec.attach(regulator)
            regulator.connect()
            regulator.configure()
            regulator.start()
            pump = Pump(regulator, waveform, duration_s=args.seconds)
            pump.start()
            try:
                report = pump.wait()
            except KeyboardInterrupt:
                report = pump.stop()
            if regulator.error is not None:
                raise regulator.error
            regulator.stop()
            if rec is not None:
                rec.event("pump_done", report.summary(), source=regulator.name)
    except DriverError as exc:
        raise UserError(f"{exc} ({_vent_note(regulator)})") from None
    finally:
        regulator.close()
        if live is not None:
            live.close()
    print(f"{regulator.profile.name} at {args.modbus}: {report.summary()}")
    return 0


def cmd_vent(args: argparse.Namespace) -> int:
    regulator = ModbusRegulator(_config(args, max_pressure_bar=1.0, poll_rate_hz=0.0))
    try:
        regulator.connect()
        regulator.vent()
    finally:
        regulator.close()
    print(f"vented {regulator.profile.name} at {args.modbus}")
    return 0


def cmd_sim(args: argparse.Namespace) -> int:
    from sim.devices.regulator import RegulatorSim

    profile = load_profile(args.profile)
    if not args.tau_ms >= 0:
        raise UserError(f"--tau-ms: expected a time constant >= 0, got {args.tau_ms}")
    sim = RegulatorSim(
        profile, transport=args.transport, port=args.port, time_constant_s=args.tau_ms / 1000.0
    )
    try:
        sim.start()
    except (RuntimeError, OSError) as exc:
        raise UserError(f"cannot start the regulator simulator: {exc}") from None
    print(sim.url, flush=True)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        sim.stop()
    return 0
