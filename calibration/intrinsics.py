"""Camera intrinsics from board images: detection, cv2.calibrateCamera, outlier views, model choice.

Checks come before the fit: too few views, no board at all, or views that are all nearly
fronto-parallel (focal length and distance are then inseparable) raise a
:class:`~calibration.errors.CalibrationError` saying what to capture next.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from calibration.boards import BoardSpec, Detection, detect_board
from calibration.errors import BoardNotFoundError, CalibrationError, DegeneratePosesError, TooFewViewsError

__all__ = [
    "DistortionModel",
    "IntrinsicsConfig",
    "IntrinsicsResult",
    "RejectedView",
    "calibrate_detections",
    "calibrate_images",
    "detect_views",
    "foreshortening",
    "load_images",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class DistortionModel(StrEnum):
    """OpenCV distortion model; ``auto`` picks the simplest one the data support (BIC)."""

    NONE = "none"  # pinhole, all coefficients 0
    RADIAL2 = "radial2"  # k1, k2
    STANDARD = "standard"  # k1, k2, p1, p2, k3
    RATIONAL = "rational"  # k1..k6, p1, p2
    AUTO = "auto"


_FLAGS = {
    DistortionModel.NONE: cv2.CALIB_FIX_K1
    | cv2.CALIB_FIX_K2
    | cv2.CALIB_FIX_K3
    | cv2.CALIB_ZERO_TANGENT_DIST,
    DistortionModel.RADIAL2: cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST,
    DistortionModel.STANDARD: 0,
    DistortionModel.RATIONAL: cv2.CALIB_RATIONAL_MODEL,
}
_N_COEFFS = {DistortionModel.NONE: 0, DistortionModel.RADIAL2: 2, DistortionModel.STANDARD: 5}
_N_COEFFS[DistortionModel.RATIONAL] = 8


@dataclass(frozen=True, kw_only=True)
class IntrinsicsConfig:
    """How to fit.

    :param distortion: model to fit, or ``auto`` (none / radial2 / standard, rational from 20 views).
    :param min_views: fewest views with a detected board to attempt a fit.
    :param max_view_rms_px: a view whose RMS reprojection error exceeds this is dropped and the
        fit repeated (worst view first), px.
    :param min_tilted_views: views with visible perspective needed (see :func:`foreshortening`).
    :param min_foreshortening: relative depth change across the board that counts as tilted.
    :param fix_aspect_ratio: keep fx/fy at 1 (square pixels).
    """

    distortion: DistortionModel = DistortionModel.AUTO
    min_views: int = 6
    max_view_rms_px: float = 1.0
    min_tilted_views: int = 3
    min_foreshortening: float = 0.03
    fix_aspect_ratio: bool = False

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "distortion", DistortionModel(self.distortion))
        except ValueError:
            allowed = ", ".join(m.value for m in DistortionModel)
            raise ValueError(
                f"IntrinsicsConfig.distortion must be one of {{{allowed}}}, got {self.distortion!r}"
            ) from None
        if not isinstance(self.min_views, int) or self.min_views < 3:
            raise ValueError(f"IntrinsicsConfig.min_views must be an int >= 3, got {self.min_views!r}")
        if not self.max_view_rms_px > 0:
            raise ValueError(f"IntrinsicsConfig.max_view_rms_px must be > 0 px, got {self.max_view_rms_px!r}")
        if not isinstance(self.min_tilted_views, int) or self.min_tilted_views < 0:
            raise ValueError(
                f"IntrinsicsConfig.min_tilted_views must be an int >= 0, got {self.min_tilted_views!r}"
            )
        if not 0 <= self.min_foreshortening < 1:
            raise ValueError(
                f"IntrinsicsConfig.min_foreshortening must be in [0, 1), got {self.min_foreshortening!r}"
            )


@dataclass(frozen=True, kw_only=True)
class RejectedView:
    """A view left out of the fit, and why."""

    name: str
    reason: str


@dataclass(frozen=True, kw_only=True, eq=False)
class IntrinsicsResult:
    """A fitted pinhole camera with distortion.

    :param image_size: (width, height), px.
    :param camera_matrix: K, shape (3, 3), px; OpenCV pixel convention (origin at the centre of
        the top-left pixel, v down).
    :param dist_coeffs: OpenCV distortion coefficients, shape (0,), (2,), (5,) or (8,).
    :param rms_px: RMS reprojection error over all corners of the views used, px.
    :param view_names: views used. :param view_rms_px: RMS error of each used view, px.
    :param rejected: views not used, with the reason.
    :param T_cam_board: board pose in each used view, shape (V, 4, 4), m (not stored in bundles).
    """

    image_size: tuple[int, int]
    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    distortion: DistortionModel
    rms_px: float
    view_names: tuple[str, ...]
    view_rms_px: tuple[float, ...]
    rejected: tuple[RejectedView, ...]
    board: BoardSpec
    T_cam_board: np.ndarray | None = None

    @property
    def fx(self) -> float:
        """Focal length along u, px."""
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self) -> float:
        """Focal length along v, px."""
        return float(self.camera_matrix[1, 1])

    @property
    def cx(self) -> float:
        """Principal point u, px."""
        return float(self.camera_matrix[0, 2])

    @property
    def cy(self) -> float:
        """Principal point v (down), px."""
        return float(self.camera_matrix[1, 2])

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for the bundle file."""
        return {
            "image_size": list(self.image_size),
            "camera_matrix": self.camera_matrix.tolist(),
            "dist_coeffs": self.dist_coeffs.tolist(),
            "distortion": self.distortion.value,
            "rms_px": self.rms_px,
            "view_names": list(self.view_names),
            "view_rms_px": list(self.view_rms_px),
            "rejected": [{"name": r.name, "reason": r.reason} for r in self.rejected],
            "board": self.board.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> IntrinsicsResult:
        """Inverse of :meth:`to_dict`."""
        k = np.array(data["camera_matrix"], float)
        if k.shape != (3, 3):
            raise ValueError(f"intrinsics.camera_matrix must be 3x3, got shape {k.shape}")
        return cls(
            image_size=(int(data["image_size"][0]), int(data["image_size"][1])),
            camera_matrix=k,
            dist_coeffs=np.array(data["dist_coeffs"], float).reshape(-1),
            distortion=DistortionModel(data["distortion"]),
            rms_px=float(data["rms_px"]),
            view_names=tuple(data["view_names"]),
            view_rms_px=tuple(float(v) for v in data["view_rms_px"]),
            rejected=tuple(RejectedView(**r) for r in data["rejected"]),
            board=BoardSpec.from_dict(data["board"]),
        )


def load_images(directory: str | Path) -> list[tuple[str, np.ndarray]]:
    """Read every image in ``directory`` (sorted by name) as (name, RGB uint8 array)."""
    path = Path(directory)
    if not path.is_dir():
        raise CalibrationError(f"{path}: no such directory; point --images at a folder of board images")
    files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationError(
            f"{path}: no images ({', '.join(IMAGE_SUFFIXES)}); capture board views into this folder first"
        )
    images = []
    for file in files:
        bgr = cv2.imread(str(file), cv2.IMREAD_COLOR)
        if bgr is None:
            raise CalibrationError(f"{file}: not a readable image; re-save or delete it")
        images.append((file.name, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
    return images


def detect_views(
    images: Iterable[tuple[str, np.ndarray]], board: BoardSpec
) -> tuple[list[tuple[str, Detection]], list[RejectedView]]:
    """Detect the board in each (name, image); returns detections and the images without one."""
    found: list[tuple[str, Detection]] = []
    missed: list[RejectedView] = []
    size: tuple[int, int] | None = None
    for name, image in images:
        this = (image.shape[1], image.shape[0])
        if size is not None and this != size:
            raise CalibrationError(
                f"{name}: image size {this[0]}x{this[1]} differs from {size[0]}x{size[1]}; "
                "calibrate one camera mode at a time"
            )
        size = this
        detection = detect_board(image, board)
        if detection is None:
            missed.append(RejectedView(name=name, reason="board not found"))
        else:
            found.append((name, detection))
    return found, missed


def foreshortening(detection: Detection) -> float:
    """Relative depth change across the detected corners (0 for a board square-on to the camera).

    From the board→image homography H: the depth of board point (x, y) is proportional to
    ``h31 x + h32 y + h33``, independent of the unknown intrinsics.
    """
    obj = detection.object_points[:, :2].astype(np.float64)
    h, _ = cv2.findHomography(obj, detection.image_points.astype(np.float64), 0)
    if h is None:
        return 0.0
    w = obj @ h[2, :2] + h[2, 2]
    return float((w.max() - w.min()) / abs(w.mean()))


def calibrate_images(
    images: Iterable[tuple[str, np.ndarray]], *, board: BoardSpec, config: IntrinsicsConfig | None = None
) -> IntrinsicsResult:
    """Detect the board in each image and fit the intrinsics (see :func:`calibrate_detections`)."""
    images = list(images)
    found, missed = detect_views(images, board)
    if not found:
        raise BoardNotFoundError(n_images=len(images), board=board.describe())
    return calibrate_detections(found, board=board, config=config, rejected=missed)


def calibrate_detections(
    detections: Sequence[tuple[str, Detection]],
    *,
    board: BoardSpec,
    config: IntrinsicsConfig | None = None,
    rejected: Sequence[RejectedView] = (),
) -> IntrinsicsResult:
    """Fit K and distortion to detected views, dropping the worst view while any exceeds the limit.

    :param detections: (name, detection) per view, all from one image size.
    :param rejected: views already rejected upstream (kept in the result for the report).
    """
    cfg = config or IntrinsicsConfig()
    rejected = list(rejected)
    n_total = len(detections) + len(rejected)
    if len(detections) < cfg.min_views:
        raise TooFewViewsError(
            found=len(detections),
            required=cfg.min_views,
            what="intrinsics",
            reason=f"board found in {len(detections)} of {n_total} images",
        )
    sizes = {d.image_size for _, d in detections}
    if len(sizes) != 1:
        raise CalibrationError(f"intrinsics: views come from several image sizes {sorted(sizes)}")
    tilts = [foreshortening(d) for _, d in detections]
    n_tilted = sum(t >= cfg.min_foreshortening for t in tilts)
    if n_tilted < cfg.min_tilted_views:
        raise DegeneratePosesError(
            what="intrinsics",
            detail=(
                f"only {n_tilted} of {len(detections)} views show the board tilted "
                f"(largest foreshortening {max(tilts):.1%}, need >= {cfg.min_foreshortening:.0%}); "
                "focal length cannot be separated from distance"
            ),
            capture=f"at least {cfg.min_tilted_views} views with the board tilted 20-45° "
            "about its horizontal and about its vertical axis",
        )
    fit_model = DistortionModel.STANDARD if cfg.distortion is DistortionModel.AUTO else cfg.distortion
    used = list(detections)
    while True:
        fit = _fit(used, fit_model, cfg)
        worst = int(np.argmax(fit.view_rms))
        if fit.view_rms[worst] <= cfg.max_view_rms_px:
            break
        if len(used) - 1 < cfg.min_views:
            raise TooFewViewsError(
                found=len(used) - 1,
                required=cfg.min_views,
                what="intrinsics",
                reason=f"{len(detections) - len(used) + 1} view(s) rejected with "
                f"reprojection error above {cfg.max_view_rms_px} px: blurred, moving or "
                "a warped board",
            )
        name = used[worst][0]
        reason = f"reprojection error {fit.view_rms[worst]:.2f} px > {cfg.max_view_rms_px} px"
        rejected.append(RejectedView(name=name, reason=reason))
        del used[worst]
    model = fit_model
    if cfg.distortion is DistortionModel.AUTO:
        model, fit = _choose_model(used, cfg, fit, fit_model)
    return IntrinsicsResult(
        image_size=detections[0][1].image_size,
        camera_matrix=fit.camera_matrix,
        dist_coeffs=fit.dist_coeffs,
        distortion=model,
        rms_px=fit.rms,
        view_names=tuple(name for name, _ in used),
        view_rms_px=tuple(float(v) for v in fit.view_rms),
        rejected=tuple(rejected),
        board=board,
        T_cam_board=fit.poses,
    )


@dataclass(frozen=True, kw_only=True, eq=False)
class _Fit:
    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    rms: float
    rss: float
    n_obs: int
    view_rms: np.ndarray
    poses: np.ndarray


def _fit(views: Sequence[tuple[str, Detection]], model: DistortionModel, cfg: IntrinsicsConfig) -> _Fit:
    obj = [d.object_points.reshape(-1, 1, 3).astype(np.float32) for _, d in views]
    img = [d.image_points.reshape(-1, 1, 2).astype(np.float32) for _, d in views]
    size = views[0][1].image_size
    flags = _FLAGS[model] | (cv2.CALIB_FIX_ASPECT_RATIO if cfg.fix_aspect_ratio else 0)
    k0 = np.array(
        [[float(max(size)), 0, (size[0] - 1) / 2], [0, float(max(size)), (size[1] - 1) / 2], [0, 0, 1]]
    )
    d0 = np.zeros(8 if model is DistortionModel.RATIONAL else 5)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    _, k, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, size, k0, d0, flags=flags, criteria=criteria)
    view_rms, poses, rss, n_obs = [], [], 0.0, 0
    for o, i, rv, tv in zip(obj, img, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(o, rv, tv, k, dist)
        sq = np.sum((proj.reshape(-1, 2) - i.reshape(-1, 2)) ** 2, axis=1)
        view_rms.append(math.sqrt(float(sq.mean())))
        rss += float(sq.sum())
        n_obs += 2 * len(sq)
        pose = np.eye(4)
        pose[:3, :3] = cv2.Rodrigues(rv)[0]
        pose[:3, 3] = tv.reshape(3)
        poses.append(pose)
    n_coeffs = _N_COEFFS[model]
    return _Fit(
        camera_matrix=np.array(k, float),
        dist_coeffs=np.array(dist, float).reshape(-1)[:n_coeffs],
        rms=math.sqrt(rss / (n_obs / 2)),
        rss=rss,
        n_obs=n_obs,
        view_rms=np.array(view_rms),
        poses=np.array(poses),
    )


def _choose_model(
    views: Sequence[tuple[str, Detection]], cfg: IntrinsicsConfig, fitted: _Fit, fitted_model: DistortionModel
) -> tuple[DistortionModel, _Fit]:
    """Pick the distortion model with the lowest BIC: n ln(RSS/n) + k ln(n)."""
    candidates = [DistortionModel.NONE, DistortionModel.RADIAL2, DistortionModel.STANDARD]
    if len(views) >= 20:
        candidates.append(DistortionModel.RATIONAL)
    scored = []
    for model in candidates:
        fit = fitted if model is fitted_model else _fit(views, model, cfg)
        bic = fit.n_obs * math.log(max(fit.rss, 1e-300) / fit.n_obs) + _N_COEFFS[model] * math.log(fit.n_obs)
        scored.append((bic, candidates.index(model), model, fit))
    _, _, model, fit = min(scored, key=lambda s: (s[0], s[1]))
    return model, fit
