"""Modbus proportional pressure regulators: register profiles, config, driver, waveforms and the pump."""

from drivers.regulator.config import (
    EXCEPTION_NAMES,
    ModbusUrl,
    RegulatorBusyError,
    RegulatorConfig,
    RegulatorFaultError,
    RegulatorModbusError,
    RegulatorTimeoutError,
    RegulatorUrlError,
    parse_modbus_url,
)
from drivers.regulator.driver import (
    ModbusRegulator,
)
from drivers.regulator.polling import (
    PressurePolling,
)
from drivers.regulator.profile import (
    CommandWrite,
    DataType,
    PressureUnit,
    ProfileError,
    RegulatorProfile,
    RegulatorStatus,
    SerialSettings,
    StatusRegister,
    Tables,
    ValueRegister,
    WordOrder,
    load_profile,
    pdu_address,
    shipped_profiles,
)
from drivers.regulator.pump import (
    Pump,
    PumpReport,
    dominant_frequency_hz,
)
from drivers.regulator.registers import (
    READ_FUNCTIONS,
    WRITE_FUNCTIONS,
)
from drivers.regulator.waveform import (
    SetpointChange,
    SineWave,
    SquareWave,
    TableWave,
    Waveform,
    load_table_csv,
)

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
    "ModbusRegulator",
    "PressurePolling",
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
    "Pump",
    "PumpReport",
    "dominant_frequency_hz",
    "READ_FUNCTIONS",
    "WRITE_FUNCTIONS",
    "SetpointChange",
    "SineWave",
    "SquareWave",
    "TableWave",
    "Waveform",
    "load_table_csv",
]
