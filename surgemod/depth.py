"""The third displacement component of an RGB-D clip: w, the change of depth at each tracked point.

2D flow sees only the in-plane motion (u, v) of the tissue, so a force along the viewing direction,
the largest part of an instrument's push, is invisible to it (the paper's own limitation). With depth
aligned to colour, the point that sat at pixel p in the reference frame is tracked by the flow to
p + d(p) (plus the camera shift the stabiliser undid), and its depth there, Z_t(p + d), less its
reference depth Z_0(p), is how far it moved along the ray. In pixel-equivalent units, so the three
components are commensurate (a displacement ΔZ at range Z spans fx·ΔZ/Z px where an in-plane one of
the same size would):

    w(p) = fx · (Z_t(p + d(p)) − Z_0(p)) / Z_0(p)        positive: away from the camera, into the tissue

Pixels without depth in either frame (holes: silhouettes, glints, out of range) are unreliable and
are filled from around them by the same normalised convolution as u and v. Z_0 is the mean of the
clip's first frames (:func:`mean_depth`; ``FilterConfig.depth_reference_frames``), not frame 0 alone,
so that one frame's range noise is not a fixed pattern in every w. The median w of the
reference region is removed with ``global_motion`` (the tissue and its platform moving as one body
towards the camera is not a local deformation), as the median flow is for u and v.

>>> import numpy as np
>>> z0 = np.full((4, 4), 0.2, np.float32); zt = z0 + 0.002
>>> w, ok = depth_displacement(zt, z0, np.zeros((4, 4, 2), np.float32), fx_px=500.0)
>>> round(float(w[1, 1]), 3), bool(ok.all())
(5.0, True)
"""

from __future__ import annotations

import cv2
import numpy as np

from surgemod.window import pixel_grid

__all__ = ["depth_displacement", "mean_depth"]


def depth_displacement(depth_t: np.ndarray, depth_0: np.ndarray, flow_px: np.ndarray, *, fx_px: float,
                       camera_shift_px: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(w (H, W) float32 px, valid (H, W) bool) of frame t against the reference.

    :param depth_t, depth_0: (H, W) float32 m aligned to colour (0: no depth), frame t and the reference.
    :param flow_px: (H, W, 2) OpenCV flow from the reference to frame t (as the flow was computed).
    :param fx_px: the camera's focal length in px (depth aligned to colour: the colour camera's).
    :param camera_shift_px: the (dx right, dy down) the stabiliser moved frame t back by before the flow.
    """
    xs, ys = pixel_grid(*depth_0.shape)
    map_x = xs + flow_px[..., 0] + np.float32(camera_shift_px[0])
    map_y = ys + flow_px[..., 1] + np.float32(camera_shift_px[1])
    have = (depth_t > 0).astype(np.float32)
    z_t = cv2.remap(depth_t.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR, borderValue=0.0)
    have_t = cv2.remap(have, map_x, map_y, cv2.INTER_LINEAR, borderValue=0.0)
    valid = (depth_0 > 0) & (have_t > 0.999)  # all four neighbours had depth: no blend with a hole
    z0 = np.where(depth_0 > 0, depth_0, 1.0).astype(np.float32)
    out = np.where(valid, np.float32(fx_px) * (z_t - z0) / z0, np.float32(0.0)).astype(np.float32)
    return out, valid


def mean_depth(frames: list[np.ndarray]) -> np.ndarray:
    """Per-pixel mean of depth frames (0 = no return) over the frames with a return; 0 where under half had one.

    >>> a = np.array([[1.0, 0.0]], np.float32); b = np.array([[3.0, 0.0]], np.float32); c = np.array([[2.0, 2.0]], np.float32)
    >>> mean_depth([a, b, c]).tolist()
    [[2.0, 0.0]]
    """
    total = np.zeros(frames[0].shape, np.float64)
    count = np.zeros(frames[0].shape, np.int32)
    for z in frames:
        have = z > 0
        total += np.where(have, z, 0.0)
        count += have
    return np.where(2 * count >= len(frames), total / np.maximum(count, 1), 0.0).astype(np.float32)
