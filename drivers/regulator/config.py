"""Link and limits of a Modbus pressure regulator: URL parsing, the config dataclass, typed errors.

URLs: ``tcp://HOST:PORT`` (port defaults to the profile's) and ``rtu:///dev/ttyUSB0?baud=19200``
(optional ``parity=N|E|O``, ``stopbits=1|2``, ``bytesize=7|8``); both accept ``id=N`` for the device id.

>>> parse_modbus_url("rtu:///dev/ttyUSB0?baud=115200").baudrate
115200
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal
from urllib.parse import parse_qs, urlsplit

from drivers.base import DeviceStateError, DeviceTimeoutError, DriverError

__all__ = [
    "EXCEPTION_NAMES",
    "ModbusUrl",
    "RegulatorBusyError",
    "RegulatorConfig",
    "RegulatorFaultError",
    "RegulatorModbusError",
    "RegulatorTimeoutError",
    "RegulatorUrlError",
    "parse_modbus_url",
]


EXCEPTION_NAMES = {
    1: "illegal function", 2: "illegal data address", 3: "illegal data value", 4: "device failure",
    5: "acknowledge", 6: "device busy", 7: "negative acknowledge", 8: "memory parity error",
    10: "gateway path unavailable", 11: "gateway target failed to respond",
}  # fmt: skip


class RegulatorUrlError(DriverError, ValueError):
    """A Modbus URL that cannot be used."""

    def __init__(self, url: str, problem: str):
        self.url = url
        super().__init__(
            f"bad Modbus URL {url!r}: {problem} (expected tcp://HOST:PORT or rtu:///dev/PORT?baud=19200)"
        )


class RegulatorModbusError(DriverError):
    """The regulator answered a request with a Modbus exception response."""

    def __init__(self, device: str, *, function: int, address: int, exception_code: int, what: str):
        self.function, self.address, self.exception_code = function, address, exception_code
        name = EXCEPTION_NAMES.get(exception_code, "unknown")
        hint = (
            " (check register_numbering and the register numbers in the profile)"
            if exception_code == 2
            else ""
        )
        super().__init__(
            f"{device}: Modbus exception {exception_code} ({name}) to FC{function:02d} {what}{hint}"
        )


class RegulatorTimeoutError(DeviceTimeoutError):
    """The regulator did not answer a request within the timeout, retries included."""

    def __init__(self, device: str, *, function: int, address: int, what: str, timeout_s: float, tries: int):
        self.function, self.address, self.timeout_s = function, address, timeout_s
        super().__init__(
            f"{device}: no reply to FC{function:02d} {what} within {timeout_s} s × {tries} tries "
            "(is the device id right and the regulator powered?)"
        )


class RegulatorBusyError(DeviceStateError):
    """The regulator's busy flag stayed set longer than ``busy_timeout_s``."""


class RegulatorFaultError(DriverError):
    """The status word reports a fault, or a command returned a failure code."""


# --------------------------------------------------------------------------- URL and config


@dataclass(frozen=True, kw_only=True)
class ModbusUrl:
    """A parsed Modbus link: TCP host/port or RTU serial path and line settings (None: profile default)."""

    scheme: Literal["tcp", "rtu"]
    host: str = ""
    port: int | None = None
    path: str = ""
    baudrate: int | None = None
    parity: str | None = None
    stopbits: int | None = None
    bytesize: int | None = None
    device_id: int | None = None


def parse_modbus_url(url: str) -> ModbusUrl:
    """Parse ``tcp://HOST[:PORT][?id=N]`` or ``rtu:///dev/X[?baud=B&parity=P&stopbits=S&bytesize=N&id=N]``."""
    if not isinstance(url, str) or "://" not in url:
        raise RegulatorUrlError(str(url), "no scheme")
    parts = urlsplit(url)
    if parts.scheme not in ("tcp", "rtu"):
        raise RegulatorUrlError(url, f"scheme {parts.scheme!r} is not tcp or rtu")
    query = parse_qs(parts.query, keep_blank_values=True, strict_parsing=False)
    allowed = {"id"} | ({"baud", "parity", "stopbits", "bytesize"} if parts.scheme == "rtu" else set())
    for key in query:
        if key not in allowed:
            raise RegulatorUrlError(url, f"unknown option {key!r} (known: {', '.join(sorted(allowed))})")

    def number(
        key: str, choices: tuple[int, ...] | None = None, lo: int = 1, hi: int = 10_000_000
    ) -> int | None:
        if key not in query:
            return None
        text = query[key][-1]
        if not text.isdigit() or not lo <= int(text) <= hi or (choices and int(text) not in choices):
            allowed_text = "/".join(map(str, choices)) if choices else f"an integer {lo}..{hi}"
            raise RegulatorUrlError(url, f"{key}={text!r} is not {allowed_text}")
        return int(text)

    device_id = number("id", lo=0, hi=247)
    if parts.scheme == "tcp":
        if not parts.hostname:
            raise RegulatorUrlError(url, "no host")
        try:
            port = parts.port
        except ValueError:
            raise RegulatorUrlError(url, "port is not a number 0..65535") from None
        if parts.path not in ("", "/"):
            raise RegulatorUrlError(url, f"unexpected path {parts.path!r} after the host")
        return ModbusUrl(scheme="tcp", host=parts.hostname, port=port, device_id=device_id)
    if parts.netloc or not parts.path:
        raise RegulatorUrlError(url, "expected rtu:///dev/NAME (three slashes, then the serial device path)")
    parity = query.get("parity", [None])[-1]
    if parity is not None and parity.upper() not in ("N", "E", "O"):
        raise RegulatorUrlError(url, f"parity={parity!r} is not N, E or O")
    return ModbusUrl(
        scheme="rtu", path=parts.path, baudrate=number("baud", lo=50), parity=parity and parity.upper(),
        stopbits=number("stopbits", (1, 2)), bytesize=number("bytesize", (7, 8)), device_id=device_id,
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class RegulatorConfig:
    """Configuration of one Modbus regulator.

    :param url: ``tcp://HOST:PORT`` or ``rtu:///dev/X?baud=19200``.
    :param profile: shipped profile name or path to a profile ``.toml``.
    :param max_pressure_bar: hard upper limit; a higher setpoint is refused before it is sent.
    :param min_pressure_bar: lower limit (negative only for vacuum-capable devices).
    :param timeout_s: per-try reply timeout; ``retries`` extra tries before a timeout error.
    :param poll_rate_hz: measured-pressure poll rate (0: no poll thread).
    :param status_every: read the status word every Nth poll (0: never).
    :param max_missed_polls: consecutive failed polls tolerated before the regulator faults and vents.
    :param busy_timeout_s: how long the busy flag may stay set before the regulator faults.
    :param overpressure_margin_bar: measured pressure above ``max_pressure_bar`` + this faults and vents.
    :param reconnect_attempts: reconnects tried when the link drops, ``reconnect_delay_s`` apart.
    :param device_id: Modbus unit id; None: the URL's ``id=`` or the profile's.
    """

    url: str
    profile: str
    max_pressure_bar: float
    min_pressure_bar: float = 0.0
    name: str = "regulator"
    timeout_s: float = 0.1
    retries: int = 1
    poll_rate_hz: float = 50.0
    status_every: int = 5
    max_missed_polls: int = 3
    busy_timeout_s: float = 1.0
    overpressure_margin_bar: float = 0.05
    reconnect_attempts: int = 2
    reconnect_delay_s: float = 0.05
    device_id: int | None = None

    def __post_init__(self) -> None:
        parse_modbus_url(self.url)
        for name in ("max_pressure_bar", "min_pressure_bar", "overpressure_margin_bar"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(
                    f"RegulatorConfig.{name}: expected a finite number, got {getattr(self, name)!r}"
                )
        if not self.max_pressure_bar > self.min_pressure_bar:
            raise ValueError(
                f"RegulatorConfig.max_pressure_bar: expected above min_pressure_bar = {self.min_pressure_bar}, "
                f"got {self.max_pressure_bar!r}"
            )
        positive = {"timeout_s": self.timeout_s, "busy_timeout_s": self.busy_timeout_s}
        non_negative = {
            "poll_rate_hz": self.poll_rate_hz, "retries": self.retries, "status_every": self.status_every,
            "max_missed_polls": self.max_missed_polls, "reconnect_attempts": self.reconnect_attempts,
            "reconnect_delay_s": self.reconnect_delay_s, "overpressure_margin_bar": self.overpressure_margin_bar,
        }  # fmt: skip
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"RegulatorConfig.{name}: expected a number > 0, got {value!r}")
        for name, value in non_negative.items():
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"RegulatorConfig.{name}: expected a number >= 0, got {value!r}")
        if self.device_id is not None and not 0 <= self.device_id <= 247:
            raise ValueError(f"RegulatorConfig.device_id: expected 0..247 or None, got {self.device_id!r}")
