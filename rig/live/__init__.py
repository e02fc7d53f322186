"""Live view: a Foxglove WebSocket server fed by the recorder, the live force estimate, and replay.

Names are imported on first use (PEP 562), so importing the package does not load foxglove-sdk.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "DEFAULT_HOST": "rig.live.config",
    "LiveConfig": "rig.live.config",
    "parse_live_address": "rig.live.config",
    "LiveServer": "rig.live.server",
    "LiveServerError": "rig.live.server",
    "FORCE_TOPIC": "rig.live.estimate",
    "LiveEstimate": "rig.live.estimate",
    "LiveTee": "rig.live.estimate",
    "ReplayReport": "rig.live.replay",
    "replay_session": "rig.live.replay",
}

__all__ = list(_WHERE)


def __getattr__(name: str) -> Any:
    """Import a public name on first use."""
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
