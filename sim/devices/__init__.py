"""Protocol-level device simulators the real drivers talk to: M8128 box, Elfin controller, Modbus regulator."""

from sim.devices.byte_ports import (
    BytePort,
    PtyPort,
    TcpPort,
)
from sim.devices.elfin import (
    ElfinSimConfig,
    ElfinSimulator,
    FailCode,
)
from sim.devices.elfin_fsm import (
    ElfinController,
    RefusedError,
)
from sim.devices.modbus_server import (
    ModbusServerThread,
    PtyLink,
)
from sim.devices.regulator import (
    FaultKind,
    RegulatorSim,
    RegulatorSimProcess,
    SimFault,
    SimWrite,
)
from sim.devices.sri import (
    SriFaults,
    SriLedger,
    SriSimulator,
    scripted_wrench,
)
from sim.devices.sri_faults import (
    Wrench6,
)

__all__ = [
    "BytePort",
    "PtyPort",
    "TcpPort",
    "ElfinSimConfig",
    "ElfinSimulator",
    "FailCode",
    "ElfinController",
    "RefusedError",
    "ModbusServerThread",
    "PtyLink",
    "FaultKind",
    "RegulatorSim",
    "RegulatorSimProcess",
    "SimFault",
    "SimWrite",
    "SriFaults",
    "SriLedger",
    "SriSimulator",
    "scripted_wrench",
    "Wrench6",
]
