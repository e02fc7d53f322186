"""What a real camera does to a clean render: a swaying mount, lens, exposure and sensor, compression.

Clean renders flatter the estimator (no noise, a camera that never moves), so the simulated camera
degrades every frame the way a lab camera or a held endoscope does, seeded so runs repeat:

    realism = camera_realism("realistic")
    camera = CameraDegrader(realism, K, (H, W), fps=30, seed=1)
    frame = camera.degrade([render_at_exposure_start, render_now], t_s)

Order follows the light: motion blur (renders over the exposure averaged), rigid mount sway and lens
distortion (one remap), defocus blur, vignetting, auto-exposure gain flicker, photon shot noise and
read noise on the sensor, quantisation to 8 bits, then optional JPEG. The distortion is OpenCV's
radial model (k1, k2) on the camera matrix, so ``calibration.intrinsics`` recovers it from boards.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any

import cv2
import numpy as np

__all__ = ["CameraRealism", "CameraDegrader", "MountSway", "REALISM_PRESETS", "camera_realism"]


@dataclass(frozen=True, kw_only=True)
class CameraRealism:
    """How far a frame departs from the clean render (all zero: the render itself).

    :param full_well_e: electrons at full scale (shot noise); 0 turns photon noise off.
    :param read_noise_dn: read noise, 8-bit grey levels (σ).
    :param gain_flicker: per-frame auto-exposure gain jitter (σ, relative).
    :param vignetting: brightness lost at the image corners (relative, cos⁴-like falloff).
    :param defocus_px: Gaussian σ of the defocus blur, px.
    :param exposure_s: exposure time; renders at its start and end are averaged (motion blur); 0: none.
    :param k1, k2: radial lens distortion (OpenCV model on the camera matrix).
    :param jpeg_quality: JPEG quality (1–100) the frame passes through, or 0 for none.
    :param sway_px: amplitude of the slow mount sway (two sinusoids at 0.1–0.3 Hz), px.
    :param drift_px: stationary σ of the mount's random walk (mean-reverting, τ 4 s), px.
    :param vibration_px: σ of the fast mount vibration (τ 30 ms), px.
    :param highlights: brightness of the wet tissue's glints under a light beside the lens (an endoscope's),
        in units of full scale (≥ 1 saturates; :class:`sim.highlights.WetHighlights`); 0: none.
    """

    full_well_e: float = 0.0
    read_noise_dn: float = 0.0
    gain_flicker: float = 0.0
    vignetting: float = 0.0
    defocus_px: float = 0.0
    exposure_s: float = 0.0
    k1: float = 0.0
    k2: float = 0.0
    jpeg_quality: int = 0
    sway_px: float = 0.0
    drift_px: float = 0.0
    vibration_px: float = 0.0
    highlights: float = 0.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if name not in ("k1", "k2") and value < 0:
                raise ValueError(f"camera realism {name}: expected >= 0, got {value}")
        if self.jpeg_quality > 100:
            raise ValueError(f"camera realism jpeg_quality: expected 0 (none) or 1..100, got {self.jpeg_quality}")

    @property
    def is_clean(self) -> bool:
        return self == CameraRealism()

    def to_mapping(self) -> dict[str, Any]:
        return asdict(self)


#: ``clean``: the render as is; ``realistic``: a lab camera on a tripod (what datasets use by default).
REALISM_PRESETS: dict[str, CameraRealism] = {
    "clean": CameraRealism(),
    "realistic": CameraRealism(
        full_well_e=6000.0, read_noise_dn=1.0, gain_flicker=0.015, vignetting=0.25, defocus_px=0.7,
        exposure_s=1 / 60, k1=-0.05, k2=0.01, jpeg_quality=85, sway_px=0.4, drift_px=0.3, vibration_px=0.08,
        highlights=1.3,
    ),  # fmt: skip
}


def camera_realism(preset: str, **overrides: float) -> CameraRealism:
    """The named preset, with any field overridden; ValueError naming the presets for an unknown one."""
    if preset not in REALISM_PRESETS:
        raise ValueError(f"camera realism {preset!r}: expected one of {', '.join(REALISM_PRESETS)}")
    try:
        return replace(REALISM_PRESETS[preset], **overrides)
    except TypeError:
        bad = sorted(set(overrides) - set(asdict(CameraRealism())))
        raise ValueError(f"camera realism: unknown setting(s) {', '.join(bad)}") from None


class MountSway:
    """Rigid image motion of the camera mount, px: slow sinusoids, a bounded random walk, fast vibration."""

    def __init__(self, realism: CameraRealism, rng: np.random.Generator):
        self.r = realism
        self._freq = rng.uniform(0.1, 0.3, size=2)
        self._phase = rng.uniform(0, 2 * math.pi, size=2)
        self._rng = rng
        self._walk = rng.standard_normal(2) * realism.drift_px
        self._vib = rng.standard_normal(2) * realism.vibration_px
        self._t: float | None = None

    @staticmethod
    def _ou(x: np.ndarray, sigma: float, tau_s: float, dt: float, rng: np.random.Generator) -> np.ndarray:
        """One exact step of a stationary Ornstein–Uhlenbeck process of σ ``sigma`` and time constant ``tau_s``."""
        a = math.exp(-dt / tau_s)
        return x * a + sigma * math.sqrt(1 - a * a) * rng.standard_normal(2)

    def shift_px(self, t_s: float) -> np.ndarray:
        """(dx right, dy down) of the scene in the image at time ``t_s`` (called with increasing times)."""
        dt = 0.0 if self._t is None else max(t_s - self._t, 0.0)
        self._t = t_s
        if dt > 0:
            self._walk = self._ou(self._walk, self.r.drift_px, 4.0, dt, self._rng)
            self._vib = self._ou(self._vib, self.r.vibration_px, 0.03, dt, self._rng)
        slow = self.r.sway_px * np.sin(2 * math.pi * self._freq * t_s + self._phase)
        return slow + self._walk + self._vib


class CameraDegrader:
    """Applies a :class:`CameraRealism` to the renders of one camera, frame after frame (seeded)."""

    def __init__(self, realism: CameraRealism, camera_matrix: np.ndarray, frame_hw: tuple[int, int], *,
                 seed: int = 0):  # fmt: skip
        self.realism = realism
        self.K = np.asarray(camera_matrix, np.float64)
        self._rng = np.random.default_rng([seed, 0xCA3E7A])
        self.sway = MountSway(realism, np.random.default_rng([seed, 0x5A7]))
        h, w = frame_hw
        xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        # where each pixel of the distorted image looks in the pinhole render: undistort the pixel grid
        if realism.k1 or realism.k2:
            pts = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-6)
            und = cv2.undistortPoints(pts, self.K, self.dist_coeffs(), None, None, self.K, crit)
            und = und.reshape(h, w, 2)
            self._map = (und[..., 0].astype(np.float32), und[..., 1].astype(np.float32))
        else:
            self._map = (xs.astype(np.float32), ys.astype(np.float32))
        cx, cy = self.K[0, 2], self.K[1, 2]
        r2 = ((xs - cx) ** 2 + (ys - cy) ** 2) / (cx * cx + cy * cy)
        self._vignette = (1.0 - realism.vignetting * r2 * (2 - r2)).astype(np.float32)[..., None]
        self.last_shift_px = np.zeros(2)

    def warp(self, image: np.ndarray, interpolation: int = cv2.INTER_NEAREST) -> np.ndarray:
        """``image`` (a depth render) moved by the last frame's mount sway and lens distortion: aligned to it."""
        shift = self.last_shift_px
        if not (np.any(shift) or self.realism.k1 or self.realism.k2):
            return image
        return cv2.remap(image, self._map[0] - np.float32(shift[0]), self._map[1] - np.float32(shift[1]),
                         interpolation, borderMode=cv2.BORDER_REFLECT)  # fmt: skip

    def dist_coeffs(self) -> np.ndarray:
        """OpenCV distortion coefficients (k1, k2, p1, p2, k3) of the simulated lens."""
        return np.array([self.realism.k1, self.realism.k2, 0.0, 0.0, 0.0])

    def degrade(self, renders: list[np.ndarray], t_s: float) -> np.ndarray:
        """The camera's frame at ``t_s`` from renders over its exposure ((H, W, 3) uint8 RGB each, last = now)."""
        r = self.realism
        if r.is_clean:
            return renders[-1]
        used = renders if r.exposure_s > 0 else renders[-1:]
        lin = _to_linear(used[0]) if len(used) == 1 else sum(_to_linear(im) for im in used) / np.float32(len(used))
        shift = self.sway.shift_px(t_s)
        self.last_shift_px = shift
        if np.any(shift) or r.k1 or r.k2:  # the scene moved by +shift: sample the render at p − shift
            lin = cv2.remap(lin, self._map[0] - np.float32(shift[0]), self._map[1] - np.float32(shift[1]),
                            cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)  # fmt: skip
        if r.defocus_px > 0:
            lin = cv2.GaussianBlur(lin, (0, 0), r.defocus_px)
        gain = 1.0 + r.gain_flicker * float(self._rng.standard_normal())
        lin = lin * self._vignette * np.float32(gain)
        if r.full_well_e > 0:
            lin = np.clip(lin, 0, None)  # photon noise: σ = √(electrons) (Gaussian: ≥ tens of electrons)
            noise = self._rng.standard_normal(lin.shape, dtype=np.float32)
            lin = lin + np.sqrt(lin / np.float32(r.full_well_e)) * noise
        srgb = _to_srgb(np.clip(lin, 0, 1)) * 255.0
        if r.read_noise_dn > 0:
            srgb += self._rng.standard_normal(srgb.shape, dtype=np.float32) * np.float32(r.read_noise_dn)
        out = np.clip(np.rint(srgb), 0, 255).astype(np.uint8)
        if r.jpeg_quality:
            ok, buf = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(r.jpeg_quality)])
            out = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].copy()
        return out


_LINEAR = np.power(np.arange(256, dtype=np.float32) / 255.0, np.float32(2.2))


def _to_linear(im: np.ndarray) -> np.ndarray:
    """8-bit sRGB → linear light in [0, 1] (a 2.2 power: close enough for a simulated sensor)."""
    return _LINEAR[im]


def _to_srgb(lin: np.ndarray) -> np.ndarray:
    return cv2.pow(np.ascontiguousarray(lin, np.float32), 1 / 2.2)
