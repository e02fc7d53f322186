"""What an evaluation is run with: the settings (:class:`EvaluateConfig`) and one environment's context."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from surgemod.errors import ConfigError
from surgemod.evaluation.groundtruth import (
    CameraModel,
    ToolGeometry,
)
from surgemod.flow import FlowConfig
from surgemod.modes import ModeBasis
from surgemod.robust import RobustConfig
from surgemod.solve import DEFAULT_DEPTH_ROI_SCALE, DEFAULT_RESIDUAL, SolveConfig

__all__ = ["EnvContext", "EvaluateConfig"]


@dataclass(frozen=True, kw_only=True)
class EvaluateConfig:
    """How a dataset is scored.

    :param k: mode bins; ``method``: force estimator (A default); ``max_lag_s``: NCC lag window.
    :param roi_size_mm: side of the ROI square on the tissue surface, mm.
    :param roi_offset_mm: distance of the ROI centre from the contact towards the camera, mm.
    :param settle_s: skip this much of each session's start (the sim slab settles under gravity).
    :param pump_compensation: subtract the free pumping response (pumping sessions only): "pressure" (a
        linear filter of the recorded chamber pressure, fitted on the rest frames; the default: beats vary),
        "template" (the rest frames phase-folded on the nominal pump period) or "none".
    :param paint_tool: replace tool pixels by the reference frame's before the flow.
    :param residual: the solve's residual compliance ρ (:class:`surgemod.solve.SolveConfig`, default 30: the
        directions the natural clip's modes leave out get ρ·s₀² of compliance; 0 is the paper's inverse).
    :param signal_fraction: u or v is scored on a clip only when its projected sensor std is at
        least this fraction of the projected norm's (the report's "all clips" rows keep every clip).
    :param robust: camera motion and highlights removed from the flow (:class:`surgemod.robust.RobustConfig`,
        on by default; ``RobustConfig.off()`` is the ablation).
    :param plots: write the figures; ``only``: evaluate only sessions whose name matches this glob.
    :param depth: RGB-D (:mod:`surgemod.depth`): modes over (u, v, w) from sessions with depth, and the tables
        gain the rows n (the force along the camera ray into the tissue) and norm3; False (default): RGB only,
        the paper's estimator (a dataset without depth refuses ``depth``).
    :param depth_roi_scale: with ``depth``, n from the w of a region this many times the ROI's size
        (:class:`surgemod.solve.SolveConfig`; default 2).
    """

    k: int = 20
    method: str = "A"
    max_lag_s: float = 1.0
    roi_size_mm: float = 8.0
    roi_offset_mm: float = 7.0
    settle_s: float = 0.5
    pump_compensation: str = "pressure"
    paint_tool: bool = True
    residual: float = DEFAULT_RESIDUAL
    signal_fraction: float = 0.1
    flow: FlowConfig = field(default_factory=FlowConfig)
    robust: RobustConfig = field(default_factory=RobustConfig)
    plots: bool = True
    only: str | None = None
    depth: bool = False
    depth_roi_scale: float = DEFAULT_DEPTH_ROI_SCALE

    def __post_init__(self) -> None:
        object.__setattr__(self, "flow", replace(self.flow, paint_tool=self.paint_tool))  # the estimator paints
        self.solve_config()  # validates the method, ρ and the depth ROI's scale
        if not 0 < self.max_lag_s <= 10:
            raise ConfigError("evaluate.max_lag_s", self.max_lag_s, "a window in (0, 10] s")
        if not 1 <= self.roi_size_mm <= 40:
            raise ConfigError("evaluate.roi_size_mm", self.roi_size_mm, "a size in [1, 40] mm")
        if not 0 <= self.roi_offset_mm <= 30:
            raise ConfigError("evaluate.roi_offset_mm", self.roi_offset_mm, "a distance in [0, 30] mm")
        if not 0 <= self.settle_s <= 5:
            raise ConfigError("evaluate.settle_s", self.settle_s, "a time in [0, 5] s")
        if not 0 <= self.signal_fraction < 1:
            raise ConfigError("evaluate.signal_fraction", self.signal_fraction, "a fraction in [0, 1)")
        if self.pump_compensation not in ("pressure", "template", "none"):
            raise ConfigError("evaluate.pump_compensation", self.pump_compensation, "one of pressure, template, none")

    def solve_config(self) -> SolveConfig:
        """The force solve this evaluation runs."""
        return SolveConfig(method=self.method, residual=self.residual, depth_roi_scale=self.depth_roi_scale)  # type: ignore[arg-type]


@dataclass(frozen=True, kw_only=True, eq=False)
class EnvContext:
    """One environment of a dataset: calibration, camera, organ mask, surface height and modes."""

    name: str
    bundle: Any
    camera: CameraModel
    mask: np.ndarray
    surface_z_m: float
    tool: ToolGeometry
    modes: ModeBasis | None = None
