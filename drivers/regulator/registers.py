"""Register layouts of a Modbus pressure regulator: data types, word order, units and their codecs.

A :class:`ValueRegister` turns a pressure in bar into register words and back (value in its unit =
raw × scale + offset); a :class:`StatusRegister` decodes named flag bits. Both are pure and know only
PDU addresses: numbering conventions are resolved when a profile is loaded
(:mod:`drivers.regulator.profile`).

>>> ValueRegister(register=0, address=0, data_type=DataType.FLOAT32).encode_bar(0.15)
(15897, 39322)
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import StrEnum

__all__ = [
    "READ_FUNCTIONS",
    "WRITE_FUNCTIONS",
    "CommandWrite",
    "DataType",
    "PressureUnit",
    "RegulatorStatus",
    "StatusRegister",
    "ValueRegister",
    "WordOrder",
]

READ_FUNCTIONS = (3, 4)
WRITE_FUNCTIONS = (6, 16)


class DataType(StrEnum):
    """How a value is laid out in 16-bit registers."""

    INT16 = "int16"
    UINT16 = "uint16"
    INT32 = "int32"
    UINT32 = "uint32"
    FLOAT32 = "float32"

    @property
    def words(self) -> int:
        """Number of 16-bit registers one value takes."""
        return 1 if self in (DataType.INT16, DataType.UINT16) else 2

    @property
    def struct_code(self) -> str:
        return {"int16": "h", "uint16": "H", "int32": "i", "uint32": "I", "float32": "f"}[self.value]


class WordOrder(StrEnum):
    """Order of the 16-bit words of a 32-bit value (bytes inside a word are always big-endian)."""

    BIG = "big"  # high word first (Modbus convention, Alicat)
    LITTLE = "little"  # low word first ("word swapped")


class PressureUnit(StrEnum):
    """Engineering units a register value may be in."""

    BAR = "bar"
    MBAR = "mbar"
    PSI = "psi"
    KPA = "kPa"
    PA = "Pa"

    @property
    def bar_per_unit(self) -> float:
        return {"bar": 1.0, "mbar": 1e-3, "psi": 0.0689475729316836, "kPa": 0.01, "Pa": 1e-5}[self.value]


def _encode_raw(raw: int | float, data_type: DataType, word_order: WordOrder) -> tuple[int, ...]:
    data = struct.pack(f">{data_type.struct_code}", raw)
    words = [int.from_bytes(data[i : i + 2], "big") for i in range(0, len(data), 2)]
    if word_order is WordOrder.LITTLE:
        words.reverse()
    return tuple(words)


def _decode_raw(
    words: tuple[int, ...] | list[int], data_type: DataType, word_order: WordOrder
) -> int | float:
    if len(words) != data_type.words:
        raise ValueError(f"{data_type.value} needs {data_type.words} registers, got {len(words)}")
    ordered = list(words)
    if word_order is WordOrder.LITTLE:
        ordered.reverse()
    data = b"".join(int(w).to_bytes(2, "big") for w in ordered)
    return struct.unpack(f">{data_type.struct_code}", data)[0]


@dataclass(frozen=True, kw_only=True)
class ValueRegister:
    """A pressure value in one or two registers: value in ``unit`` = raw × ``scale`` + ``offset``.

    :param register: the register number as the manual prints it; ``address`` is its PDU address.
    :param read_function: 3 (holding) or 4 (input); ``write_function`` 6, 16 or None (read-only).
    :param min_bar: lowest value the device accepts, bar (None: not stated); ``max_bar`` likewise.
    """

    register: int
    address: int
    data_type: DataType
    word_order: WordOrder = WordOrder.BIG
    read_function: int = 3
    write_function: int | None = None
    unit: PressureUnit = PressureUnit.BAR
    scale: float = 1.0
    offset: float = 0.0
    min_bar: float | None = None
    max_bar: float | None = None

    @property
    def count(self) -> int:
        """Registers this value spans."""
        return self.data_type.words

    def encode_bar(self, pressure_bar: float) -> tuple[int, ...]:
        """Register words for ``pressure_bar``; ValueError when the data type cannot hold it."""
        value = (pressure_bar / self.unit.bar_per_unit - self.offset) / self.scale
        if self.data_type is DataType.FLOAT32:
            return _encode_raw(float(value), self.data_type, self.word_order)
        raw = round(value)
        bits = 16 * self.data_type.words
        lo, hi = (
            (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if self.data_type.value[0] == "i" else (0, 2**bits - 1)
        )
        if not lo <= raw <= hi:
            raise ValueError(
                f"{pressure_bar} bar is raw {raw}, outside {self.data_type.value} range {lo}..{hi}"
            )
        return _encode_raw(raw, self.data_type, self.word_order)

    def decode_bar(self, words: tuple[int, ...] | list[int]) -> float:
        """The pressure in bar held in ``words`` (as read from ``address`` onwards)."""
        raw = _decode_raw(words, self.data_type, self.word_order)
        return (float(raw) * self.scale + self.offset) * self.unit.bar_per_unit


@dataclass(frozen=True, kw_only=True)
class RegulatorStatus:
    """A decoded status word: the raw value, the named flags that are set, busy and fault flags."""

    raw: int
    flags: frozenset[str]
    busy: bool = False
    faults: tuple[str, ...] = ()


@dataclass(frozen=True, kw_only=True)
class StatusRegister:
    """A status word of named bits; ``busy`` names the busy flag, ``faults`` the flags that mean stop."""

    register: int
    address: int
    data_type: DataType = DataType.UINT16
    word_order: WordOrder = WordOrder.BIG
    read_function: int = 3
    bits: tuple[tuple[str, int], ...] = ()
    busy: str | None = None
    faults: tuple[str, ...] = ()

    @property
    def count(self) -> int:
        return self.data_type.words

    def bit(self, name: str) -> int:
        """Bit number of flag ``name``."""
        return dict(self.bits)[name]

    def decode(self, words: tuple[int, ...] | list[int]) -> RegulatorStatus:
        """Decode the status word read from ``address``."""
        raw = int(_decode_raw(words, self.data_type, self.word_order))
        flags = frozenset(name for name, bit in self.bits if raw >> bit & 1)
        return RegulatorStatus(
            raw=raw,
            flags=flags,
            busy=self.busy in flags,
            faults=tuple(name for name in self.faults if name in flags),
        )

    def encode(self, flags: set[str] | frozenset[str]) -> tuple[int, ...]:
        """Register words with the named flags set (for simulators)."""
        raw = sum(1 << bit for name, bit in self.bits if name in flags)
        return _encode_raw(raw, self.data_type, self.word_order)


@dataclass(frozen=True, kw_only=True)
class CommandWrite:
    """A register write that makes the device do something (vent, hold, resume).

    :param result_address: PDU address read back after the write for a result code (None: no check);
        the write succeeded when that code is in ``result_ok``.
    """

    name: str
    register: int
    address: int
    function: int
    values: tuple[int, ...]
    result_register: int | None = None
    result_address: int | None = None
    result_ok: tuple[int, ...] = (0,)
