"""Sensor force → camera frame → image space (u right, v up) at the contact pixel.

The paper (§Results, "force-projection" figure) rotates the tool force into the camera frame
with the camera orientation, then projects it through the intrinsics so it can be compared with
the image-space estimate. Chain, all rotations from data (bundle + arm state), none in code:

    f_cam = R_cam_base · R_base_tool(t) · R_tool_sensor · f_sensor

``R_tool_sensor`` comes from :class:`AxisMap` (how the sensor is bolted on, rig configuration),
``R_base_tool`` from the arm, ``R_cam_base`` from the extrinsics. The image-space force is the
projection's Jacobian at the contact point applied to ``f_cam``: the image velocity (px/s) the
contact would have if it moved at 1 m/s per newton along the force. Units px·N/m; evaluation
z-scores it, so only direction and relative size matter. ``weak`` drops the depth term, as the
paper's weak-perspective assumption does; ``perspective`` keeps it and the lens distortion.

The depth term is where u comes from for a vertical push: a push into the tissue (away from the
camera) at a contact right of the principal point projects to u < 0, left of it to u > 0, towards
the principal point, in proportion to the contact's offset over its depth (−f·X/Z² per unit of
depth). That is the direction the tissue moves in the image: in the simulated bench a 4 N push at
(15, 0) mm moves the surface around the contact by du = −0.16 px, dv = −0.41 px, and the mean
flow in front of the contact correlates +0.999 with this projection's u (issue 22; the inverted u
the estimator reported came from its modal inverse, see surgemod.solve). On the line x = 0 the
push has no u at all.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import cv2
import numpy as np

__all__ = [
    "AxisMap",
    "ImageForce",
    "ProjectionConfig",
    "ProjectionModel",
    "contact_from_point",
    "force_to_camera",
    "image_force",
    "projection_jacobian",
]

_AXES = {
    "+x": (1.0, 0.0, 0.0),
    "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0),
    "-y": (0.0, -1.0, 0.0),
    "+z": (0.0, 0.0, 1.0),
    "-z": (0.0, 0.0, -1.0),
}


class ProjectionModel(StrEnum):
    """How a camera-frame vector becomes an image-space one."""

    PERSPECTIVE = "perspective"  # full Jacobian of the (distorted) projection at the contact point
    WEAK = "weak"  # fx/Z, fy/Z only; motion towards the camera ignored (paper's assumption)


@dataclass(frozen=True, kw_only=True)
class AxisMap:
    """How the sensor is mounted: each sensor axis written as a tool (flange) axis.

    ``AxisMap(axes=("+x", "-y", "-z"))`` means sensor x = tool +x, sensor y = tool −y, sensor
    z = tool −z. Must be a right-handed signed permutation.
    """

    axes: tuple[str, str, str] = ("+x", "+y", "+z")

    def __post_init__(self) -> None:
        axes = tuple(self.axes)
        object.__setattr__(self, "axes", axes)
        if len(axes) != 3 or any(a not in _AXES for a in axes):
            raise ValueError(f"AxisMap.axes must be 3 of {{{', '.join(_AXES)}}}, got {self.axes!r}")
        det = float(np.linalg.det(self.R_tool_sensor))
        if abs(det - 1.0) > 1e-9:
            hint = "uses an axis twice" if abs(det) < 1e-9 else "is left-handed (flip one sign)"
            raise ValueError(f"AxisMap.axes {axes!r} {hint}; it must be a proper rotation")

    @property
    def R_tool_sensor(self) -> np.ndarray:
        """Rotation taking sensor-frame vectors to the tool frame, (3, 3); columns are the sensor axes."""
        return np.array([_AXES[a] for a in self.axes]).T

    @classmethod
    def parse(cls, text: str) -> AxisMap:
        """From ``"+x,-y,-z"`` (a CLI or TOML string)."""
        return cls(axes=tuple(part.strip() for part in text.split(",")))  # type: ignore[arg-type]


@dataclass(frozen=True, kw_only=True)
class ProjectionConfig:
    """Rig configuration for force projection (stored in the bundle).

    :param sensor_axes: sensor mounting on the tool.
    :param model: perspective or weak perspective.
    :param negate: report the force the tool applies to the tissue (minus the sensor reading)
        instead of the force on the sensor.
    """

    sensor_axes: AxisMap = AxisMap()
    model: ProjectionModel = ProjectionModel.PERSPECTIVE
    negate: bool = False

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "model", ProjectionModel(self.model))
        except ValueError:
            allowed = ", ".join(m.value for m in ProjectionModel)
            raise ValueError(
                f"ProjectionConfig.model must be one of {{{allowed}}}, got {self.model!r}"
            ) from None
        if not isinstance(self.sensor_axes, AxisMap):
            raise ValueError(f"ProjectionConfig.sensor_axes must be an AxisMap, got {self.sensor_axes!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for the bundle file."""
        return {"sensor_axes": list(self.sensor_axes.axes), "model": self.model.value, "negate": self.negate}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ProjectionConfig:
        """Inverse of :meth:`to_dict`."""
        return cls(
            sensor_axes=AxisMap(axes=tuple(data["sensor_axes"])),
            model=ProjectionModel(data["model"]),
            negate=bool(data["negate"]),
        )


@dataclass(frozen=True, kw_only=True, eq=False)
class ImageForce:
    """Projected forces.

    :param uv: image-space force, shape (N, 2), px·N/m, u right and v **up**.
    :param force_cam_n: the force in the OpenCV camera frame (x right, y down, z forward), (N, 3), N.
    :param n: the force along the camera ray through the contact, positive away from the camera (into the
        tissue), times fx / Z: shape (N,), px·N/m, commensurate with ``uv`` (and with the estimator's n,
        :mod:`surgemod.depth`); None where not computed.
    """

    uv: np.ndarray
    force_cam_n: np.ndarray
    n: np.ndarray | None = None

    @property
    def u(self) -> np.ndarray:
        """Rightward component, (N,)."""
        return self.uv[:, 0]

    @property
    def v(self) -> np.ndarray:
        """Upward component, (N,)."""
        return self.uv[:, 1]

    @property
    def norm(self) -> np.ndarray:
        """Magnitude in the image plane, (N,)."""
        return np.linalg.norm(self.uv, axis=1)


def force_to_camera(
    force_sensor_n: np.ndarray,
    *,
    T_base_cam: np.ndarray,
    R_base_tool: np.ndarray,
    config: ProjectionConfig,
) -> np.ndarray:
    """Rotate sensor-frame forces into the camera frame (module docstring chain).

    :param force_sensor_n: shape (N, 3) or (3,), N (already gravity-compensated).
    :param T_base_cam: camera in the base, (4, 4) (``HandEyeResult.T_base_cam``).
    :param R_base_tool: tool orientation, (3, 3) or per sample (N, 3, 3).
    :returns: shape (N, 3), N, OpenCV camera frame.
    """
    f = np.atleast_2d(np.asarray(force_sensor_n, float))
    if f.shape[1] != 3:
        raise ValueError(f"force_sensor_n must have shape (N, 3), got {np.shape(force_sensor_n)}")
    r_cam_base = np.asarray(T_base_cam, float)[:3, :3].T
    r_cam_sensor = r_cam_base @ np.asarray(R_base_tool, float) @ config.sensor_axes.R_tool_sensor
    f_cam = np.einsum("...ij,...j->...i", r_cam_sensor, f)
    return -f_cam if config.negate else f_cam


def projection_jacobian(
    point_cam_m: np.ndarray, *, camera_matrix: np.ndarray, dist_coeffs: np.ndarray, model: ProjectionModel
) -> np.ndarray:
    """d(u, v_down)/d(X, Y, Z) at a camera-frame point, shape (2, 3), px/m."""
    p = np.asarray(point_cam_m, float).reshape(3)
    if not p[2] > 0:
        raise ValueError(f"the contact point must be in front of the camera (Z > 0), got Z = {p[2]:.4g} m")
    k = np.asarray(camera_matrix, float)
    if ProjectionModel(model) is ProjectionModel.WEAK:
        return np.array([[k[0, 0] / p[2], k[0, 1] / p[2], 0.0], [0.0, k[1, 1] / p[2], 0.0]])
    eps = 1e-6 * p[2]
    pts = p + np.concatenate([np.eye(3), -np.eye(3)]) * eps
    zero = np.zeros(3)
    proj, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), zero, zero, k, np.asarray(dist_coeffs, float))
    proj = proj.reshape(6, 2)
    return ((proj[:3] - proj[3:]) / (2 * eps)).T


def image_force(
    force_cam_n: np.ndarray,
    *,
    contact_px: tuple[float, float],
    depth_m: float,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray | None = None,
    model: ProjectionModel = ProjectionModel.PERSPECTIVE,
) -> ImageForce:
    """Project camera-frame forces at the contact pixel to image space, u right and v up.

    :param force_cam_n: shape (N, 3) or (3,), N, OpenCV camera frame.
    :param contact_px: (u, v) of the contact in the (distorted) image, OpenCV convention (v down), px.
    :param depth_m: Z of the contact in the camera frame, m (see :func:`contact_from_point`).
    """
    if not depth_m > 0:
        raise ValueError(f"depth_m must be > 0 m, got {depth_m!r}")
    k = np.asarray(camera_matrix, float)
    d = np.zeros(0) if dist_coeffs is None else np.asarray(dist_coeffs, float)
    pix = np.array(contact_px, float).reshape(1, 1, 2)
    norm = cv2.undistortPoints(pix, k, d if d.size else None).reshape(2)
    point = depth_m * np.array([norm[0], norm[1], 1.0])
    jac = projection_jacobian(point, camera_matrix=k, dist_coeffs=d, model=model)
    f = np.atleast_2d(np.asarray(force_cam_n, float))
    uv = f @ jac.T
    uv[:, 1] = -uv[:, 1]  # v up
    ray = point / np.linalg.norm(point)
    return ImageForce(uv=uv, force_cam_n=f, n=(f @ ray) * k[0, 0] / depth_m)


def contact_from_point(
    point_base_m: np.ndarray, *, T_base_cam: np.ndarray, camera_matrix: np.ndarray, dist_coeffs: np.ndarray
) -> tuple[tuple[float, float], float]:
    """Contact pixel (u, v down) and depth (m) of a base-frame point, e.g. the tool tip."""
    t_cam_base = np.linalg.inv(np.asarray(T_base_cam, float))
    p = t_cam_base[:3, :3] @ np.asarray(point_base_m, float).reshape(3) + t_cam_base[:3, 3]
    if not p[2] > 0:
        raise ValueError(f"the point is behind the camera (Z = {p[2]:.4g} m); check the extrinsics")
    zero = np.zeros(3)
    uv, _ = cv2.projectPoints(
        p.reshape(1, 1, 3), zero, zero, np.asarray(camera_matrix, float), np.asarray(dist_coeffs, float)
    )
    u, v = uv.reshape(2)
    return (float(u), float(v)), float(p[2])
