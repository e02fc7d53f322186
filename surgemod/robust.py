"""What real footage adds to the tissue's own motion, removed before the modes and the solve (on by default).

A camera on a tripod or a held endoscope drifts and vibrates by a pixel or less, and the tissue's
platform shifts as a body under load: a rigid image translation that the estimator would otherwise
read as force (with it, CC on the norm fell from 0.90 to 0.27 on our own sessions). Wet tissue
shows saturated, colourless highlights that move with the light, not with the tissue, so the flow
under them is wrong. This module:

- estimates the global translation of every frame from the flow of a **reference region** (the
  organ away from the contact; the whole organ for the natural-motion clip) with a median, which
  ignores the minority of pixels that the contact or the tool move, and removes it from the flow;
- marks **specular highlights** (bright, low-chroma pixels and their neighbourhood) unreliable, in
  the reference frame and in each frame, so their flow carries no weight in the solve;
- finds **instruments** on plain video with no pose (:class:`InstrumentMask`): grey, unsaturated
  metal that enters the picture from its border, as a shaft does;
- smooths the **force estimate in time** (:class:`ForceLowPass`): a causal 2nd-order Butterworth
  low-pass, 5 Hz by default. A poke's force and the 2 Hz pump live below it, while camera noise makes
  the per-frame flow noise white: on the paper-size realistic dataset it raised CC on the norm by
  0.018 (seed 0; the ex-vivo static shear cell by 0.044) and cut the no-contact controls' std by 30 %,
  and on clean renders it changed no cell by more than 0.003. Causal, so the live estimate runs the
  same filter frame by frame (about 40 ms of group delay at 2 Hz).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from surgemod.errors import ConfigError
from surgemod.window import Window

__all__ = ["RobustConfig", "ForceLowPass", "InstrumentMask", "add_robust_arguments", "force_lowpass", "global_shift",
           "robust_from_args", "specular_mask", "reference_region"]


Interpolation = Literal["linear", "cubic", "lanczos"]
_INTERPOLATION = {"linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC, "lanczos": cv2.INTER_LANCZOS4}


def _interpolation_flag(name: str) -> int:
    """OpenCV's flag for an :data:`Interpolation` name; a ConfigError naming the choices for any other."""
    if name not in _INTERPOLATION:
        raise ConfigError("robust.register_interpolation", name, f"one of {', '.join(_INTERPOLATION)}")
    return _INTERPOLATION[name]


@dataclass(frozen=True, kw_only=True)
class RobustConfig:
    """Robustness to real footage; every piece on by default (``RobustConfig.off()`` for an ablation).

    :param global_motion: remove the per-frame rigid translation of the reference region.
    :param specular: mark specular highlights (and ``specular_dilate_px`` around them) unreliable.
    :param specular_level: grey level (0–255) a highlight's darkest channel reaches at least.
    :param specular_chroma: largest channel spread (max − min) of a highlight pixel, grey levels.
    :param min_reference_px: fewest reliable reference pixels a frame's shift is estimated from;
        with fewer the frame keeps its flow as is.
    :param lowpass_hz: cut-off of the causal low-pass on the force estimate (u, v), Hz; None: none.
        Footage slower than 2.5 × the cut-off per second is left unfiltered (nothing to remove).
    :param register_interpolation: how :class:`Stabiliser` resamples a frame it moves back: "linear"
        (default), "cubic" or "lanczos". Measured, not assumed: on the paper-size realistic dataset, seeds
        0, 1, 2, bilinear scored CC on the norm 0.928 / 0.921 / 0.891 against cubic's (the earlier default)
        0.902 / 0.906 / 0.877, and u where it has signal 0.897 / 0.887 / 0.911 against 0.840 / 0.860 / 0.838;
        Lanczos (seed 0) 0.929. Moving a 624 × 432 frame back costs 1.1 ms bilinear, 3.0 ms cubic, 16 ms Lanczos.
    """

    global_motion: bool = True
    specular: bool = True
    specular_level: int = 235
    specular_chroma: int = 40
    specular_dilate_px: int = 3
    min_reference_px: int = 50
    lowpass_hz: float | None = 5.0
    register_interpolation: Interpolation = "linear"

    def __post_init__(self) -> None:
        _interpolation_flag(self.register_interpolation)
        if self.lowpass_hz is not None and not self.lowpass_hz > 0:
            raise ConfigError("robust.lowpass_hz", self.lowpass_hz, "a cut-off > 0 Hz, or None for no low-pass")
        if not 0 < self.specular_level <= 255:
            raise ConfigError("robust.specular_level", self.specular_level, "a grey level in 1..255")
        if not 0 <= self.specular_chroma <= 255:
            raise ConfigError("robust.specular_chroma", self.specular_chroma, "0..255 grey levels")
        if self.specular_dilate_px < 0 or self.min_reference_px < 1:
            raise ConfigError("robust.specular_dilate_px/min_reference_px",
                              (self.specular_dilate_px, self.min_reference_px), ">= 0 and >= 1")  # fmt: skip

    @classmethod
    def off(cls) -> RobustConfig:
        """Every robustness piece off: the estimator on the flow as it is."""
        return cls(global_motion=False, specular=False, lowpass_hz=None)


class ForceLowPass:
    """Causal 2nd-order Butterworth low-pass of a force series (T, C), run on a whole series or frame by frame.

    The filter state carries over between calls, so feeding frames one at a time gives what one call
    on the whole series gives (the live estimate relies on it); it starts at rest (frame 0 is the
    rest reference, force 0).

    >>> lp = ForceLowPass(5.0, fps=30.0); x = np.r_[np.zeros(5), np.ones(40)][:, None]
    >>> y = lp(x); round(float(y[-1, 0]), 3), bool(np.all(y[:5] == 0))
    (1.0, True)
    >>> lp2 = ForceLowPass(5.0, fps=30.0); bool(np.allclose(np.vstack([lp2(r[None]) for r in x]), y))
    True
    """

    def __init__(self, cutoff_hz: float, *, fps: float):
        from scipy.signal import butter

        self.cutoff_hz, self.fps = float(cutoff_hz), float(fps)
        self.b, self.a = butter(2, self.cutoff_hz / (self.fps / 2.0))
        self._zi: np.ndarray | None = None  # the filter state, one column per channel (set on the first call)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        from scipy.signal import lfilter

        x = np.asarray(x, np.float64)
        if self._zi is None:
            self._zi = np.zeros((2, x.shape[1]))
        y, self._zi = lfilter(self.b, self.a, x, axis=0, zi=self._zi)
        return y


def force_lowpass(config: RobustConfig, fps: float) -> ForceLowPass | None:
    """The low-pass ``config`` asks for at ``fps``, or None (off, or frames too slow to need one)."""
    if config.lowpass_hz is None or fps < 2.5 * config.lowpass_hz:
        return None
    return ForceLowPass(config.lowpass_hz, fps=fps)



def specular_mask(frame: np.ndarray, config: RobustConfig | None = None) -> np.ndarray:
    """(H, W) bool: specular highlights of an RGB ``frame`` (bright in every channel, nearly colourless), grown.

    >>> f = np.full((20, 20, 3), (180, 60, 50), np.uint8); f[8:11, 8:11] = 255
    >>> m = specular_mask(f); bool(m[9, 9]), bool(m[0, 0]), int(m.sum())
    (True, False, 81)
    """
    cfg = config or RobustConfig()
    r, g, b = frame[..., 0], frame[..., 1], frame[..., 2]
    lo = np.minimum(np.minimum(r, g), b)  # not frame.min(axis=2): a reduction over 3 is ten times slower
    hi = np.maximum(np.maximum(r, g), b)
    spot = ((lo >= cfg.specular_level) & (hi.astype(np.int16) - lo <= cfg.specular_chroma)).astype(np.uint8)
    if cfg.specular_dilate_px > 0 and spot.any():
        d = cfg.specular_dilate_px
        spot = cv2.dilate(spot, cv2.getStructuringElement(cv2.MORPH_RECT, (2 * d + 1, 2 * d + 1)))
    return spot.astype(bool)


@dataclass(frozen=True, kw_only=True)
class InstrumentMask:
    """Tool pixels from appearance alone (a :class:`surgemod.flow.ToolMask`): low-saturation, not-dark regions
    that touch the image border (shafts come in from outside the picture), at least ``min_area_px``.

    Tissue is saturated (red, pink); background black; highlights are masked separately. A grey
    instrument on grey tissue is beyond appearance: pass a tool-mask video or the arm pose instead.

    >>> f = np.full((40, 40, 3), (170, 60, 60), np.uint8); f[:25, 18:23] = 120  # a grey shaft from the top
    >>> m = InstrumentMask(dilate_px=0)(0, f); bool(m[10, 20]), bool(m[30, 20]), int(m.sum())
    (True, False, 125)
    """

    max_saturation: float = 0.25
    min_value: float = 0.2
    min_area_px: int = 40
    dilate_px: int = 2

    def __call__(self, index: int, frame: np.ndarray) -> np.ndarray:
        hsv = cv2.cvtColor(frame, cv2.COLOR_RGB2HSV)
        grey = ((hsv[..., 1] <= self.max_saturation * 255) & (hsv[..., 2] >= self.min_value * 255)).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(grey, connectivity=8)
        h, w = grey.shape
        x, y, bw, bh, area = stats.T  # one row per component, 0 the background (a noisy frame has thousands)
        keep = ((x == 0) | (y == 0) | (x + bw == w) | (y + bh == h)) & (area >= self.min_area_px)
        keep[0] = False
        tool = keep[labels].astype(np.uint8)
        if self.dilate_px > 0 and tool.any():
            d = self.dilate_px
            tool = cv2.dilate(tool, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * d + 1, 2 * d + 1)))
        return tool.astype(bool)


class Stabiliser:
    """Registers each frame to the clip's first on a reference region (sub-pixel translation, ECC) and undoes it.

    The flow is then computed between frames that no longer differ by the camera's motion, so the
    flow's own sub-pixel bias (a few % of a shift, texture-dependent) does not leave a residual of
    the sway in the ROI. ECC (enhanced correlation coefficient) ignores gain changes of the frame.
    With a ``window`` (:class:`surgemod.window.Window`) it registers and returns only that part of the
    frame: the window of the whole frame moved back, the same pixels for a fraction of the work.
    ``interpolation`` resamples the moved frame (see :attr:`RobustConfig.register_interpolation`).
    """

    def __init__(self, region: np.ndarray, *, min_px: int = 50, window: Window | None = None,
                 interpolation: Interpolation = "linear"):  # fmt: skip
        self.interpolation = _interpolation_flag(interpolation)
        self.window = window or Window.full(region.shape)
        # ECC looks only at the region, through a 5 px Gaussian and 3 px gradients: it runs on the region's
        # bounding box with room for those and the shift, and registers exactly as on the whole frame
        self.ecc = Window.around(region, margin_px=8).inside(self.window)
        self.region = self.ecc.crop(self.window.crop(region)).astype(np.uint8)
        self.min_px = min_px
        self._ref: np.ndarray | None = None
        self._warp = np.eye(2, 3, dtype=np.float32)

    def __call__(self, frame: np.ndarray, exclude: np.ndarray | None = None) -> tuple[np.ndarray, tuple[float, float]]:
        """(the window of the frame moved back onto the first frame, the (dx right, dy down) px it had moved);
        the first frame's window as is. ``exclude``: bool, the window's size, pixels not to register on."""
        win = self.window
        view = win.crop(frame)
        gray = cv2.cvtColor(self.ecc.crop(view), cv2.COLOR_RGB2GRAY).astype(np.float32)
        if self._ref is None:
            self._ref = gray
            return view, (0.0, 0.0)
        mask = self.region if exclude is None else (self.region.astype(bool) & ~self.ecc.crop(exclude)).astype(np.uint8)
        if int(mask.sum()) < self.min_px:
            return view, (0.0, 0.0)
        warp = self._warp.copy()
        try:
            _, warp = cv2.findTransformECC(self._ref, gray, warp, cv2.MOTION_TRANSLATION,
                                           (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-5), mask, 5)  # fmt: skip
        except cv2.error:  # no convergence (a blank or saturated frame): keep the last shift
            warp = self._warp.copy()
        self._warp = warp
        placed = warp.copy()  # window pixel (x, y) comes from frame pixel (x + x0 + dx, y + y0 + dy)
        placed[0, 2] += win.x0
        placed[1, 2] += win.y0
        h, w = win.hw
        back = cv2.warpAffine(frame, placed, (w, h), flags=self.interpolation | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_REFLECT)  # fmt: skip
        return back, (float(warp[0, 2]), float(warp[1, 2]))


def global_shift(flow: np.ndarray, usable: np.ndarray, *, min_px: int = 50) -> np.ndarray | None:
    """Median (dx, dy) of ``flow`` ((H, W, 2), OpenCV order) over the ``usable`` pixels, or None with too few.

    >>> f = np.zeros((10, 10, 2), np.float32); f[..., 0] = 0.4; f[:2, :2] = 9.0
    >>> [round(float(v), 3) for v in global_shift(f, np.ones((10, 10), bool))]
    [0.4, 0.0]
    """
    idx = np.flatnonzero(usable.ravel())
    if idx.size < min_px:
        return None
    # each component's median from its own contiguous copy: a median over axis 0 of (N, 2) is 4x slower
    return np.array([np.median(flow[..., c].ravel()[idx]) for c in (0, 1)], np.float32)


def reference_region(organ_mask: np.ndarray, roi_mask: np.ndarray | None, *, min_px: int = 50) -> np.ndarray:
    """The organ away from the contact: ``organ_mask`` minus the ROI grown by its own size on every side.

    The whole organ when there is no ROI (the natural-motion clip) or too little organ is left.
    """
    if roi_mask is None or not roi_mask.any():
        return organ_mask
    ys, xs = np.nonzero(roi_mask)
    grow = int(max(xs.max() - xs.min() + 1, ys.max() - ys.min() + 1))
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * grow + 1, 2 * grow + 1))
    near = cv2.dilate(roi_mask.astype(np.uint8), k).astype(bool)
    away = organ_mask & ~near
    return away if int(away.sum()) >= min_px else organ_mask


def add_robust_arguments(p: Any, *, tool: bool = False) -> None:
    """The CLI switches of :class:`RobustConfig` (every piece on unless switched off), on an argparse parser."""
    g = p.add_argument_group("robustness to real footage (on by default)")
    g.add_argument("--no-global-motion", action="store_true",
                   help="keep the camera's and platform's rigid motion in the flow (read as force)")  # fmt: skip
    g.add_argument("--no-specular-mask", action="store_true",
                   help="trust the flow under specular highlights (bright, colourless pixels)")  # fmt: skip
    g.add_argument("--lowpass-hz", type=float, default=5.0, metavar="HZ",
                   help="cut-off of the causal low-pass on the force estimate (default 5 Hz: a poke and the 2 Hz pump "
                        "pass, per-frame flow noise does not)")  # fmt: skip
    g.add_argument("--no-lowpass", action="store_true", help="the force estimate frame by frame, unsmoothed")
    g.add_argument("--register-interpolation", choices=list(_INTERPOLATION), default=RobustConfig.register_interpolation,
                   help="how a frame moved back onto the first is resampled (default %(default)s: the best scores "
                        "measured; cubic was the default before)")  # fmt: skip
    if tool:
        g.add_argument("--no-tool-detect", action="store_true",
                       help="without --tool-mask-video or --tool-colour, do not look for instruments (by default: "
                            "grey shafts by appearance, and the tool's capsule at the recorded arm pose when the "
                            "session carries a calibration bundle)")  # fmt: skip


def robust_from_args(a: Any) -> RobustConfig:
    """The :class:`RobustConfig` of parsed :func:`add_robust_arguments` switches."""
    return RobustConfig(global_motion=not a.no_global_motion, specular=not a.no_specular_mask,
                        lowpass_hz=None if a.no_lowpass else a.lowpass_hz,
                        register_interpolation=a.register_interpolation)  # fmt: skip
