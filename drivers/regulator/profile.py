"""Register profiles for Modbus pressure regulators: load and check TOML maps into frozen dataclasses.

A profile says where a regulator keeps its setpoint, measured pressure and status word, how the values
are encoded (data type, word order, scaling, unit) and which register writes vent it. Profiles ship
with the package (``drivers/regulator/profiles/*.toml``, loaded by name) or come from a user file.

Register numbers in a profile are written exactly as the device manual prints them, together with
``register_numbering`` (0 or 1) saying how that manual counts. :func:`pdu_address` is the one place
that turns a manual number into the 0-based PDU address that goes on the wire.

>>> profile = load_profile("alicat_pc")
>>> profile.pressure.register, profile.pressure.address
(1203, 1202)
>>> profile.setpoint.encode_bar(0.0)
(0, 0)
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from enum import StrEnum
from importlib import resources
from pathlib import Path
from typing import Any

from drivers.base import DriverError
from drivers.regulator.registers import (
    READ_FUNCTIONS,
    WRITE_FUNCTIONS,
    CommandWrite,
    DataType,
    PressureUnit,
    RegulatorStatus,
    StatusRegister,
    ValueRegister,
    WordOrder,
)

__all__ = [
    "CommandWrite",
    "DataType",
    "PressureUnit",
    "ProfileError",
    "RegulatorProfile",
    "RegulatorStatus",
    "SerialSettings",
    "StatusRegister",
    "Tables",
    "ValueRegister",
    "WordOrder",
    "load_profile",
    "pdu_address",
    "shipped_profiles",
]

PROFILE_PACKAGE = "drivers.regulator.profiles"


class ProfileError(DriverError, ValueError):
    """A register profile is missing, unreadable or inconsistent; names the file, key and expectation."""

    def __init__(self, source: str, key: str, expected: str, got: object = None):
        self.source, self.key, self.expected, self.got = source, key, expected, got
        where = f"{source}: {key}" if key else source
        tail = "" if got is None else f", got {got!r}"
        super().__init__(f"regulator profile {where}: expected {expected}{tail}")


class Tables(StrEnum):
    """Whether holding (FC03) and input (FC04) registers are one table or two on the device."""

    SHARED = "shared"
    SEPARATE = "separate"


def pdu_address(register: int, numbering: int) -> int:
    """The PDU address of manual register ``register`` when the manual counts from ``numbering``.

    >>> pdu_address(1203, 1), pdu_address(4112, 0)
    (1202, 4112)
    """
    return register - numbering


def manual_register(address: int, numbering: int) -> int:
    """The inverse of :func:`pdu_address`: the manual's number for PDU ``address`` (for messages)."""
    return address + numbering


@dataclass(frozen=True, kw_only=True)
class SerialSettings:
    """RTU line settings the device uses by default (a URL may override the baud rate)."""

    baudrate: int = 19200
    parity: str = "N"
    stopbits: int = 1
    bytesize: int = 8


@dataclass(frozen=True, kw_only=True)
class RegulatorProfile:
    """Everything the driver and the simulator need to know about one regulator model."""

    name: str
    source: str
    description: str = ""
    register_numbering: int = 0
    device_id: int = 1
    tables: Tables = Tables.SEPARATE
    tcp_port: int = 502
    serial: SerialSettings = field(default_factory=SerialSettings)
    setpoint: ValueRegister
    pressure: ValueRegister
    status: StatusRegister | None = None
    commands: tuple[CommandWrite, ...] = ()

    def command(self, name: str) -> CommandWrite | None:
        """The command called ``name`` (``"vent"``, ``"resume"``, ``"hold"``), or None."""
        return next((c for c in self.commands if c.name == name), None)

    def describe_register(self, address: int) -> str:
        """``register 1203 (PDU address 1202)`` for messages, using this profile's numbering."""
        return f"register {manual_register(address, self.register_numbering)} (PDU address {address})"


# --------------------------------------------------------------------------- loading


def shipped_profiles() -> list[str]:
    """Names of the profiles shipped with the package."""
    root = resources.files(PROFILE_PACKAGE)
    return sorted(p.name[: -len(".toml")] for p in root.iterdir() if p.name.endswith(".toml"))


def load_profile(name_or_path: str | Path) -> RegulatorProfile:
    """Load a shipped profile by name (``"alicat_pc"``) or a user profile from a ``.toml`` path."""
    text, source = _read_source(name_or_path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(source, "", f"valid TOML ({exc})") from None
    return _parse_profile(data, source)


def _read_source(name_or_path: str | Path) -> tuple[str, str]:
    spec = str(name_or_path)
    looks_like_path = isinstance(name_or_path, Path) or spec.endswith(".toml") or "/" in spec
    if looks_like_path:
        path = Path(spec).expanduser()
        try:
            return path.read_text(encoding="utf-8"), str(path)
        except OSError as exc:
            raise ProfileError(str(path), "", "a readable profile file", exc.strerror or str(exc)) from None
    names = shipped_profiles()
    if spec not in names:
        raise ProfileError(
            spec, "", f"a shipped profile name ({', '.join(names)}) or a path to a .toml file", spec
        )
    res = resources.files(PROFILE_PACKAGE) / f"{spec}.toml"
    return res.read_text(encoding="utf-8"), f"{spec}.toml"


class _Table:
    """Typed, checked access to one TOML table; every error names the file and the dotted key."""

    def __init__(self, source: str, prefix: str, data: Any):
        if not isinstance(data, dict):
            raise ProfileError(source, prefix, "a table", data)
        self.source, self.prefix, self.data = source, prefix, data
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"[{self.prefix}].{name}" if self.prefix else name

    def fail(self, name: str, expected: str, got: object = None) -> ProfileError:
        return ProfileError(self.source, self.key(name), expected, got)

    def get(self, name: str, kind: type | tuple[type, ...], default: Any = ..., what: str = "") -> Any:
        self.used.add(name)
        if name not in self.data:
            if default is ...:
                raise self.fail(name, f"{what or _kind_name(kind)} (key missing)")
            return default
        value = self.data[name]
        if isinstance(value, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,)):
            raise self.fail(name, what or _kind_name(kind), value)
        if not isinstance(value, kind):
            raise self.fail(name, what or _kind_name(kind), value)
        return value

    def choice(self, name: str, allowed: tuple[Any, ...], default: Any = ...) -> Any:
        value = self.get(name, (str, int), default, what=f"one of {', '.join(map(str, allowed))}")
        if value is None and default is None:
            return None
        if value not in allowed:
            raise self.fail(name, f"one of {', '.join(map(str, allowed))}", value)
        return value

    def number(self, name: str, default: Any = ...) -> Any:
        value = self.get(name, (int, float), default, what="a number")
        if value is not None and not math.isfinite(value):
            raise self.fail(name, "a finite number", value)
        return value

    def table(self, name: str, *, required: bool = False) -> _Table:
        """Sub-table ``name``; an empty one when it is absent and not required."""
        value = self.get(name, dict, ... if required else {}, what="a table")
        return _Table(self.source, f"{self.prefix}.{name}" if self.prefix else name, value)

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.fail(unknown[0], f"a known key ({', '.join(sorted(self.used))})", "unknown key")


def _kind_name(kind: type | tuple[type, ...]) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    names = {
        int: "an integer",
        float: "a number",
        str: "a string",
        dict: "a table",
        list: "a list",
        bool: "true/false",
    }
    return " or ".join(names.get(k, k.__name__) for k in kinds)


def _address(t: _Table, name: str, numbering: int) -> tuple[int, int]:
    register = t.get(name, int)
    address = pdu_address(register, numbering)
    if not 0 <= address <= 65535:
        raise t.fail(name, f"a register whose PDU address (register - {numbering}) is 0..65535", register)
    return register, address


def _value_register(t: _Table, numbering: int, *, writable: bool) -> ValueRegister:
    register, address = _address(t, "register", numbering)
    data_type = DataType(t.choice("data_type", tuple(DataType)))
    word_order = WordOrder(t.choice("word_order", tuple(WordOrder), "big"))
    read_function = t.choice("read_function", READ_FUNCTIONS, 3)
    write_function = t.choice("write_function", WRITE_FUNCTIONS, None) if writable else None
    if writable and write_function is None:
        raise t.fail("write_function", "6 or 16 (the setpoint must be writable)")
    if write_function == 6 and data_type.words != 1:
        raise t.fail("write_function", f"16 for a {data_type.value} (FC06 writes one register)", 6)
    unit = PressureUnit(t.choice("unit", tuple(PressureUnit)))
    scale = t.number("scale", 1.0)
    if scale == 0:
        raise t.fail("scale", "a non-zero number", scale)
    offset = t.number("offset", 0.0)
    lo, hi = t.number("min", None), t.number("max", None)
    if lo is not None and hi is not None and lo >= hi:
        raise t.fail("max", f"a value above min = {lo}", hi)
    per = unit.bar_per_unit
    return ValueRegister(
        register=register, address=address, data_type=data_type, word_order=word_order,
        read_function=read_function, write_function=write_function, unit=unit, scale=float(scale),
        offset=float(offset), min_bar=None if lo is None else lo * per, max_bar=None if hi is None else hi * per,
    )  # fmt: skip


def _status_register(t: _Table, numbering: int) -> StatusRegister:
    register, address = _address(t, "register", numbering)
    data_type = DataType(t.choice("data_type", ("uint16", "uint32"), "uint16"))
    word_order = WordOrder(t.choice("word_order", tuple(WordOrder), "big"))
    read_function = t.choice("read_function", READ_FUNCTIONS, 3)
    bits_table = t.table("bits")
    bits: list[tuple[str, int]] = []
    for name in bits_table.data:
        bit = bits_table.get(name, int)
        if not 0 <= bit < 16 * data_type.words:
            raise bits_table.fail(name, f"a bit number 0..{16 * data_type.words - 1}", bit)
        bits.append((name, bit))
    bits_table.finish()
    names = {n for n, _ in bits}
    busy = t.get("busy", str, None)
    if busy is not None and busy not in names:
        raise t.fail("busy", f"the name of a bit in [{t.prefix}.bits] ({', '.join(sorted(names))})", busy)
    faults = t.get("faults", list, [])
    for item in faults:
        if item not in names:
            raise t.fail("faults", f"names of bits in [{t.prefix}.bits] ({', '.join(sorted(names))})", item)
    return StatusRegister(
        register=register, address=address, data_type=data_type, word_order=word_order,
        read_function=read_function, bits=tuple(bits), busy=busy, faults=tuple(faults),
    )  # fmt: skip


def _command(name: str, t: _Table, numbering: int) -> CommandWrite:
    register, address = _address(t, "register", numbering)
    values = t.get("values", list)
    if not values or not all(
        isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 0xFFFF for v in values
    ):
        raise t.fail("values", "a non-empty list of register values 0..65535", values)
    function = t.choice("function", WRITE_FUNCTIONS, 16)
    if function == 6 and len(values) != 1:
        raise t.fail("function", f"16 for {len(values)} values (FC06 writes one register)", 6)
    result_register = t.get("result_register", int, None)
    result_address = None
    if result_register is not None:
        result_register, result_address = _address(t, "result_register", numbering)
    ok = t.get("result_ok", list, [0])
    if not ok or not all(isinstance(v, int) and not isinstance(v, bool) for v in ok):
        raise t.fail("result_ok", "a non-empty list of integer result codes", ok)
    return CommandWrite(
        name=name, register=register, address=address, function=function, values=tuple(values),
        result_register=result_register, result_address=result_address, result_ok=tuple(ok),
    )  # fmt: skip


def _check_overlaps(
    source: str,
    tables: Tables,
    setpoint: ValueRegister,
    pressure: ValueRegister,
    status: StatusRegister | None,
) -> None:
    """Setpoint, pressure and status must not share registers within one table."""

    def table(read_function: int) -> str:
        return "x" if tables is Tables.SHARED else {3: "h", 4: "i"}[read_function]

    spans = [("setpoint", "x" if tables is Tables.SHARED else "h", setpoint.address, setpoint.count),
             ("pressure", table(pressure.read_function), pressure.address, pressure.count)]  # fmt: skip
    if status is not None:
        spans.append(("status", table(status.read_function), status.address, status.count))
    for i, (name_a, tab_a, a, n_a) in enumerate(spans):
        for name_b, tab_b, b, n_b in spans[i + 1 :]:
            if tab_a == tab_b and a < b + n_b and b < a + n_a:
                raise ProfileError(
                    source,
                    f"[{name_b}].register",
                    f"registers not overlapping [{name_a}] (PDU {a}..{a + n_a - 1})",
                    b,
                )


def _parse_profile(data: dict[str, Any], source: str) -> RegulatorProfile:
    top = _Table(source, "", data)
    name = top.get("name", str)
    description = top.get("description", str, "")
    numbering = top.choice("register_numbering", (0, 1))
    device_id = top.get("device_id", int, 1)
    if not 0 <= device_id <= 247:
        raise top.fail("device_id", "a Modbus device id 0..247", device_id)
    tables = Tables(top.choice("tables", tuple(Tables), "separate"))
    tcp, serial_t = top.table("tcp"), top.table("serial")
    port = tcp.get("port", int, 502)
    tcp.finish()
    serial = SerialSettings(
        baudrate=serial_t.get("baudrate", int, 19200),
        parity=serial_t.choice("parity", ("N", "E", "O"), "N"),
        stopbits=serial_t.choice("stopbits", (1, 2), 1),
        bytesize=serial_t.choice("bytesize", (7, 8), 8),
    )
    serial_t.finish()
    sp_t, pr_t = top.table("setpoint", required=True), top.table("pressure", required=True)
    setpoint = _value_register(sp_t, numbering, writable=True)
    sp_t.finish()
    pressure = _value_register(pr_t, numbering, writable=False)
    pr_t.finish()
    status = None
    if "status" in data:
        st_t = top.table("status")
        status = _status_register(st_t, numbering)
        st_t.finish()
    commands: list[CommandWrite] = []
    cmd_t = top.table("commands")
    for cmd_name in cmd_t.data:
        sub = cmd_t.table(cmd_name, required=True)
        commands.append(_command(cmd_name, sub, numbering))
        sub.finish()
    top.finish()
    _check_overlaps(source, tables, setpoint, pressure, status)
    return RegulatorProfile(
        name=name, source=source, description=description, register_numbering=numbering,
        device_id=device_id, tables=tables, tcp_port=port, serial=serial, setpoint=setpoint,
        pressure=pressure, status=status, commands=tuple(commands),
    )  # fmt: skip
