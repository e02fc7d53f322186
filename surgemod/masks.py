"""Organ masks and regions of interest: from image files, polygons or boxes, checked against the frames.

Pixel coordinates are (x right, y down) as in the image array, with integer pixel centres; a
box ``x,y,w,h`` covers columns x..x+w-1 and rows y..y+h-1.

>>> m = box_mask((2, 1, 3, 2), (4, 6))
>>> m.sum(), m[1, 2], m[0, 2]
(np.int64(6), np.True_, np.False_)
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from surgemod.errors import ConfigError, EmptyRegionError, InputFileError, MaskSizeError

__all__ = [
    "Roi",
    "box_mask",
    "polygon_mask",
    "load_mask",
    "parse_box",
    "parse_polygon",
    "parse_mask_arg",
    "check_mask",
]


def check_mask(mask: np.ndarray, frame_hw: tuple[int, int], *, what: str = "mask") -> np.ndarray:
    """Return `mask` as bool (H, W) after checking its size against the frames and that it is non-empty."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise MaskSizeError(what, tuple(mask.shape[:2]), frame_hw)  # type: ignore[arg-type]
    if tuple(mask.shape) != tuple(frame_hw):
        raise MaskSizeError(what, (int(mask.shape[0]), int(mask.shape[1])), frame_hw)
    mask = mask.astype(bool)
    if not mask.any():
        raise EmptyRegionError(what)
    return mask


def box_mask(box: tuple[int, int, int, int], hw: tuple[int, int]) -> np.ndarray:
    """Boolean (H, W) mask of the box (x, y, w, h), clipped to the image."""
    x, y, w, h = (int(v) for v in box)
    out = np.zeros(hw, bool)
    out[max(y, 0) : max(y + h, 0), max(x, 0) : max(x + w, 0)] = True
    return out


def polygon_mask(points: np.ndarray | list[tuple[float, float]], hw: tuple[int, int]) -> np.ndarray:
    """Boolean (H, W) mask of a filled polygon given as (x, y) vertices in pixels."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 3:
        raise ConfigError("polygon", pts.tolist(), "at least 3 (x, y) vertices")
    out = np.zeros(hw, np.uint8)
    cv2.fillPoly(out, [np.round(pts).astype(np.int32)], 1)
    return out.astype(bool)


def load_mask(path: str | Path, hw: tuple[int, int], *, what: str = "mask") -> np.ndarray:
    """Read a binary mask image (any format OpenCV reads; non-zero = inside) and check its size."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, f"no such {what} file")
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputFileError(path, f"OpenCV cannot read this {what} image")
    return check_mask(img > 127, hw, what=f"{what} {path.name}")


_NUM = r"[-+]?\d+(?:\.\d+)?"


def parse_box(text: str) -> tuple[int, int, int, int]:
    """Parse ``x,y,w,h`` (integers, pixels)."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 4 or not all(re.fullmatch(r"[-+]?\d+", p) for p in parts):
        raise ConfigError("roi", text, "x,y,w,h as four integers in pixels")
    x, y, w, h = (int(p) for p in parts)
    if w <= 0 or h <= 0:
        raise EmptyRegionError("roi", f"width {w} and height {h} must be positive")
    return x, y, w, h


def parse_polygon(text: str) -> np.ndarray:
    """Parse ``x1,y1;x2,y2;...`` into an (n, 2) float array of vertices in pixels."""
    pts = []
    for pair in text.strip().strip(";").split(";"):
        xy = [p.strip() for p in pair.split(",")]
        if len(xy) != 2 or not all(re.fullmatch(_NUM, p) for p in xy):
            raise ConfigError("polygon", text, "x1,y1;x2,y2;... with at least 3 vertices")
        pts.append((float(xy[0]), float(xy[1])))
    if len(pts) < 3:
        raise ConfigError("polygon", text, "x1,y1;x2,y2;... with at least 3 vertices")
    return np.asarray(pts)


def parse_mask_arg(text: str, hw: tuple[int, int], *, what: str = "mask") -> np.ndarray:
    """A mask given on the command line: an image file path, or a polygon ``x1,y1;x2,y2;...``."""
    if ";" in text and not Path(text).exists():
        return check_mask(polygon_mask(parse_polygon(text), hw), hw, what=what)
    return load_mask(text, hw, what=what)


@dataclass(frozen=True, kw_only=True)
class Roi:
    """A region of interest for the contact force: a box (x, y, w, h) or a polygon, in pixels.

    The contact force is the ROI sum divided by the ROI's bounding-box area w·h (paper eq. 9).
    """

    box: tuple[int, int, int, int] | None = None
    polygon: tuple[tuple[float, float], ...] | None = None

    def __post_init__(self) -> None:
        if (self.box is None) == (self.polygon is None):
            raise ConfigError("Roi", (self.box, self.polygon), "exactly one of box= or polygon=")
        if self.box is not None and (self.box[2] <= 0 or self.box[3] <= 0):
            raise EmptyRegionError("roi", f"width {self.box[2]} and height {self.box[3]} must be positive")
        if self.polygon is not None and len(self.polygon) < 3:
            raise ConfigError("Roi.polygon", self.polygon, "at least 3 (x, y) vertices")

    @classmethod
    def parse(cls, text: str) -> Roi:
        """``x,y,w,h`` for a box, ``x1,y1;x2,y2;...`` for a polygon."""
        if ";" in text:
            return cls(polygon=tuple(map(tuple, parse_polygon(text).tolist())))  # type: ignore[arg-type]
        return cls(box=parse_box(text))

    def mask(self, hw: tuple[int, int]) -> np.ndarray:
        """Boolean (H, W) mask of the region, clipped to the image."""
        if self.box is not None:
            return box_mask(self.box, hw)
        return polygon_mask(np.asarray(self.polygon), hw)

    @property
    def area_px(self) -> float:
        """w·h of the bounding box, the paper's normaliser for the contact force."""
        if self.box is not None:
            return float(self.box[2] * self.box[3])
        pts = np.asarray(self.polygon)
        span = pts.max(axis=0) - pts.min(axis=0) + 1.0
        return float(span[0] * span[1])

    @property
    def centre_xy(self) -> tuple[float, float]:
        """Centre of the bounding box in pixels (for drawing the contact-force arrow)."""
        if self.box is not None:
            x, y, w, h = self.box
            return (x + (w - 1) / 2.0, y + (h - 1) / 2.0)
        pts = np.asarray(self.polygon)
        c = (pts.max(axis=0) + pts.min(axis=0)) / 2.0
        return (float(c[0]), float(c[1]))

    def pixels_in(self, organ_mask: np.ndarray) -> np.ndarray:
        """ROI ∩ organ mask as bool (H, W); raises EmptyRegionError when they do not overlap."""
        hw = organ_mask.shape
        roi = self.mask(hw)  # type: ignore[arg-type]
        if not roi.any():
            raise EmptyRegionError("roi", f"{self.describe()} lies outside the {hw[1]}x{hw[0]} image")
        both = roi & organ_mask
        if not both.any():
            raise EmptyRegionError("roi", f"{self.describe()} does not overlap the organ mask")
        return both

    def grown(self, scale: float) -> Roi:
        """The region ``scale`` times as wide and as high about its centre (a box stays a box).

        >>> Roi(box=(10, 20, 8, 6)).grown(2.0).box
        (6, 17, 16, 12)
        """
        cx, cy = self.centre_xy
        if self.box is not None:
            w, h = self.box[2] * scale, self.box[3] * scale
            return Roi(box=(round(cx - (w - 1) / 2), round(cy - (h - 1) / 2), max(1, round(w)), max(1, round(h))))
        pts = (np.asarray(self.polygon, np.float64) - (cx, cy)) * scale + (cx, cy)
        return Roi(polygon=tuple((float(x), float(y)) for x, y in pts))

    def describe(self) -> str:
        """Short text form for messages."""
        if self.box is not None:
            return "box {},{},{},{}".format(*self.box)
        return f"polygon with {len(self.polygon or ())} vertices"
