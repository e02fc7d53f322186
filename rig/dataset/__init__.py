"""Simulated datasets with the paper's experimental design: the plan, sweeps, generation, manifest, hashes.

Names are imported on first use (PEP 562), so importing the package stays light and
cannot create import cycles between the bench packages.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "DATASET_FORMAT": "rig.dataset.manifest",
    "result_view": "rig.dataset.manifest",
    "ENVIRONMENTS": "rig.dataset.plan",
    "SIZES": "rig.dataset.plan",
    "DatasetConfig": "rig.dataset.plan",
    "Environment": "rig.dataset.plan",
    "SessionSpec": "rig.dataset.plan",
    "dataset_plan": "rig.dataset.plan",
    "load_spec_protocol": "rig.dataset.plan",
    "DatasetResult": "rig.dataset.generate",
    "SIM_EPOCH_UTC_NS": "rig.dataset.generate",
    "generate_dataset": "rig.dataset.generate",
    "make_calibration_bundle": "rig.dataset.environment",
    "organ_polygon_px": "rig.dataset.environment",
    "Sweep": "rig.dataset.sweep",
    "parse_sweep": "rig.dataset.sweep",
}

__all__ = list(_WHERE)


def __getattr__(name: str) -> Any:
    """Import a public name on first use."""
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
