"""Proportional pressure regulator over Modbus TCP or RTU: a protocol engine driven by a register profile.

The profile (:mod:`drivers.regulator.profile`) says where the setpoint, pressure and status live; this
module moves them over a pymodbus 3.x sync client. Every setpoint write is emitted as a
``PressureSample(kind="setpoint")`` stamped with the host time the request went out; a poll thread
emits ``PressureSample(kind="measured")`` at ``poll_rate_hz``. A setpoint above ``max_pressure_bar``
is refused before anything is sent (:class:`~drivers.base.SafetyError`); ``stop()`` and every fault
vent the regulator.

URLs: ``tcp://HOST:PORT`` (port defaults to the profile's) and ``rtu:///dev/ttyUSB0?baud=19200``
(optional ``parity=N|E|O``, ``stopbits=1|2``, ``bytesize=7|8``); both accept ``id=N`` for the device id.

>>> parse_modbus_url("rtu:///dev/ttyUSB0?baud=115200").baudrate
115200
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from pymodbus.client import ModbusSerialClient, ModbusTcpClient
from pymodbus.exceptions import ConnectionException, ModbusException, ModbusIOException

from drivers.base import (
    DeviceConnectionError,
    DeviceEvent,
    DeviceStateError,
    DeviceStatus,
    DriverError,
    PressureRegulator,
    PressureSample,
    SafetyError,
)
from drivers.clock import MONOTONIC, Clock
from drivers.regulator.config import (
    ModbusUrl,
    RegulatorBusyError,
    RegulatorConfig,
    RegulatorFaultError,
    RegulatorModbusError,
    RegulatorTimeoutError,
    RegulatorUrlError,
    parse_modbus_url,
)
from drivers.regulator.polling import PressurePolling
from drivers.regulator.profile import CommandWrite, RegulatorProfile, RegulatorStatus, load_profile
from drivers.threads import join_started

__all__ = [
    "ModbusRegulator",
    "ModbusUrl",
    "RegulatorBusyError",
    "RegulatorConfig",
    "RegulatorFaultError",
    "RegulatorModbusError",
    "RegulatorTimeoutError",
    "RegulatorUrlError",
    "parse_modbus_url",
]

# pymodbus logs every timeout at ERROR; without a handler Python would print those to stderr.
logging.getLogger("pymodbus").addHandler(logging.NullHandler())


@dataclass(frozen=True)
class _Request:
    function: int
    address: int
    what: str
    count: int = 1
    values: tuple[int, ...] = ()


# --------------------------------------------------------------------------- driver


class ModbusRegulator(PressurePolling, PressureRegulator):
    """A pressure regulator on a Modbus link, described by a register profile.

    Use :meth:`set_pressure` for setpoints, :meth:`read_pressure` / :meth:`read_status` for one-off
    reads (the poll thread started by :meth:`start` streams the pressure), :meth:`vent` to exhaust.
    A scheduler that needs a write on time calls :meth:`announce_write` ahead of the deadline (the
    poller then starts no read in the quiet time before it) and holds :meth:`reserve_bus` just before
    the deadline, so that no poll is on the wire when it comes.

    :param config: link, limits and timing.
    :param profile: the register profile; loaded from ``config.profile`` when not given.
    :param clock: host clock for time stamps and poll deadlines.
    """

    def __init__(
        self, config: RegulatorConfig, *, profile: RegulatorProfile | None = None, clock: Clock = MONOTONIC
    ):
        super().__init__(config.name)
        self.config = config
        self.profile = profile if profile is not None else load_profile(config.profile)
        self.url = parse_modbus_url(config.url)
        self.clock = clock
        self.device_id = config.device_id if config.device_id is not None else (
            self.url.device_id if self.url.device_id is not None else self.profile.device_id
        )  # fmt: skip
        self._client: ModbusTcpClient | ModbusSerialClient | None = None
        self._bus = threading.RLock()
        self._poll_thread: threading.Thread | None = None
        self._poll_stop = threading.Event()
        self._error: BaseException | None = None
        self._vented = True
        self._seq_setpoint = 0
        self._seq_measured = 0
        self._seq_event = 0
        self._busy_since_ns: int | None = None
        self._write_cv = threading.Condition()
        self._write_due_ns: int | None = None
        self._quiet_ns = 0

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, {self.config.url}, {self.profile.name})"

    def __str__(self) -> str:
        return f"{self.name} ({self.profile.name} at {self.config.url})"

    @property
    def max_pressure_bar(self) -> float:
        """The configured hard maximum setpoint, bar."""
        return self.config.max_pressure_bar

    @property
    def min_pressure_bar(self) -> float:
        """The configured lower setpoint limit, bar."""
        return self.config.min_pressure_bar

    @property
    def connected(self) -> bool:
        """Whether a link is open (so that a vent can be sent)."""
        return self._client is not None

    @property
    def error(self) -> BaseException | None:
        """The fault that stopped the poll thread, if any."""
        return self._error

    # ------------------------------------------------------------------ lifecycle
    def connect(self) -> None:
        if self._client is not None:
            return
        cfg, url, line = self.config, self.url, self.profile.serial
        client: ModbusTcpClient | ModbusSerialClient
        if url.scheme == "tcp":
            client = ModbusTcpClient(
                url.host, port=url.port or self.profile.tcp_port, timeout=cfg.timeout_s, retries=cfg.retries
            )
        else:
            client = ModbusSerialClient(
                url.path, baudrate=url.baudrate or line.baudrate, parity=url.parity or line.parity,
                stopbits=url.stopbits or line.stopbits, bytesize=url.bytesize or line.bytesize,
                timeout=cfg.timeout_s, retries=cfg.retries,
            )  # fmt: skip
        if not client.connect():
            client.close()
            raise DeviceConnectionError(
                f"{self}: cannot connect to {cfg.url} (is the regulator powered and the address right?)"
            )
        self._client = client
        self._error = None
        self.status = DeviceStatus.CONNECTED

    def configure(self) -> None:
        """Cancel a hold left from an earlier run and check that the profile's registers answer."""
        self._require(DeviceStatus.CONNECTED, DeviceStatus.CONFIGURED)
        try:
            resume = self.profile.command("resume")
            if resume is not None:
                self._run_command(resume)
            self.read_pressure()
            if self.profile.status is not None:
                self._check_status(self.read_status())
        except DriverError:
            self._vent_quietly()
            raise
        self._vented = False
        self.status = DeviceStatus.CONFIGURED

    def start(self) -> None:
        super().start()
        if self.config.poll_rate_hz > 0:
            self._poll_stop.clear()
            self._poll_thread = threading.Thread(
                target=self._poll_loop, name=f"{self.name}:poll", daemon=True
            )
            self._poll_thread.start()

    def stop(self) -> None:
        """Stop polling and vent (raises when the vent could not be sent)."""
        self._stop_polling()
        super().stop()
        if self._client is not None:
            self.vent()

    def close(self) -> None:
        self._stop_polling()
        if self._client is not None:
            if not self._vented:
                self._vent_quietly()
            self._client.close()
            self._client = None
        self.status = DeviceStatus.CLOSED

    # ------------------------------------------------------------------ commands
    def set_pressure(self, pressure_bar: float) -> None:
        """Write a setpoint in bar; refused (SafetyError, nothing sent) outside the configured limits."""
        words = self._encode_checked(pressure_bar)
        if self._error is not None:
            raise DeviceStateError(f"{self}: stopped after a fault ({self._error}); reconnect to go on")
        self._require(DeviceStatus.CONNECTED, DeviceStatus.CONFIGURED, DeviceStatus.RUNNING)
        try:
            with self._bus:
                if self._vented and (resume := self.profile.command("resume")) is not None:
                    self._run_command(resume)
                self._write_setpoint(pressure_bar, words)
                self._vented = False
        except DriverError as exc:
            self._event("setpoint_failed", str(exc))
            self._vent_quietly()
            raise

    def vent(self) -> None:
        """Write setpoint 0 and run the profile's vent command; raises the first failure after trying both."""
        errors: list[DriverError] = []
        with self._bus:
            try:
                self._write_setpoint(0.0, self.profile.setpoint.encode_bar(0.0))
            except DriverError as exc:
                errors.append(exc)
            command = self.profile.command("vent")
            if command is not None:
                try:
                    self._run_command(command)
                except DriverError as exc:
                    errors.append(exc)
            self._vented = True
        if errors:
            self._event("vent_failed", str(errors[0]))
            raise errors[0]
        self._event("vent", "setpoint 0" + (" + vent command" if command else ""))

    def read_pressure(self) -> float:
        """The measured output pressure in bar (one Modbus read)."""
        reg = self.profile.pressure
        what = f"read of the pressure, {self.profile.describe_register(reg.address)}"
        words, _ = self._execute(_Request(reg.read_function, reg.address, what, count=reg.count))
        return reg.decode_bar(words)

    def read_status(self) -> RegulatorStatus:
        """The decoded status word; DeviceStateError when the profile has none."""
        reg = self.profile.status
        if reg is None:
            raise DeviceStateError(f"{self}: profile {self.profile.name} defines no status register")
        what = f"read of the status, {self.profile.describe_register(reg.address)}"
        words, _ = self._execute(_Request(reg.read_function, reg.address, what, count=reg.count))
        return reg.decode(words)

    def announce_write(self, deadline_ns: int | None, *, quiet_s: float = 0.03) -> None:
        """A timed write is due at ``deadline_ns`` (host ns; None: no more): until it has been written,
        the poller starts no read within ``quiet_s`` before it and polls right after it instead."""
        with self._write_cv:
            self._write_due_ns = deadline_ns
            self._quiet_ns = round(quiet_s * 1e9)
            self._write_cv.notify_all()

    @contextmanager
    def reserve_bus(self) -> Iterator[None]:
        """Hold the link: polls wait until the block ends (the calling thread may still use it)."""
        with self._bus:
            yield

    # ------------------------------------------------------------------ internals
    def _encode_checked(self, pressure_bar: float) -> tuple[int, ...]:
        cfg, reg = self.config, self.profile.setpoint
        if not isinstance(pressure_bar, int | float) or not math.isfinite(pressure_bar):
            raise SafetyError(f"{self}: setpoint {pressure_bar!r} refused: not a finite number of bar")
        if pressure_bar > cfg.max_pressure_bar:
            raise SafetyError(
                f"{self}: setpoint {pressure_bar:g} bar refused: above max_pressure_bar = {cfg.max_pressure_bar:g} bar"
            )
        if pressure_bar < cfg.min_pressure_bar:
            raise SafetyError(
                f"{self}: setpoint {pressure_bar:g} bar refused: below min_pressure_bar = {cfg.min_pressure_bar:g} bar"
            )
        for bound, above in ((reg.max_bar, True), (reg.min_bar, False)):
            if bound is not None and (pressure_bar > bound if above else pressure_bar < bound):
                side = "above" if above else "below"
                raise SafetyError(
                    f"{self}: setpoint {pressure_bar:g} bar refused: {side} the device range limit {bound:g} bar ({self.profile.name})"
                )
        try:
            return reg.encode_bar(pressure_bar)
        except ValueError as exc:
            raise SafetyError(f"{self}: setpoint refused: {exc}") from None

    def _write_setpoint(self, pressure_bar: float, words: tuple[int, ...]) -> None:
        reg = self.profile.setpoint
        assert reg.write_function is not None  # guaranteed by the profile loader
        what = f"write of setpoint {pressure_bar:g} bar, {self.profile.describe_register(reg.address)}"
        _, t_ns = self._execute(
            _Request(reg.write_function, reg.address, what, count=reg.count, values=words)
        )
        with self._write_cv:
            if self._write_due_ns is not None and self._write_due_ns <= t_ns + self._quiet_ns:
                self._write_due_ns = None
                self._write_cv.notify_all()
        self._emit(
            PressureSample(
                t_device_ns=t_ns,
                t_host_ns=t_ns,
                seq=self._seq_setpoint,
                pressure_bar=float(pressure_bar),
                kind="setpoint",
            )
        )
        self._seq_setpoint += 1

    def _run_command(self, command: CommandWrite) -> None:
        what = f"write of command {command.name} {list(command.values)}, {self.profile.describe_register(command.address)}"
        self._execute(
            _Request(
                command.function, command.address, what, count=len(command.values), values=command.values
            )
        )
        if command.result_address is not None:
            what = (
                f"read of the {command.name} result, {self.profile.describe_register(command.result_address)}"
            )
            (code,), _ = self._execute(_Request(3, command.result_address, what))
            if code not in command.result_ok:
                raise RegulatorFaultError(
                    f"{self}: command {command.name} returned result code {code} (ok: {list(command.result_ok)})"
                )

    def _execute(self, req: _Request) -> tuple[list[int], int]:
        """Send one request (reconnecting when the link dropped); returns the registers and the send time."""
        with self._bus:
            client = self._client
            if client is None:
                raise DeviceStateError(f"{self}: not connected (call connect() first)")
            cfg = self.config
            last: str = ""
            for attempt in range(cfg.reconnect_attempts + 1):
                if attempt:
                    self._event("reconnect", f"attempt {attempt} after: {last}")
                    time.sleep(cfg.reconnect_delay_s)
                t_send = self.clock.now_ns()
                try:
                    response = self._call(client, req)
                except ConnectionException as exc:
                    client.close()
                    last = str(exc)
                    continue
                except ModbusIOException:
                    client.close()  # drop any late reply with the socket; the next call reconnects
                    raise RegulatorTimeoutError(
                        str(self), function=req.function, address=req.address, what=req.what,
                        timeout_s=cfg.timeout_s, tries=cfg.retries + 1,
                    ) from None  # fmt: skip
                except ModbusException as exc:
                    client.close()
                    raise DeviceConnectionError(f"{self}: {req.what} failed: {exc}") from None
                if response.isError():
                    raise RegulatorModbusError(
                        str(self), function=req.function, address=req.address,
                        exception_code=int(getattr(response, "exception_code", -1)), what=req.what,
                    )  # fmt: skip
                return list(getattr(response, "registers", None) or []), t_send
            raise DeviceConnectionError(
                f"{self}: link to {cfg.url} lost and {cfg.reconnect_attempts} reconnects failed ({last})"
            )

    def _call(self, client: Any, req: _Request) -> Any:
        dev = self.device_id
        if req.function == 3:
            return client.read_holding_registers(req.address, count=req.count, device_id=dev)
        if req.function == 4:
            return client.read_input_registers(req.address, count=req.count, device_id=dev)
        if req.function == 6:
            return client.write_register(req.address, req.values[0], device_id=dev)
        return client.write_registers(req.address, list(req.values), device_id=dev)

    def _event(self, kind: str, detail: str) -> None:
        t = self.clock.now_ns()
        self._emit(DeviceEvent(t_device_ns=t, t_host_ns=t, seq=self._seq_event, kind=kind, detail=detail))
        self._seq_event += 1

    def _vent_quietly(self) -> DriverError | None:
        try:
            self.vent()
        except DriverError as exc:
            return exc
        return None

    def _stop_polling(self) -> None:
        thread = self._poll_thread
        if thread is not None:
            self._poll_stop.set()
            with self._write_cv:
                self._write_cv.notify_all()
            join_started(thread, 5.0)
            self._poll_thread = None





    def _fault(self, exc: BaseException) -> None:
        self._error = exc
        self._event("error", str(exc))
        self._vent_quietly()
