"""Scoring the estimator against the F/T sensor: ground truth, metrics, per-session scoring, reports.

Names are imported on first use (PEP 562), so importing the package stays light and
cannot create import cycles between the bench packages.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "ForceMetrics": "surgemod.evaluation.metrics",
    "zscore": "surgemod.evaluation.metrics",
    "ncc_lags": "surgemod.evaluation.metrics",
    "compare": "surgemod.evaluation.metrics",
    "compare_components": "surgemod.evaluation.metrics",
    "resample_to_frames": "surgemod.evaluation.metrics",
    "MetricsError": "surgemod.evaluation.metrics",
    "CameraModel": "surgemod.evaluation.groundtruth",
    "SessionStreams": "surgemod.evaluation.groundtruth",
    "ToolGeometry": "surgemod.evaluation.groundtruth",
    "read_streams": "surgemod.evaluation.groundtruth",
    "sensor_image_force": "surgemod.evaluation.groundtruth",
    "tool_masks": "surgemod.evaluation.groundtruth",
    "EvaluateConfig": "surgemod.evaluation.scoring",
    "ClipScore": "surgemod.evaluation.scoring",
    "ContactGroup": "surgemod.evaluation.scoring",
    "ControlScore": "surgemod.evaluation.scoring",
    "EnvContext": "surgemod.evaluation.scoring",
    "groups": "surgemod.evaluation.scoring",
    "pump_template": "surgemod.evaluation.scoring",
    "score_session": "surgemod.evaluation.scoring",
    "score_control": "surgemod.evaluation.scoring",
    "texture_frames": "surgemod.evaluation.scoring",
    "signal_ratios": "surgemod.evaluation.scoring",
    "Evaluation": "surgemod.evaluation.evaluate",
    "evaluate_dataset": "surgemod.evaluation.evaluate",
    "load_manifest": "surgemod.evaluation.evaluate",
    "COMPONENTS": "surgemod.evaluation.report",
    "METRICS": "surgemod.evaluation.report",
    "PAPER_CC": "surgemod.evaluation.report",
    "environment_table": "surgemod.evaluation.report",
    "has_signal": "surgemod.evaluation.report",
    "left_out": "surgemod.evaluation.report",
    "overall_table": "surgemod.evaluation.report",
    "paper_comparison": "surgemod.evaluation.report",
    "render_markdown": "surgemod.evaluation.report",
    "summarise": "surgemod.evaluation.report",
    "write_report": "surgemod.evaluation.report",
    "clip_textures": "surgemod.evaluation.figures",
    "read_series": "surgemod.evaluation.figures",
    "phase_spans": "surgemod.evaluation.figures",
    "write_figures": "surgemod.evaluation.figures",
}

__all__ = list(_WHERE)


def __getattr__(name: str) -> Any:
    """Import a public name on first use."""
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
