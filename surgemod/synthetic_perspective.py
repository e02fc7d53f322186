"""The synthetic lattice as a tissue surface seen in perspective: vertical (out-of-plane) motion and forces.

:mod:`surgemod.synthetic` keeps every node in the image plane, so a force is its own image-space
projection and u and v never mix. A real camera sees the tissue in perspective: a surface point
that moves along the optical axis moves in the image radially about the principal point, so a
vertical push (into the tissue, away from the camera) right of the image centre moves the image
to the left (u < 0), left of the centre to the right (u > 0); the F/T force projected at the
contact pixel (:mod:`calibration.projection`) has the same signs.

Here every node also has an out-of-plane dof w (towards the camera, in px at the lattice's scale,
i.e. f·ΔZ/Z), tied to its neighbours by a scalar spring lattice of its own; a node at image
position p moves by (u + (x − c_x)/f · w, v − (y − c_y)/f · w) (u right, v up, c the image centre,
f the focal length in px). The natural motion can be restricted to the w dofs (``natural="normal"``,
a pumped organ: the heart or the simulated slab bulge towards the camera), so that its modes move
each pixel along one image direction only, as in the phantom; a poke then has a known 3D force
(u, v, w), and the ground-truth image-space force is that force projected at the contact pixel by
:func:`calibration.projection.image_force` (depth 1, K = [[f, 0, c_x], [0, f, c_y], [0, 0, 1]]),
divided by f, so it is in the units of the in-plane force.

>>> cfg = SurfaceConfig(lattice=LatticeConfig(image_hw=(48, 64), n_natural=40, n_interaction=30))
>>> s = make_surface_synthetic(cfg, seed=1)
>>> s.force_uv.shape, s.natural.frames.shape
((30, 2), (40, 48, 64, 3))
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from scipy.linalg import eigh
from scipy.ndimage import gaussian_filter1d

from surgemod.clip import Clip
from surgemod.errors import ConfigError
from surgemod.synthetic import (
    LatticeConfig,
    SyntheticSession,
    _integrate,
    _interpolation,
    _render,
    _render_scalar,
    _stiffness,
    poke_profile,
    speckle_texture,
)

__all__ = ["SurfaceConfig", "make_surface_synthetic", "surface_stiffness"]


@dataclass(frozen=True, kw_only=True)
class SurfaceConfig:
    """A :class:`LatticeConfig` plus the out-of-plane part.

    :param lattice: the in-plane lattice, clips and rendering (``poke_angle_deg`` is ignored).
    :param focal_px: focal length of the camera in px; the perspective factor at a pixel is its
        distance from the image centre over this.
    :param poke_force: the poke's force direction (u right, v up, w towards the camera); a push
        into the tissue has w < 0.
    :param natural: "normal" (natural motion forces only the w dofs: a pumped organ) or "all".
    :param w_stiffness: spring constant of the out-of-plane lattice relative to the in-plane one.
    :param poke_peak_w_px: scale the poke so its largest out-of-plane node displacement is this (px); None
        (default): its largest image-plane one is ``lattice.poke_peak_px`` (a normal push seen nearly
        head-on, large ``focal_px``, hardly moves in the image: scale it by w instead).
    :param depth_m: the surface's range in metres; > 0 gives both clips depth aligned to the frames (an
        RGB-D camera's, exact) and ``fx_px = focal_px``, so a point moving by w px towards the camera is
        w·depth_m/focal_px m nearer. 0 (default): RGB-only clips.
    """

    lattice: LatticeConfig = field(default_factory=LatticeConfig)
    focal_px: float = 128.0
    poke_force: tuple[float, float, float] = (0.0, 0.0, -1.0)
    natural: Literal["normal", "all"] = "normal"
    w_stiffness: float = 1.0
    poke_peak_w_px: float | None = None
    depth_m: float = 0.0

    def __post_init__(self) -> None:
        if not self.focal_px > 0:
            raise ConfigError("surface.focal_px", self.focal_px, "a focal length > 0 px")
        if len(self.poke_force) != 3 or not np.any(np.asarray(self.poke_force, float) != 0):
            raise ConfigError("surface.poke_force", self.poke_force, "a non-zero (u, v, w) direction")
        if self.natural not in ("normal", "all"):
            raise ConfigError("surface.natural", self.natural, "one of normal, all")
        if not self.w_stiffness > 0:
            raise ConfigError("surface.w_stiffness", self.w_stiffness, "> 0")
        if not self.depth_m >= 0:
            raise ConfigError("surface.depth_m", self.depth_m, ">= 0 m (0: no depth)")


def surface_stiffness(cfg: SurfaceConfig) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness of the 3·nx·ny dofs (u, v per node as in :mod:`surgemod.synthetic`, then w per node) and the free dofs."""
    lat = cfg.lattice
    n = lat.nx * lat.ny
    k_uv, free_uv = _stiffness(lat)
    k_w = np.zeros((n, n))
    for j in range(lat.ny):
        for i in range(lat.nx):
            for (di, dj), ks in (((1, 0), 1.0), ((0, 1), 1.0), ((1, 1), 0.5), ((1, -1), 0.5)):
                i2, j2 = i + di, j + dj
                if 0 <= i2 < lat.nx and 0 <= j2 < lat.ny:
                    a, b = j * lat.nx + i, j2 * lat.nx + i2
                    k_w[a, a] += ks
                    k_w[b, b] += ks
                    k_w[a, b] -= ks
                    k_w[b, a] -= ks
    k = np.zeros((3 * n, 3 * n))
    k[: 2 * n, : 2 * n] = k_uv
    k[2 * n :, 2 * n :] = cfg.w_stiffness * k_w + 0.05 * np.eye(n)
    free_nodes = np.unique(free_uv // 2)
    return k, np.concatenate([free_uv, 2 * n + free_nodes])


def _image_plane(cfg: SurfaceConfig, node_xy: np.ndarray) -> np.ndarray:
    """(2n, 3n) map from (u, v, w) node dofs to image-plane node displacements (u, v interleaved, v up)."""
    lat = cfg.lattice
    n = lat.nx * lat.ny
    h, w = lat.image_hw
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    xy = node_xy.reshape(n, 2)
    p = np.zeros((2 * n, 3 * n))
    idx = np.arange(n)
    p[2 * idx, 2 * idx] = 1.0
    p[2 * idx + 1, 2 * idx + 1] = 1.0
    p[2 * idx, 2 * n + idx] = (xy[:, 0] - cx) / cfg.focal_px
    p[2 * idx + 1, 2 * n + idx] = -(xy[:, 1] - cy) / cfg.focal_px
    return p


def projected_force(cfg: SurfaceConfig, force_uvw: np.ndarray, contact_xy: tuple[float, float]) -> np.ndarray:
    """Image-space force (T, 2) (u right, v up) of 3D forces (T, 3) at the contact pixel, by calibration.projection."""
    from calibration.projection import ProjectionModel, image_force

    h, w = cfg.lattice.image_hw
    k = np.array([[cfg.focal_px, 0.0, (w - 1) / 2.0], [0.0, cfg.focal_px, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    f = np.asarray(force_uvw, float)
    f_cam = np.stack([f[:, 0], -f[:, 1], -f[:, 2]], axis=1)  # OpenCV camera frame: x right, y down, z forward
    out = image_force(f_cam, contact_px=contact_xy, depth_m=1.0, camera_matrix=k,
                      model=ProjectionModel.PERSPECTIVE)  # fmt: skip
    return out.uv / cfg.focal_px


def make_surface_synthetic(config: SurfaceConfig | None = None, *, seed: int = 0) -> SyntheticSession:
    """Both clips and the ground truth of the perspective lattice; deterministic for a given seed."""
    cfg = config or SurfaceConfig()
    lat = cfg.lattice
    rng = np.random.default_rng(seed)
    n = lat.nx * lat.ny
    k, free = surface_stiffness(cfg)
    lam, vec = eigh(k[np.ix_(free, free)])
    omega = np.sqrt(lam * (2 * np.pi * lat.f_low_hz) ** 2 / lam[0])
    h, w = lat.image_hw
    xs = lat.margin_px + np.arange(lat.nx) * (w - 1 - 2 * lat.margin_px) / (lat.nx - 1)
    ys = lat.margin_px + np.arange(lat.ny) * (h - 1 - 2 * lat.margin_px) / (lat.ny - 1)
    node_xy = np.stack(np.meshgrid(xs, ys), axis=-1)
    modes_3d = np.zeros((3 * n, len(free)))
    modes_3d[free] = vec
    to_image = _image_plane(cfg, node_xy)
    dt, sub = 1.0 / lat.fps, lat.substeps
    forced = free >= 2 * n if cfg.natural == "normal" else np.ones(len(free), bool)

    def natural_motion(n_frames: int, rms_px: float) -> tuple[np.ndarray, np.ndarray]:
        """(image-plane node displacement (T, 2n), out-of-plane w (T, n)) px."""
        white = rng.standard_normal((n_frames * sub, len(free))) * forced[None, :]
        smooth = gaussian_filter1d(white, sigma=0.5 * sub, axis=0)
        disp3 = _integrate(omega, lat.xi, smooth @ vec, dt, sub) @ modes_3d.T
        disp = disp3 @ to_image.T
        scale = rms_px / (np.sqrt(np.mean(disp**2)) + 1e-300)
        return disp * scale, disp3[:, 2 * n :] * scale

    nat, nat_w = natural_motion(lat.n_natural, lat.natural_rms_px)
    ci, cj = lat.contact_node or (lat.nx // 2, lat.ny // 2)
    node = cj * lat.nx + ci
    direction = np.asarray(cfg.poke_force, float) / np.linalg.norm(cfg.poke_force)
    dur = lat.n_interaction * dt
    t_sub = np.arange(lat.n_interaction * sub) * (dt / sub)
    ramp, hold = 0.12 * dur, 0.08 * dur
    pokes = [(0.08 * dur, 1.0), (0.55 * dur, 0.6)]
    f_sub = np.zeros((len(t_sub), 3 * n))
    f_sub[:, [2 * node, 2 * node + 1, 2 * n + node]] = (
        poke_profile(t_sub, pokes, ramp_s=ramp, hold_s=hold)[:, None] * direction
    )
    poke3 = _integrate(omega, lat.xi, f_sub[:, free] @ vec, dt, sub) @ modes_3d.T
    poke = poke3 @ to_image.T
    # the largest image displacement of any node (a vertical push at the image centre does not move its own node)
    if cfg.poke_peak_w_px is None:
        gain = lat.poke_peak_px / (np.max(np.hypot(poke[:, 0::2], poke[:, 1::2])) + 1e-300)
    else:
        gain = cfg.poke_peak_w_px / (np.max(np.abs(poke3[:, 2 * n :])) + 1e-300)
    poke, poke_w = poke * gain, poke3[:, 2 * n :] * gain
    if lat.background_rms_px > 0:
        bg, bg_w = natural_motion(lat.n_interaction, lat.background_rms_px)
        poke, poke_w = poke + bg, poke_w + bg_w
    a = poke_profile(np.arange(lat.n_interaction) * dt, pokes, ramp_s=ramp, hold_s=hold) * gain
    contact = (float(node_xy[cj, ci, 0]), float(node_xy[cj, ci, 1]))
    force_uv = projected_force(cfg, a[:, None] * direction[None, :], contact)
    interp = _interpolation(lat)
    texture = speckle_texture(seed + 1, (h, w), blob_px=lat.blob_px)
    mask = np.zeros((h, w), bool)
    mask[lat.margin_px + 1 : h - lat.margin_px - 1, lat.margin_px + 1 : w - lat.margin_px - 1] = True

    def clip(disp: np.ndarray, w_px: np.ndarray, source: str) -> Clip:
        c = Clip.from_array(_render(texture, disp, interp, lat), fps=lat.fps, source=source)
        if cfg.depth_m > 0:  # the surface's depth where each pixel now looks: warped like the texture
            z = cfg.depth_m * (1.0 - w_px / cfg.focal_px)  # w towards the camera: nearer
            c = replace(c, depth=_render_scalar(z, disp, interp, lat), fx_px=cfg.focal_px)
        return c

    return SyntheticSession(
        natural=clip(nat, nat_w, "<synthetic surface natural>"),
        interaction=clip(poke, poke_w, "<synthetic surface interaction>"),
        natural_disp=nat, interaction_disp=poke, interp=interp, mask=mask, force_uv=force_uv,
        force_norm=np.hypot(force_uv[:, 0], force_uv[:, 1]), node_xy=node_xy, freqs_hz=omega / (2 * np.pi),
        node_modes=to_image @ modes_3d, contact_xy=contact, force_n=-a * direction[2],
    )  # fmt: skip
