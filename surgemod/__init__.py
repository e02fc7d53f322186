"""SurgeMOD: contact force from video through image-space mode shapes.

The public surface is listed in `__all__` and imported lazily (nothing heavy at import time):

    from surgemod import compute_modes, estimate_forces, load_clip, Roi
    modes = compute_modes(load_clip("natural.mp4"), organ_mask)
    forces = estimate_forces(load_clip("poke.mp4"), modes, Roi(box=(300, 220, 20, 20)))

Image-space convention: u right, v up (v = −flow_y).
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "Clip",
    "load_clip",
    "load_video",
    "load_session",
    "select_span",
    "Roi",
    "ModeBasis",
    "ModeConfig",
    "FlowConfig",
    "FilterConfig",
    "SolveConfig",
    "ModesPipelineConfig",
    "EstimateConfig",
    "ForceResult",
    "compute_modes",
    "estimate_forces",
    "render_texture_video",
    "compare",
    "compare_components",
    "resample_to_frames",
    "EstimatorError",
    "DamagedSessionError",
]

_WHERE = {
    "Clip": "surgemod.clip",
    "load_clip": "surgemod.clip",
    "load_video": "surgemod.clip",
    "load_session": "surgemod.clip",
    "select_span": "surgemod.clip",
    "Roi": "surgemod.masks",
    "ModeBasis": "surgemod.modes",
    "ModeConfig": "surgemod.modes",
    "FlowConfig": "surgemod.flow",
    "FilterConfig": "surgemod.filtering",
    "SolveConfig": "surgemod.solve",
    "ModesPipelineConfig": "surgemod.pipeline",
    "EstimateConfig": "surgemod.pipeline",
    "ForceResult": "surgemod.pipeline",
    "compute_modes": "surgemod.pipeline",
    "estimate_forces": "surgemod.pipeline",
    "render_texture_video": "surgemod.overlay",
    "compare": "surgemod.evaluation.metrics",
    "compare_components": "surgemod.evaluation.metrics",
    "resample_to_frames": "surgemod.evaluation.metrics",
    "EstimatorError": "surgemod.errors",
    "DamagedSessionError": "surgemod.errors",
}


def __getattr__(name: str) -> Any:
    """Import a public name on first use (PEP 562)."""
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'surgemod' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
