"""Simulated datasets with the paper's experimental design: the plan and its generation.

Names are imported on first use (PEP 562), so importing the package stays light and
cannot create import cycles between the bench packages.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "DATASET_FORMAT": "rig.dataset.generate",
    "ENVIRONMENTS": "rig.dataset.generate",
    "SIZES": "rig.dataset.generate",
    "DatasetConfig": "rig.dataset.generate",
    "DatasetResult": "rig.dataset.generate",
    "Environment": "rig.dataset.generate",
    "SessionSpec": "rig.dataset.generate",
    "dataset_plan": "rig.dataset.generate",
    "generate_dataset": "rig.dataset.generate",
    "make_calibration_bundle": "rig.dataset.generate",
    "organ_polygon_px": "rig.dataset.generate",
    "load_spec_protocol": "rig.dataset.plan",
}

__all__ = list(_WHERE)


def __getattr__(name: str) -> Any:
    """Import a public name on first use."""
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
