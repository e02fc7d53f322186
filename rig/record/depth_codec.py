"""How depth frames are stored: ``sensor_msgs/msg/Image`` ``16UC1`` in millimetres, or lossless 16-bit PNG.

A camera that delivers depth aligned to its colour frame (``ImageSample.meta["depth"]``, uint16, one
unit = ``meta["depth_scale_m"]``, 0 = no return) gets three more topics beside its colour: the depth
image (``<camera>/depth``, raw 16UC1, step = 2·width, little-endian, as a stock ROS 2 reader expects;
or ``<camera>/depth/compressed``, a ``CompressedImage`` whose PNG keeps all 16 bits), and
``<camera>/depth/info`` (``CameraInfo``: aligned to colour, so the colour intrinsics). Values are
converted to millimetres (the ROS ``16UC1`` convention) when the camera's unit differs.

>>> import numpy as np
>>> mm = np.array([[0, 100, 65535]], np.uint16)
>>> msg = depth_image_msg(mm, 1_000_000_005)
>>> msg["encoding"], msg["step"], msg["header"]["stamp"]
('16UC1', 6, {'sec': 1, 'nanosec': 5})
>>> decode_depth(DEPTH_SCHEMAS["raw"], msg).tolist()
[[0, 100, 65535]]
>>> decode_depth(DEPTH_SCHEMAS["png"], depth_png_msg(mm, 0)).tolist()
[[0, 100, 65535]]
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal, get_args

import cv2
import numpy as np

from drivers.base import ImageSample
from rig.record import messages as msgs
from surgemod.session import decode_depth  # the estimator's reader: one decoder for both

__all__ = ["DEPTH_FORMATS", "DEPTH_SCHEMAS", "decode_depth", "depth_image_msg", "depth_messages", "depth_metadata",
           "depth_mm", "depth_mm_or_none", "depth_png_msg"]

DepthFormat = Literal["raw", "png"]
DEPTH_FORMATS: tuple[str, ...] = get_args(DepthFormat)
DEPTH_SCHEMAS = {"raw": "sensor_msgs/msg/Image", "png": "sensor_msgs/msg/CompressedImage"}
#: the CompressedImage format string of a 16-bit depth PNG (image_transport's convention)
PNG_FORMAT = "16UC1; png compressed"


def depth_image_msg(depth_mm: np.ndarray, t_ns: int, frame_id: str = "camera") -> dict[str, Any]:
    """``sensor_msgs/Image`` 16UC1 (little-endian, step 2·W) from an (H, W) uint16 mm array."""
    d = np.ascontiguousarray(depth_mm, dtype="<u2")
    h, w = d.shape
    return {"header": msgs.header(t_ns, frame_id), "height": h, "width": w, "encoding": "16UC1",
            "is_bigendian": 0, "step": 2 * w, "data": d.tobytes()}  # fmt: skip


def depth_png_msg(depth_mm: np.ndarray, t_ns: int, frame_id: str = "camera", level: int = 1) -> dict[str, Any]:
    """``sensor_msgs/CompressedImage`` holding a lossless 16-bit PNG of an (H, W) uint16 mm array."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(depth_mm, np.uint16), [cv2.IMWRITE_PNG_COMPRESSION, level])
    if not ok:
        raise ValueError("OpenCV could not encode the depth frame as PNG")
    return {"header": msgs.header(t_ns, frame_id), "format": PNG_FORMAT, "data": buf.tobytes()}


def depth_mm(sample: ImageSample) -> np.ndarray | None:
    """The sample's depth in uint16 mm (converted from the camera's unit), or None without depth."""
    depth = sample.meta.get("depth")
    if depth is None:
        return None
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"frame seq {sample.seq}: depth must be (H, W), got {depth.shape}")
    scale = float(sample.meta.get("depth_scale_m", 0.001))
    if depth.dtype == np.uint16 and abs(scale - 0.001) < 1e-12:
        return depth
    return np.clip(np.rint(depth.astype(np.float64) * (scale / 0.001)), 0, 65535).astype(np.uint16)


def depth_mm_or_none(sample: ImageSample) -> np.ndarray | None:
    """:func:`depth_mm`, or None for a malformed depth (the writer counts that one; a live sink just gets none)."""
    try:
        return depth_mm(sample)
    except ValueError:
        return None


def depth_messages(sample: ImageSample, t_ns: int, fmt: str = "raw", *, frame_id: str = "camera"
                   ) -> list[tuple[str, Callable[[], dict[str, Any]], int]]:  # fmt: skip
    """(topic suffix, message builder, image bytes) of the sample's depth and its CameraInfo; [] without depth.

    The builders run on the recorder's writer thread, so PNG encoding never delays acquisition.
    """
    mm = depth_mm(sample)
    if mm is None:
        return []
    if fmt not in DEPTH_FORMATS:
        raise ValueError(f"depth storage must be one of {DEPTH_FORMATS}, got {fmt!r}")
    if fmt == "raw":
        out = [("depth", lambda: depth_image_msg(mm, t_ns, frame_id), mm.nbytes)]
    else:
        out = [("depth/compressed", lambda: depth_png_msg(mm, t_ns, frame_id), mm.nbytes)]
    k, dist = sample.meta.get("K"), sample.meta.get("D")
    if k is not None:  # aligned to colour: the colour camera's intrinsics
        h, w = mm.shape
        out.append(("depth/info", lambda: msgs.camera_info_msg(w, h, k, t_ns, frame_id, distortion=dist), 0))
    return out


def depth_metadata(sample: ImageSample, topic: str) -> dict[str, Any]:
    """What a reader needs to turn the depth topic back into metres: its unit, source and alignment."""
    meta = sample.meta
    return {"topic": topic, "unit": "mm", "scale_m": 0.001, "encoding": "16UC1", "no_depth_value": 0,
            "aligned_to_color": bool(meta.get("depth_aligned", False)),
            "camera_depth_scale_m": float(meta.get("depth_units_m", meta.get("depth_scale_m", 0.001)))}  # fmt: skip
