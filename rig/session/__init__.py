"""Reading sessions back: the reader and alignment, inspect, doctor, the catalogue and session metadata.

Names are imported on first use (PEP 562), so importing the package stays light and
cannot create import cycles between the bench packages.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "Stream": "rig.session.reader",
    "Event": "rig.session.reader",
    "Aligned": "rig.session.reader",
    "SessionReader": "rig.session.reader",
    "load_json": "rig.session.reader",
    "TopicSummary": "rig.session.inspect",
    "SessionInfo": "rig.session.inspect",
    "inspect_session": "rig.session.inspect",
    "Thresholds": "rig.session.doctor",
    "StreamQuality": "rig.session.doctor",
    "Report": "rig.session.doctor",
    "diagnose": "rig.session.doctor",
    "save_sidecar": "rig.session.doctor",
    "SessionEntry": "rig.session.catalogue",
    "filter_sessions": "rig.session.catalogue",
    "format_table": "rig.session.catalogue",
    "parse_where": "rig.session.catalogue",
    "read_entry": "rig.session.catalogue",
    "scan_sessions": "rig.session.catalogue",
    "attach_session_files": "rig.session.metadata",
    "package_versions": "rig.session.metadata",
    "session_metadata": "rig.session.metadata",
}

__all__ = list(_WHERE)


def __getattr__(name: str) -> Any:
    """Import a public name on first use."""
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
