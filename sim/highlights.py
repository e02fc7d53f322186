"""Wet-tissue highlights: specular glints of the phantom's deforming surface, lit from the camera.

An endoscope's light sits beside its lens, so wet tissue shows saturated, colourless glints wherever
its surface faces the camera; they slide and flicker as the surface bulges and sinks, and the flow
under them is wrong (they move with the light, not with the tissue). MuJoCo's renderer shades the
slab's flat top without them, so they are added after the render: Blinn–Phong with the light at the
camera (half vector = view direction) on the top surface of the flex, its normals from the deformed
vertex grid tilted by a fixed, smooth micro-relief (a wet, uneven surface, seeded), projected through
the camera and splatted onto the frame where the slab is visible (the tool and background keep theirs).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

__all__ = ["WetHighlights"]

GRID = 17  # the flex's vertices per side (sim.phantom: count="17 17 3")


class WetHighlights:
    """Adds the glints of ``phantom``'s wet top surface to its renders.

    :param relief_deg: σ of the micro-relief's surface tilt (where it reaches the camera's angle, glints).
    :param shininess: Blinn–Phong exponent (larger: smaller, sharper glints).
    :param strength: glint brightness at full specular, in units of full scale (≥ 1 saturates).
    :param upsample: surface samples per flex cell and side.
    """

    def __init__(self, phantom: Any, *, seed: int = 0, relief_deg: float = 12.0, shininess: float = 150.0,
                 strength: float = 1.3, upsample: int = 8):  # fmt: skip
        self.phantom = phantom
        self.shininess, self.strength = shininess, strength
        self.n = GRID * upsample
        rng = np.random.default_rng([seed, 0x6117])
        tilt = rng.standard_normal((2, self.n, self.n)).astype(np.float32)
        tilt = np.stack([cv2.GaussianBlur(t, (0, 0), upsample * 0.6) for t in tilt])
        tilt *= np.deg2rad(relief_deg) / (tilt.std() or 1.0)
        self._tilt = tilt  # fixed in surface coordinates: the relief moves with the tissue

    def _surface(self) -> np.ndarray:
        """Dense top-surface points (n, n, 3), m, from the flex's deformed vertex grid."""
        verts = self.phantom.data.flexvert_xpos.reshape(GRID, GRID, 3, 3)[:, :, 2, :].astype(np.float32)
        return cv2.resize(verts, (self.n, self.n), interpolation=cv2.INTER_CUBIC)

    def specular(self) -> tuple[np.ndarray, np.ndarray]:
        """(pixel positions (M, 2), specular intensity (M,)) of the dense surface samples now."""
        p = self._surface()
        du, dv = np.gradient(p, axis=0), np.gradient(p, axis=1)
        n = np.cross(du, dv)
        n /= np.linalg.norm(n, axis=2, keepdims=True)
        n[..., 0] += self._tilt[0]
        n[..., 1] += self._tilt[1]
        n *= np.sign(n[..., 2:3])  # facing up
        n /= np.linalg.norm(n, axis=2, keepdims=True)
        _, cam = self.phantom.camera_pose_world()
        view = cam.astype(np.float32) - p
        view /= np.linalg.norm(view, axis=2, keepdims=True)
        spec = np.clip(np.sum(n * view, axis=2), 0.0, 1.0) ** self.shininess
        px = self.phantom.project_world(p.reshape(-1, 3).astype(np.float64))
        return px, spec.ravel()

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """``image`` (H, W, 3) uint8 RGB with the glints added where the slab is seen."""
        h, w = image.shape[:2]
        px, spec = self.specular()
        keep = spec > 1e-3
        if not keep.any():
            return image
        x, y = np.rint(px[keep]).astype(np.int64).T
        inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        idx = y[inside] * w + x[inside]
        acc = np.bincount(idx, weights=spec[keep][inside], minlength=h * w).reshape(h, w).astype(np.float32)
        hits = np.bincount(idx, minlength=h * w).reshape(h, w).astype(np.float32)
        acc = cv2.GaussianBlur(acc, (0, 0), 1.0)
        hits = cv2.GaussianBlur(hits, (0, 0), 1.0)
        glint = np.where(hits > 1e-3, acc / np.maximum(hits, 1e-3), 0.0)
        r, g, b = image[..., 0], image[..., 1], image[..., 2]
        hi = np.maximum(np.maximum(r, g), b)
        tissue = (cv2.subtract(hi, np.minimum(np.minimum(r, g), b)) > 25) & (hi > 40)  # coloured: the slab,
        # not the grey tool or the black background
        add = np.clip(glint * tissue * (255.0 * self.strength), 0, 255).astype(np.uint8)  # floor, as the sum would
        return cv2.add(image, cv2.merge([add, add, add]))  # saturating: clip(image + add, 0, 255)
