"""Where the phantom's camera stands: named views, as PhantomConfig camera fields.

``overhead`` is the bench camera so far: 17 cm above the slab, looking down 65° from the horizontal,
the 80 mm slab filling the middle third of a 50° frame on a black floor. ``oblique`` is how an
endoscope or a bench camera close to the tissue sees it (issue 15's scene realism): 10 cm from the
slab centre, 40° above the surface and 15° round from the front, a 40° field, so the tissue fills
most of the frame, its far side is foreshortened, and the tool's shaft, which rises from the contact
towards the camera's side of the sky, crosses the tissue behind the contact in the image.

>>> sorted(CAMERA_VIEWS)
['oblique', 'overhead']
>>> round(camera_view("oblique")["fovy_deg"])
40
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["CAMERA_VIEWS", "camera_view", "look_at_xyaxes"]


def look_at_xyaxes(pos_m: np.ndarray, target_m: np.ndarray) -> tuple[float, ...]:
    """MuJoCo ``xyaxes`` (camera x right, y up, in the world) of a camera at ``pos_m`` aimed at ``target_m``."""
    forward = np.asarray(target_m, float) - np.asarray(pos_m, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return tuple(round(float(v), 6) for v in (*right, *up))


def _orbit(distance_m: float, elevation_deg: float, azimuth_deg: float, fovy_deg: float,
           target_m: tuple[float, float, float] = (0.0, 0.0, 0.025)) -> dict[str, Any]:  # fmt: skip
    """A camera on a sphere round ``target_m`` (azimuth 0: in front, on the −y side), aimed at it."""
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    offset = distance_m * np.array([math.sin(az) * math.cos(el), -math.cos(az) * math.cos(el), math.sin(el)])
    pos = np.asarray(target_m) + offset
    return {
        "camera_pos_m": tuple(round(float(v), 6) for v in pos),
        "camera_xyaxes": look_at_xyaxes(pos, np.asarray(target_m)),
        "fovy_deg": fovy_deg,
    }


#: PhantomConfig camera fields of each named view
CAMERA_VIEWS: dict[str, dict[str, Any]] = {
    "overhead": {
        "camera_pos_m": (0.0, -0.0634, 0.161),
        "camera_xyaxes": (1, 0, 0, 0, 0.906, 0.423),
        "fovy_deg": 50.0,
    },
    "oblique": _orbit(0.100, 40.0, 15.0, 40.0),
}


def camera_view(name: str) -> dict[str, Any]:
    """The PhantomConfig camera fields of view ``name``; ValueError naming the views otherwise."""
    try:
        return dict(CAMERA_VIEWS[name])
    except KeyError:
        raise ValueError(
            f"camera view: expected one of {', '.join(sorted(CAMERA_VIEWS))}, got {name!r}"
        ) from None
