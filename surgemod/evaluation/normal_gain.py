"""The scale of the estimated n against u and v, calibrated once per environment, before norm3 is scored.

The estimator's forces are in arbitrary units, and with depth each component's unit is its own: a
displacement w along the ray and one in the image plane come from the same force through different
stiffnesses (a slab gives more under a push than under a drag), so |(u, v, n)| with unit weights is
mostly n where the sensor's is not (phantom shear: CC of norm3 0.14 with CC of n 0.73 and of the norm
0.97). CC of u, v, n and the norm are blind to a component's scale; norm3 is not. So each environment
gets one gain g for n, fitted by least squares on its calibration clip (the first static normal poke
in plan order, as a bench calibrates once per tissue with the F/T sensor) and applied to every clip of
that environment: norm3 = |(u, v, g·n)| against the sensor's |(u, v, n)|. The unit-weight figure is
kept beside it as ``norm3_raw``, and the report names the gains and the clips that set them.

>>> import numpy as np
>>> t = np.linspace(0, 1, 50)
>>> sensor = np.stack([np.sin(3 * t), 0 * t, 2 * np.sin(3 * t)], 1)
>>> round(fit_normal_gain(sensor * [1, 1, 10], sensor), 6)  # the estimate's n is 10× too large
0.1
"""

from __future__ import annotations

import io
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from surgemod.evaluation.metrics import compare

__all__ = ["calibrate_norm3", "fit_normal_gain", "read_series"]


def fit_normal_gain(pred: np.ndarray, sensor: np.ndarray) -> float:
    """g such that g·n fits the sensor's n in the units in which the (u, v) fit the sensor's (least squares)."""
    ok = np.all(np.isfinite(pred), axis=1) & np.all(np.isfinite(sensor), axis=1)
    p, s = pred[ok], sensor[ok]
    a_uv = float(np.sum(p[:, :2] * s[:, :2])) / max(float(np.sum(p[:, :2] ** 2)), 1e-300)
    a_n = float(np.sum(p[:, 2] * s[:, 2])) / max(float(np.sum(p[:, 2] ** 2)), 1e-300)
    if not (a_uv > 0 and a_n > 0):  # no usable calibration (a sign the clip has no force to see): unit weight
        return 1.0
    return a_n / a_uv


def read_series(text: str) -> tuple[np.ndarray, np.ndarray]:
    """(pred (T, 3), sensor (T, 3)) u, v, n of a clip's series CSV (:func:`surgemod.evaluation.scoring.write_series`)."""
    rows = np.genfromtxt(io.StringIO(text), delimiter=",", names=True, dtype=None, encoding="utf-8")
    pred = np.stack([rows["pred_u"], rows["pred_v"], rows["pred_n"]], axis=1).astype(np.float64)
    sensor = np.stack([rows["sensor_u"], rows["sensor_v"], rows["sensor_n"]], axis=1).astype(np.float64)
    return pred, sensor


def _norm3(x: np.ndarray, gain: float) -> np.ndarray:
    return np.sqrt(x[:, 0] ** 2 + x[:, 1] ** 2 + (gain * x[:, 2]) ** 2)


def calibrate_norm3(scores: Sequence[Any], read: Callable[[str], str], *, fps_of: Callable[[Any], float],
                    max_lag_s: float) -> tuple[list[Any], dict[str, dict[str, Any]]]:  # fmt: skip
    """Scores with norm3 re-scored at each environment's calibrated gain, and {environment: {gain, clip}}.

    :param read: the text of a score's ``series`` (a path relative to the report).
    :param fps_of: the frame rate of a score's clip.
    """
    out = list(scores)
    gains: dict[str, dict[str, Any]] = {}
    rgbd = [i for i, s in enumerate(out) if "n" in s.metrics]
    for env in dict.fromkeys(out[i].environment for i in rgbd):
        mine = [i for i in rgbd if out[i].environment == env]
        calib = next((i for i in mine if (out[i].variant, out[i].force_type) == ("static", "normal")), mine[0])
        gain = fit_normal_gain(*read_series(read(out[calib].series)))
        gains[env] = {"gain": round(gain, 9), "clip": out[calib].clip_id}
        for i in mine:
            pred, sensor = read_series(read(out[i].series))
            ok = np.all(np.isfinite(sensor), axis=1)
            m = compare(_norm3(pred[ok], gain), _norm3(sensor[ok], 1.0), fps=fps_of(out[i]), max_lag_s=max_lag_s)
            metrics = {**out[i].metrics, "norm3_raw": out[i].metrics["norm3"], "norm3": m.as_dict()}
            out[i] = replace(out[i], metrics=metrics)
    return out, gains
