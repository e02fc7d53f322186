"""What an L515-like depth camera does to MuJoCo's depth buffer: noise growing with range, holes, mm steps.

The simulated camera renders depth from the same camera as its colour frame (:meth:`sim.phantom.Phantom.
render_depth`, metres along the optical axis), then :class:`DepthDegrader` turns it into what an
RGB-D camera aligned to colour delivers, seeded so runs repeat:

1. the colour frame's own mount sway and lens distortion (the same remap, so depth stays aligned to
   colour pixel for pixel): interpolated on a surface, as a sensor samples a scene that moved by a
   fraction of a pixel, and nearest-neighbour across a depth edge, so no pixel blends a near and a far
   surface (:func:`_follow`). A nearest-neighbour warp everywhere made the depth of a sloping surface
   step by whole pixels as the mount swayed, a banded error that no averaging removes: on the paper-size
   ex-vivo shear clip 07 the ROI's mean w at rest had 0.116 px std (0.069 px interpolated, against
   0.052 px that the range noise alone gives), as large as a 1.5 N push's w;
2. range noise: Gaussian, σ(z) = ``noise_mm`` + ``range_noise_mm`` · (z / 1 m)², as a lidar's grows
   with range (the L515's datasheet gives ≈ 1 mm σ at 1 m, rising further out);
3. holes (0, "no return"): at silhouette edges, where a 4-neighbour lies more than ``edge_jump_mm``
   farther (mixed returns that the camera's filter rejects), and at saturated specular highlights
   (the glint that blinds the colour sensor blinds the depth receiver too);
4. quantisation to whole millimetres in uint16 (``sensor_msgs/Image`` ``16UC1``, the ROS convention).

>>> import numpy as np
>>> deg = DepthDegrader(depth_realism("clean"), seed=0)
>>> deg.degrade(np.full((2, 3), 0.1234, np.float32)).tolist()
[[123, 123, 123], [123, 123, 123]]
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from typing import Any

import cv2
import numpy as np

__all__ = ["DEPTH_MODEL", "DEPTH_PRESETS", "DEPTH_SCALE_M", "DepthDegrader", "DepthRealism", "depth_realism"]

#: the value of one unit of the recorded depth: millimetres
DEPTH_SCALE_M = 0.001
#: the version of what :class:`DepthDegrader` does, for the datasets' request hashes (a changed model
#: records a session again on ``--resume``): 2 follows the sway bilinearly on a surface, 1 stepped by whole pixels
DEPTH_MODEL = 2
#: beyond this range there is no return (the phantom's black floor and sky read as no depth)
MAX_RANGE_M = 3.0


@dataclass(frozen=True, kw_only=True)
class DepthRealism:
    """How far the depth frame departs from the depth buffer (all zero: exact, in whole mm).

    :param noise_mm: σ of the range noise at zero range, mm.
    :param range_noise_mm: extra σ at 1 m, mm; it grows with the square of the range.
    :param edge_jump_mm: a pixel with a 4-neighbour farther than this (a silhouette edge) has no depth; 0: none.
    :param highlight_holes: no depth where the colour frame is saturated (a specular glint).
    """

    noise_mm: float = 0.0
    range_noise_mm: float = 0.0
    edge_jump_mm: float = 0.0
    highlight_holes: bool = False

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if value < 0:
                raise ValueError(f"depth realism {name}: expected >= 0, got {value}")

    def to_mapping(self) -> dict[str, Any]:
        return asdict(self)


#: the camera realism presets' depth counterparts (``realistic``: an L515 at the bench's 10–20 cm)
DEPTH_PRESETS: dict[str, DepthRealism] = {
    "clean": DepthRealism(),
    "realistic": DepthRealism(noise_mm=0.5, range_noise_mm=1.0, edge_jump_mm=4.0, highlight_holes=True),
}


def depth_realism(preset: str, **overrides: Any) -> DepthRealism:
    """The named preset with fields overridden; ValueError naming the presets for an unknown one."""
    if preset not in DEPTH_PRESETS:
        raise ValueError(f"depth realism {preset!r}: expected one of {', '.join(DEPTH_PRESETS)}")
    return replace(DEPTH_PRESETS[preset], **overrides)


class DepthDegrader:
    """Applies a :class:`DepthRealism` to one camera's depth renders, frame after frame (seeded).

    :param warp: the colour frame's geometric degradation (sway, distortion) to apply to depth too,
        ``warp(image, interpolation)``; None: none (a clean camera).
    """

    def __init__(self, realism: DepthRealism, *, seed: int = 0,
                 warp: Callable[[np.ndarray, int], np.ndarray] | None = None):  # fmt: skip
        self.realism = realism
        self._warp = warp
        self._rng = np.random.default_rng([seed, 0xDE97])

    def degrade(self, depth_m: np.ndarray, colour: np.ndarray | None = None) -> np.ndarray:
        """(H, W) uint16 mm (0: no depth) from a depth render (H, W) float m and the frame's colour (H, W, 3)."""
        r = self.realism
        z = np.asarray(depth_m, np.float32)
        if self._warp is not None:
            z = _follow(self._warp, z, self.realism.edge_jump_mm or _SURFACE_MM)
        valid = (z > 0) & (z < MAX_RANGE_M)
        mm = z * np.float32(1000.0)
        if r.noise_mm or r.range_noise_mm:
            sigma = np.float32(r.noise_mm) + np.float32(r.range_noise_mm) * z * z
            mm = mm + sigma * self._rng.standard_normal(z.shape, dtype=np.float32)
        if r.edge_jump_mm:
            valid &= ~_silhouette(z * np.float32(1000.0), r.edge_jump_mm)
        if r.highlight_holes and colour is not None:
            valid &= ~np.all(np.asarray(colour) >= 250, axis=-1)
        out = np.clip(np.rint(mm), 0, 65535).astype(np.uint16)
        out[~valid] = 0
        return out


#: with no edge test configured, neighbours closer than this (mm) are one surface when the depth is warped
_SURFACE_MM = 4.0


def _follow(warp: Callable[[np.ndarray, int], np.ndarray], z: np.ndarray, surface_mm: float) -> np.ndarray:
    """``z`` warped as the colour frame was: bilinear where that stays within ``surface_mm`` of the nearest
    sample (one surface), the nearest sample elsewhere (a depth edge: no mixed near/far value)."""
    near = warp(z, cv2.INTER_NEAREST)
    smooth = warp(z, cv2.INTER_LINEAR)
    return np.where(np.abs(smooth - near) * np.float32(1000.0) <= np.float32(surface_mm), smooth, near)


def _silhouette(mm: np.ndarray, jump_mm: float) -> np.ndarray:
    """Pixels with a 4-neighbour more than ``jump_mm`` farther away: the near side of a depth edge."""
    far = mm.copy()
    far[:, :-1] = np.maximum(far[:, :-1], mm[:, 1:])
    far[:, 1:] = np.maximum(far[:, 1:], mm[:, :-1])
    far[:-1] = np.maximum(far[:-1], mm[1:])
    far[1:] = np.maximum(far[1:], mm[:-1])
    edge = (far - mm) > jump_mm
    return cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
