"""A Modbus pressure regulator simulator: a real pymodbus server serving one register profile.

:class:`RegulatorSim` answers on loopback TCP or on RTU over a pseudo-terminal pair, holds the
profile's registers (datastore: pymodbus ``SimDevice``/``SimData``, PDU addresses), and makes the
pressure follow the setpoint through a first-order lag. ``pressure_sink(bar)`` is called as the
pressure changes, to feed the phantom's chamber. Faults can be injected per function code:
Modbus exceptions, no reply, slow replies, and a busy flag held set.

>>> with RegulatorSim("festo_pgva") as sim:  # doctest: +ELLIPSIS
...     sim.url
'tcp://127.0.0.1:...'
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Self

from pymodbus.constants import ExcCodes
from pymodbus.exceptions import NoSuchIdException
from pymodbus.simulator import DataType, SimData, SimDevice

from drivers.clock import MONOTONIC, Clock
from drivers.regulator.profile import RegulatorProfile, Tables, load_profile
from sim.devices.modbus_server import ModbusServerThread, PtyLink

__all__ = [
    "FaultKind",
    "ModbusServerThread",
    "PtyLink",
    "RegulatorSim",
    "RegulatorSimProcess",
    "SimFault",
    "SimWrite",
    "main",
]

FaultKind = Literal["exception", "no_reply", "slow", "busy"]
_BAD_COMMAND = 32769


@dataclass(frozen=True, kw_only=True)
class SimWrite:
    """A write the simulator received: host ns, function code, PDU address, register values."""

    t_ns: int
    function: int
    address: int
    values: tuple[int, ...]


@dataclass(kw_only=True)
class SimFault:
    """An injected fault on the function codes in ``functions`` (empty: all); ``count`` None = forever."""

    kind: FaultKind
    functions: frozenset[int] = frozenset()
    exception_code: int = 4
    delay_s: float = 0.5
    count: int | None = None


class RegulatorSim:
    """A regulator that speaks ``profile`` on a real Modbus server.

    :param profile: a shipped profile name, a path, or a loaded :class:`RegulatorProfile`.
    :param transport: ``"tcp"`` (loopback) or ``"rtu"`` (pseudo-terminal pair, see :attr:`url`).
    :param time_constant_s: first-order lag of the pressure behind the setpoint (0: instant).
    :param busy_time_s: how long the busy flag (if the profile has one) stays set after a setpoint write.
    :param pressure_sink: called with the pressure in bar, from the server thread, whenever it changes
        (checked at ``sink_rate_hz``).
    """

    def __init__(
        self,
        profile: str | RegulatorProfile = "alicat_pc",
        *,
        transport: Literal["tcp", "rtu"] = "tcp",
        host: str = "127.0.0.1",
        port: int = 0,
        time_constant_s: float = 0.03,
        busy_time_s: float = 0.0,
        pressure_sink: Callable[[float], None] | None = None,
        sink_rate_hz: float = 200.0,
        clock: Clock = MONOTONIC,
    ):
        if not (math.isfinite(time_constant_s) and time_constant_s >= 0):
            raise ValueError(f"RegulatorSim.time_constant_s: expected a number >= 0, got {time_constant_s!r}")
        if not sink_rate_hz > 0:
            raise ValueError(f"RegulatorSim.sink_rate_hz: expected a number > 0, got {sink_rate_hz!r}")
        self.profile = profile if isinstance(profile, RegulatorProfile) else load_profile(profile)
        self.time_constant_s, self.busy_time_s = time_constant_s, busy_time_s
        self.pressure_sink, self.sink_rate_hz, self.clock = pressure_sink, sink_rate_hz, clock
        self.writes: list[SimWrite] = []
        #: host ns of every answered read of the measured-pressure register (what a recording is checked against)
        self.read_times: list[int] = []
        self.requests = 0
        self.mode: Literal["follow", "vent", "hold"] = "follow"
        self.flags: set[str] = set()
        self.faults: list[SimFault] = []
        self.sink_error: BaseException | None = None
        self._lock = threading.Lock()
        self._setpoint = 0.0
        self._p_ref, self._t_ref_ns, self._hold_bar = 0.0, clock.now_ns(), 0.0
        self._busy_until_ns = 0
        self._command_result = 0
        background = (self._sink_loop,) if pressure_sink is not None else ()
        self.server = ModbusServerThread(
            SimDevice(id=0, simdata=self._layout(), action=self._action),
            transport=transport, host=host, port=port, baudrate=self.profile.serial.baudrate, background=background,
        )  # fmt: skip

    # ------------------------------------------------------------------ lifecycle
    @property
    def url(self) -> str:
        return self.server.url

    def start(self) -> Self:
        self.server.start()
        return self

    def stop(self) -> None:
        self.server.stop()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ state
    @property
    def setpoint_bar(self) -> float:
        """The last setpoint written, bar."""
        return self._setpoint

    @property
    def pressure_bar(self) -> float:
        """The output pressure now, bar."""
        with self._lock:
            return self._pressure_at(self.clock.now_ns())

    def inject(self, kind: FaultKind, *, functions: tuple[int, ...] = (), exception_code: int = 4,
               delay_s: float = 0.5, count: int | None = None) -> None:  # fmt: skip
        """Add a fault: ``exception`` (answer ``exception_code``), ``no_reply``, ``slow`` (reply after
        ``delay_s``) or ``busy`` (busy flag held); on ``functions`` (empty: all), ``count`` times."""
        if kind not in ("exception", "no_reply", "slow", "busy"):
            raise ValueError(
                f"RegulatorSim.inject: kind must be exception, no_reply, slow or busy, got {kind!r}"
            )
        with self._lock:
            self.faults.append(SimFault(kind=kind, functions=frozenset(functions), exception_code=exception_code,
                                        delay_s=delay_s, count=count))  # fmt: skip

    def clear_faults(self) -> None:
        with self._lock:
            self.faults.clear()

    # ------------------------------------------------------------------ register layout
    def _blocks(self) -> dict[str, list[tuple[int, int]]]:
        p = self.profile
        table = {3: "h", 4: "i"}
        blocks: dict[str, list[tuple[int, int]]] = {"h": [(p.setpoint.address, p.setpoint.count)], "i": []}
        blocks[table[p.pressure.read_function]].append((p.pressure.address, p.pressure.count))
        if p.status is not None:
            blocks[table[p.status.read_function]].append((p.status.address, p.status.count))
        for c in p.commands:
            blocks["h"].append((c.address, len(c.values)))
            if c.result_address is not None:
                blocks["h"].append((c.result_address, 1))
        if p.tables is Tables.SHARED:
            return {"x": blocks["h"] + blocks["i"]}
        return blocks

    def _layout(self) -> list[SimData] | tuple[list[SimData], list[SimData], list[SimData], list[SimData]]:
        def merged(ranges: list[tuple[int, int]]) -> list[SimData]:
            spans: list[list[int]] = []
            for start, count in sorted(ranges):
                if spans and start <= spans[-1][1]:
                    spans[-1][1] = max(spans[-1][1], start + count)
                else:
                    spans.append([start, start + count])
            return [SimData(a, count=b - a, datatype=DataType.REGISTERS) for a, b in spans] or [
                SimData(65535, datatype=DataType.REGISTERS)  # pymodbus needs a non-empty table
            ]

        blocks = self._blocks()
        if "x" in blocks:
            return merged(blocks["x"])
        bits = [SimData(0, datatype=DataType.BITS)]
        return (bits, list(bits), merged(blocks["h"]), merged(blocks["i"]))

    # ------------------------------------------------------------------ physics
    def _target(self) -> float:
        return {"follow": self._setpoint, "vent": 0.0, "hold": self._hold_bar}[self.mode]

    def _pressure_at(self, t_ns: int) -> float:
        target = self._target()
        if self.time_constant_s == 0:
            return target
        dt = max(0.0, (t_ns - self._t_ref_ns) / 1e9)
        return target + (self._p_ref - target) * math.exp(-dt / self.time_constant_s)

    def _retarget(self, t_ns: int, change: Callable[[], None]) -> None:
        self._p_ref, self._t_ref_ns = self._pressure_at(t_ns), t_ns
        change()

    async def _sink_loop(self) -> None:
        last: float | None = None
        sink = self.pressure_sink
        assert sink is not None
        while True:
            p = self.pressure_bar
            if last is None or abs(p - last) > 1e-9:
                try:
                    sink(p)
                except Exception as exc:  # noqa: BLE001 - kept for the test/lead to inspect
                    self.sink_error = exc
                    return
                last = p
            await asyncio.sleep(1.0 / self.sink_rate_hz)

    # ------------------------------------------------------------------ request handling
    def _take_fault(self, function: int) -> SimFault | None:
        for fault in self.faults:
            if fault.kind != "busy" and (not fault.functions or function in fault.functions):
                if fault.count is not None:
                    fault.count -= 1
                    if fault.count <= 0:
                        self.faults.remove(fault)
                return fault
        return None

    async def _action(self, function: int, start: int, address: int, count: int,
                      registers: list[int], set_values: list[int] | list[bool] | None) -> ExcCodes | None:  # fmt: skip
        if set_values is None and function in (6, 16):
            return None  # the read-back half of a write request
        with self._lock:
            self.requests += 1
            fault = self._take_fault(function)
        if fault is not None:
            if fault.kind == "exception":
                return ExcCodes(fault.exception_code)
            if fault.kind == "no_reply":
                raise NoSuchIdException("injected fault: no reply")  # the server then sends nothing
            await asyncio.sleep(fault.delay_s)
        now = self.clock.now_ns()
        with self._lock:
            if set_values is not None:
                return self._on_write(now, function, address, [int(v) for v in set_values])
            p = self.profile.pressure
            if function == p.read_function and address == p.address:
                self.read_times.append(now)
            self._fill(
                now,
                "x" if self.profile.tables is Tables.SHARED else ("i" if function == 4 else "h"),
                start,
                registers,
            )
        return None

    def _fill(self, now: int, table: str, start: int, registers: list[int]) -> None:
        p, shared = self.profile, table == "x"

        def put(address: int, words: tuple[int, ...] | list[int]) -> None:
            registers[address - start : address - start + len(words)] = list(words)

        in_table = {3: "h", 4: "i"}
        if shared or in_table[p.pressure.read_function] == table:
            put(p.pressure.address, p.pressure.encode_bar(self._pressure_at(now)))
        if p.status is not None and (shared or in_table[p.status.read_function] == table):
            flags = set(self.flags)
            if p.status.busy and (now < self._busy_until_ns or any(f.kind == "busy" for f in self.faults)):
                flags.add(p.status.busy)
            put(p.status.address, p.status.encode(flags))
        if shared or table == "h":
            for c in p.commands:
                if c.result_address is not None:
                    put(c.result_address, [self._command_result])

    def _on_write(self, now: int, function: int, address: int, values: list[int]) -> ExcCodes | None:
        p = self.profile
        sp = p.setpoint
        end = address + len(values)
        self.writes.append(SimWrite(t_ns=now, function=function, address=address, values=tuple(values)))
        if address < sp.address + sp.count and sp.address < end:
            if address > sp.address or end < sp.address + sp.count:
                return ExcCodes.ILLEGAL_ADDRESS  # a multi-register value must be written whole
            bar = sp.decode_bar(values[sp.address - address : sp.address - address + sp.count])
            if (sp.min_bar is not None and bar < sp.min_bar - 1e-9) or (
                sp.max_bar is not None and bar > sp.max_bar + 1e-9
            ):
                return ExcCodes.ILLEGAL_VALUE
            self._retarget(now, lambda: setattr(self, "_setpoint", bar))
            if self.busy_time_s > 0:
                self._busy_until_ns = now + round(self.busy_time_s * 1e9)
            return None
        commands = [c for c in p.commands if c.address == address]
        if commands:
            match = next((c for c in commands if list(c.values) == values), None)
            self._command_result = 0 if match is not None else _BAD_COMMAND
            if match is not None and match.name in ("vent", "resume", "hold"):
                mode = {"vent": "vent", "resume": "follow", "hold": "hold"}[match.name]
                hold = self._pressure_at(now)

                def change() -> None:
                    self.mode, self._hold_bar = mode, hold  # type: ignore[assignment]

                self._retarget(now, change)
        return None


class RegulatorSimProcess:
    """A :class:`RegulatorSim` in a child process, standing in for a separate device.

    Its server threads then do not share this interpreter's GIL with the driver under test, so timing
    measurements see the driver, not the simulator (use it for scheduler timing tests and demos).
    """

    def __init__(
        self, profile: str, *, transport: Literal["tcp", "rtu"] = "tcp", time_constant_s: float = 0.03
    ):
        self.profile, self.transport, self.time_constant_s = str(profile), transport, time_constant_s
        self.url = ""
        self._proc: subprocess.Popen[str] | None = None

    def start(self) -> Self:
        root = str(Path(__file__).resolve().parents[1])
        env = {
            **os.environ,
            "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p),
        }
        args = [
            "--profile",
            self.profile,
            "--transport",
            self.transport,
            "--tau-ms",
            str(self.time_constant_s * 1e3),
        ]
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "sim.devices.regulator", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        )  # fmt: skip
        assert self._proc.stdout is not None
        self.url = self._proc.stdout.readline().strip()
        if not self.url:
            _, err = self._proc.communicate(timeout=10)
            self._proc = None
            raise RuntimeError(f"regulator simulator process did not start: {err.strip().splitlines()[-1:]}")
        return self

    def stop(self) -> None:
        proc, self._proc = self._proc, None
        if proc is not None:
            proc.terminate()
            try:
                proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sim.devices.regulator --profile NAME``: serve until SIGINT/SIGTERM, printing the URL first."""
    parser = argparse.ArgumentParser(prog="python -m sim.devices.regulator", description=main.__doc__)
    parser.add_argument("--profile", required=True, help="shipped profile name or .toml path")
    parser.add_argument("--transport", choices=("tcp", "rtu"), default="tcp")
    parser.add_argument("--port", type=int, default=0, help="TCP port (default: a free one)")
    parser.add_argument("--tau-ms", type=float, default=30.0, help="pressure time constant, ms")
    args = parser.parse_args(argv)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    sim = RegulatorSim(
        args.profile, transport=args.transport, port=args.port, time_constant_s=args.tau_ms / 1e3
    )
    with sim:
        print(sim.url, flush=True)
        while not done.wait(0.5):
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
