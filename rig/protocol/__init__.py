"""Poking protocols: protocol files, the runner, motion and force control, pumping, safety, preflight.

Names are imported on first use (PEP 562), so importing the package stays light and
cannot create import cycles between the bench packages.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "Experiment": "rig.protocol.spec",
    "FieldError": "rig.protocol.spec",
    "ForceControl": "rig.protocol.spec",
    "Hold": "rig.protocol.spec",
    "Motion": "rig.protocol.spec",
    "Protocol": "rig.protocol.spec",
    "ProtocolError": "rig.protocol.spec",
    "PushMode": "rig.protocol.spec",
    "Pumping": "rig.protocol.spec",
    "Shear": "rig.protocol.spec",
    "Trial": "rig.protocol.spec",
    "WaveformKind": "rig.protocol.spec",
    "apply_overrides": "rig.protocol.files",
    "load_protocol": "rig.protocol.files",
    "parse_protocol": "rig.protocol.files",
    "shipped_protocols": "rig.protocol.files",
    "GuardedArm": "rig.protocol.safety",
    "GuardedRegulator": "rig.protocol.safety",
    "SafetyLimits": "rig.protocol.safety",
    "SafetySupervisor": "rig.protocol.safety",
    "SafetyTripError": "rig.protocol.safety",
    "tare_paused": "rig.protocol.safety",
    "Trip": "rig.protocol.safety",
    "TripCause": "rig.protocol.safety",
    "check_protocol_fits": "rig.protocol.preflight",
    "PushResult": "rig.protocol.motion",
    "SessionMotion": "rig.protocol.motion",
    "Tick": "rig.protocol.motion",
    "SessionPump": "rig.protocol.pumping",
    "FaultSchedule": "rig.protocol.fault_schedule",
    "PhaseRecord": "rig.protocol.results",
    "Progress": "rig.protocol.results",
    "SessionResult": "rig.protocol.results",
    "phase_records": "rig.protocol.results",
    "SessionRunner": "rig.protocol.runner",
    "run_protocol": "rig.protocol.run",
}

__all__ = list(_WHERE)


def __getattr__(name: str) -> Any:
    """Import a public name on first use."""
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
