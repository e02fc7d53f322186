"""Rest-relative displacement of the organ-mask pixels, frame by frame: flow → filtering → mask.

This is x_t ∈ R^{2N} of estimator.md §1 (u of the N mask pixels, then v; u right, v up, px),
produced lazily so that neither the flow nor x is ever held for the whole clip.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from surgemod.clip import Clip
from surgemod.filtering import FilterConfig, contrast_weight, masked_vector, normalized_convolution
from surgemod.flow import FlowConfig, ToolMask, iter_flow
from surgemod.masks import check_mask

__all__ = ["DisplacementFrame", "iter_displacements"]


@dataclass(frozen=True, kw_only=True, eq=False)
class DisplacementFrame:
    """One frame's filtered, masked displacement.

    :param x: ndarray, shape (2N,), float32, px: u of the mask pixels then v (v up).
    :param reliable_fraction: share of mask pixels that passed the reliability tests.
    :param frame: ndarray, shape (H, W, 3), uint8 RGB: the frame itself (for overlays).
    """

    index: int
    x: np.ndarray
    reliable_fraction: float
    frame: np.ndarray


def iter_displacements(
    clip: Clip,
    mask: np.ndarray,
    *,
    flow: FlowConfig | None = None,
    filtering: FilterConfig | None = None,
    tool_mask: ToolMask | None = None,
    progress: bool = False,
) -> Iterator[DisplacementFrame]:
    """Yield x_t for every frame of the clip (frame 0 is the rest reference, x_0 = 0 up to filtering)."""
    assert clip.frame_hw is not None
    mask = check_mask(mask, clip.frame_hw, what="organ mask")
    filtering = filtering or FilterConfig()
    flat = np.flatnonzero(mask.ravel())
    weight: np.ndarray | None = None
    for ff in iter_flow(clip, config=flow, tool_mask=tool_mask, progress=progress):
        if weight is None:  # the flow lives on the reference grid: weight by the reference contrast
            gray = cv2.cvtColor(ff.frame, cv2.COLOR_RGB2GRAY)
            weight = contrast_weight(gray, sigma_px=filtering.sigma_px, weighting=filtering.weighting)
        certainty = weight * ff.reliable
        uv = normalized_convolution(
            ff.uv(), certainty, sigma_px=filtering.sigma_px, eps_rel=filtering.eps_rel
        )
        yield DisplacementFrame(
            index=ff.index,
            x=masked_vector(uv, flat),
            reliable_fraction=float(ff.reliable.ravel()[flat].mean()),
            frame=ff.frame,
        )
