"""Amplitude weighting of the flow: local-contrast-weighted normalised convolution, then the organ mask.

estimator.md §2: w = sqrt(G_σ*(I²) − (G_σ*I)²) (local contrast of the reference frame, where the
flow lives), certainty c = w · reliable, ũ = G_σ*(c·u) / (G_σ*c + ε). Unreliable pixels (failed
forward–backward test, under the tool) are filled from their reliable neighbours. The flow is
never min–max scaled: that would destroy its sign and its zero.

The masked displacement vector x ∈ R^{2N} stacks u of the N mask pixels (row-major order), then v
(u right, v up, px).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from surgemod.errors import ConfigError

__all__ = [
    "FilterConfig",
    "contrast_weight",
    "normalized_convolution",
    "masked_vector",
    "unmask",
    "Weighting",
]

Weighting = Literal["contrast", "gradient", "none"]


@dataclass(frozen=True, kw_only=True)
class FilterConfig:
    """Filtering parameters.

    :param weighting: "contrast" (local standard deviation, default), "gradient" (squared gradient
        magnitude, smoothed) or "none" (plain normalised convolution with the reliability only).
    :param sigma_px: Gaussian σ of the normalised convolution and of the contrast window, px (2–4).
    :param eps_rel: ε as a fraction of the mean smoothed certainty (guards division where c ≈ 0).
    :param depth_sigma_px: the same for w, the depth component of an RGB-D clip (:mod:`surgemod.depth`).
        Wider smoothing does not pay, although the depth noise is far above the flow's: it spreads the
        indentation's bowl (8 px took CC of n on the paper-size ex-vivo clips from 0.77 to 0.72).
    :param depth_reference_frames: how many of the clip's first frames are averaged into the reference
        depth Z_0 of w. A single frame's range noise would stay in every w as one fixed pattern, which the
        modes turn into a constant offset of n (ex-vivo, 0.5 mm noise: n at rest −0.047 against +0.051
        at the push's peak, and CC of |(u, v, n)| 0.34); 15 frames (0.5 s at 30 fps) took it to 0.875
        and CC of n from 0.76 to 0.87.
        The clip's first frames are its rest reference, as frame 0 is for the flow.
    """

    weighting: Weighting = "contrast"
    sigma_px: float = 3.0
    eps_rel: float = 1e-3
    depth_sigma_px: float = 3.0
    depth_reference_frames: int = 15

    def __post_init__(self) -> None:
        if self.weighting not in ("contrast", "gradient", "none"):
            raise ConfigError("filter.weighting", self.weighting, "one of contrast, gradient, none")
        if not (0 < self.sigma_px <= 50):
            raise ConfigError("filter.sigma_px", self.sigma_px, "a number in (0, 50] px")
        if not (0 < self.depth_sigma_px <= 50):
            raise ConfigError("filter.depth_sigma_px", self.depth_sigma_px, "a number in (0, 50] px")
        k = self.depth_reference_frames
        if not (isinstance(k, int) and not isinstance(k, bool) and 1 <= k <= 1000):
            raise ConfigError("filter.depth_reference_frames", k, "a whole number of frames in [1, 1000]")
        if not (0 < self.eps_rel < 1):
            raise ConfigError("filter.eps_rel", self.eps_rel, "a number in (0, 1)")


def _blur(a: np.ndarray, sigma: float) -> np.ndarray:
    return cv2.GaussianBlur(a, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT)


def contrast_weight(
    gray: np.ndarray, *, sigma_px: float = 3.0, weighting: Weighting = "contrast"
) -> np.ndarray:
    """Per-pixel weight of the flow from image texture.

    :param gray: ndarray, shape (H, W), uint8 or float: the reference frame in gray levels.
    :returns: ndarray, shape (H, W), float32, ≥ 0 (gray levels for "contrast", their square for "gradient").
    """
    g = gray.astype(np.float64)
    g -= g.mean()  # centred, in float64: E[I²] − E[I]² cancels badly in float32
    if weighting == "none":
        return np.ones(g.shape, np.float32)
    if weighting == "gradient":
        gx = cv2.Sobel(g, cv2.CV_64F, 1, 0, ksize=3) / 8.0
        gy = cv2.Sobel(g, cv2.CV_64F, 0, 1, ksize=3) / 8.0
        return _blur(gx * gx + gy * gy, sigma_px).astype(np.float32)
    mean = _blur(g, sigma_px)
    var = _blur(g * g, sigma_px) - mean * mean
    return np.sqrt(np.maximum(var, 0.0)).astype(np.float32)


def normalized_convolution(
    uv: np.ndarray, certainty: np.ndarray, *, sigma_px: float = 3.0, eps_rel: float = 1e-3
) -> np.ndarray:
    """ũ = G*(c·u) / (G*c + ε) for each component.

    :param uv: ndarray, shape (C, H, W), float32, px: flow components.
    :param certainty: ndarray, shape (H, W), float32 ≥ 0: weight per pixel (0 = no information).
    :returns: ndarray, shape (C, H, W), float32, px.
    """
    c = certainty.astype(np.float32)
    den = _blur(c, sigma_px)
    eps = np.float32(eps_rel * max(float(den.mean()), 1e-12))
    den = den + eps
    out = np.empty_like(uv, dtype=np.float32)
    for i in range(uv.shape[0]):  # 2 components, not a loop over pixels
        out[i] = _blur(uv[i].astype(np.float32) * c, sigma_px) / den
    return out


def masked_vector(uv: np.ndarray, flat_idx: np.ndarray) -> np.ndarray:
    """Stack u then v of the mask pixels: (2, H, W) -> (2N,) float32, flat_idx = np.flatnonzero(mask)."""
    return np.concatenate([uv[0].ravel()[flat_idx], uv[1].ravel()[flat_idx]]).astype(np.float32, copy=False)


def unmask(x: np.ndarray, flat_idx: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """Inverse of masked_vector: (..., 2N) -> (..., 2, H, W), zero outside the mask."""
    n = len(flat_idx)
    lead = x.shape[:-1]
    out = np.zeros((*lead, 2, hw[0] * hw[1]), dtype=x.dtype)
    out[..., 0, flat_idx] = x[..., :n]
    out[..., 1, flat_idx] = x[..., n:]
    return out.reshape(*lead, 2, *hw)
