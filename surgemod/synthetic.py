"""A synthetic ground truth: a 2D mass-spring lattice with known modes and known applied forces, rendered
as a textured video, so the whole estimator (flow included) can be scored against the truth.

The lattice lies in the image plane: ny × nx nodes evenly spread over the image inside a margin,
the border nodes pinned, neighbours joined by axial springs (structural and diagonal), every node
tied to rest by a weak anchor spring; unit masses, uniform modal damping ξ, stiffness scaled so the
lowest mode has `f_low_hz`. Node displacements (u right, v up, px) are integrated exactly per mode
(matrix exponential, zero-order-hold force per sub-step), spread to pixels bilinearly, and a seeded
speckle texture is warped by the field: frame_t(p) = texture(p − d(p)) (first order in d).

Two clips come out: a natural-motion clip (random band-limited forcing on every node) for the
modes, and an interaction clip (rest / push / lock / release pokes at one node, fixed direction)
with the true force per frame.

>>> s = make_synthetic(LatticeConfig(image_hw=(48, 64), n_natural=40, n_interaction=30), seed=1)
>>> s.natural.frames.shape, s.interaction.frames.shape, s.force_uv.shape
((40, 48, 64, 3), (30, 48, 64, 3), (30, 2))
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import sparse
from scipy.linalg import eigh, expm
from scipy.ndimage import gaussian_filter1d

from surgemod.clip import Clip
from surgemod.errors import ConfigError

__all__ = ["LatticeConfig", "SyntheticSession", "make_synthetic", "speckle_texture", "poke_profile"]


@dataclass(frozen=True, kw_only=True)
class LatticeConfig:
    """Lattice, motion and rendering parameters.

    :param nx, ny: nodes per row / column (border nodes pinned).
    :param image_hw: rendered frame size (H, W).
    :param margin_px: distance of the lattice border from the image border.
    :param f_low_hz: frequency of the lowest mode.
    :param xi: modal damping ratio of every mode.
    :param fps: frame rate of both clips.
    :param n_natural, n_interaction: frames per clip.
    :param natural_rms_px: RMS node displacement of the natural motion.
    :param poke_peak_px: peak displacement of the contact node during the strongest poke.
    :param poke_angle_deg: direction of the applied force in image space (0 = +u right, 90 = +v up).
    :param contact_node: (i, j) = (column, row) of the pushed node; default the centre.
    :param background_rms_px: natural motion added to the interaction clip (breathing noise).
    :param blob_px: speckle size of the texture.
    :param substeps: integration sub-steps per frame.
    """

    nx: int = 13
    ny: int = 13
    image_hw: tuple[int, int] = (128, 128)
    margin_px: int = 6
    f_low_hz: float = 0.5
    xi: float = 0.4
    fps: float = 30.0
    n_natural: int = 300
    n_interaction: int = 240
    natural_rms_px: float = 0.8
    poke_peak_px: float = 3.0
    poke_angle_deg: float = -60.0
    contact_node: tuple[int, int] | None = None
    background_rms_px: float = 0.0
    blob_px: float = 1.5
    substeps: int = 4

    def __post_init__(self) -> None:
        if self.nx < 3 or self.ny < 3:
            raise ConfigError(
                "lattice.nx/ny", (self.nx, self.ny), "at least 3 nodes each (border nodes are pinned)"
            )
        if min(self.image_hw) < 16 or self.margin_px < 0 or 2 * self.margin_px >= min(self.image_hw):
            raise ConfigError(
                "lattice.image_hw/margin_px",
                (self.image_hw, self.margin_px),
                "an image ≥ 16 px with a margin below half its size",
            )
        if not (0 < self.xi < 1) or self.f_low_hz <= 0 or self.fps <= 0:
            raise ConfigError(
                "lattice.xi/f_low_hz/fps", (self.xi, self.f_low_hz, self.fps), "0 < ξ < 1, f > 0, fps > 0"
            )
        if self.n_natural < 2 or self.n_interaction < 2 or self.substeps < 1:
            raise ConfigError(
                "lattice.n_natural/n_interaction/substeps",
                (self.n_natural, self.n_interaction, self.substeps),
                ">= 2, >= 2, >= 1",
            )


@dataclass(frozen=True, kw_only=True, eq=False)
class SyntheticSession:
    """The generated clips and their ground truth.

    :param mask: ndarray, shape (H, W), bool: the lattice region (inside the pinned border).
    :param force_uv: ndarray, shape (T_int, 2): applied force at the contact node per interaction
        frame, image space (u right, v up), in unit-mass modal units (px/s²).
    :param force_norm: ndarray, shape (T_int,).
    :param node_xy: ndarray, shape (ny, nx, 2): node positions in pixels (x right, y down).
    :param freqs_hz: ndarray, shape (n_dof,): lattice mode frequencies, ascending.
    :param node_modes: ndarray, shape (ny·nx·2, n_dof): orthonormal lattice modes on the free
        dofs scattered to all nodes, rows (node, component) with component 0 = u, 1 = v.
    :param contact_xy: (x, y) pixel position of the pushed node.
    :param natural_disp, interaction_disp: ndarray, shape (T, ny·nx·2): true node displacements (px).
    :param interp: sparse (H·W, ny·nx) bilinear node-to-pixel interpolation.
    :param force_n: ndarray, shape (T_int,), or None: the applied force along the camera ray, positive into
        the tissue (perspective surfaces only), in the units of ``force_uv``.
    """

    natural: Clip
    interaction: Clip
    mask: np.ndarray
    force_uv: np.ndarray
    force_norm: np.ndarray
    node_xy: np.ndarray
    freqs_hz: np.ndarray
    node_modes: np.ndarray
    contact_xy: tuple[float, float]
    natural_disp: np.ndarray
    interaction_disp: np.ndarray
    interp: sparse.csr_matrix
    force_n: np.ndarray | None = None

    def true_displacement(self, node_disp: np.ndarray) -> np.ndarray:
        """Exact masked displacement x_t (T, 2N) (u rows then v rows, px) of node displacements (T, ny·nx·2)."""
        flat = np.flatnonzero(self.mask.ravel())
        u = (self.interp @ node_disp[:, 0::2].T)[flat].T
        v = (self.interp @ node_disp[:, 1::2].T)[flat].T
        return np.concatenate([u, v], axis=1).astype(np.float32)

    def true_image_modes(self) -> np.ndarray:
        """The lattice modes in image space over the mask, (2N, n_dof), columns not orthonormalised."""
        return self.true_displacement(self.node_modes.T).T

    def roi_box(self, half_px: int = 8) -> tuple[int, int, int, int]:
        """A (x, y, w, h) box of side 2·half_px centred on the contact node."""
        x, y = (int(round(c)) for c in self.contact_xy)
        return (x - half_px, y - half_px, 2 * half_px, 2 * half_px)


def speckle_texture(seed: int, hw: tuple[int, int], *, blob_px: float = 1.5) -> np.ndarray:
    """Blurred seeded noise through a soft threshold, in tissue colours: (H, W, 3) uint8 RGB."""
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal(hw).astype(np.float32)
    field = cv2.GaussianBlur(noise, (0, 0), blob_px, borderType=cv2.BORDER_REFLECT)
    field = (field - field.mean()) / (field.std() + 1e-12)
    level = 1.0 / (1.0 + np.exp(-2.5 * field))
    dark, light = np.array([150, 40, 45], np.float32), np.array([235, 160, 150], np.float32)
    rgb = dark + level[..., None] * (light - dark)
    return np.clip(rgb, 0, 255).astype(np.uint8)


def poke_profile(
    t_s: np.ndarray, pokes: list[tuple[float, float]], *, ramp_s: float, hold_s: float
) -> np.ndarray:
    """Sum of pokes: each (start_s, amplitude) ramps up (raised cosine), holds, ramps down."""
    out = np.zeros_like(t_s, dtype=np.float64)
    for start, amp in pokes:
        tau = t_s - start
        up = np.clip(tau / ramp_s, 0, 1)
        down = np.clip((tau - ramp_s - hold_s) / ramp_s, 0, 1)
        out += amp * (0.5 - 0.5 * np.cos(np.pi * up)) * (0.5 + 0.5 * np.cos(np.pi * down))
    return out


def _stiffness(cfg: LatticeConfig) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness of all 2·nx·ny dofs (u, v per node, v up) and the free-dof indices."""
    nx, ny = cfg.nx, cfg.ny
    n = nx * ny
    k = np.zeros((2 * n, 2 * n))

    def node(i: int, j: int) -> int:
        return j * nx + i

    springs = [((1, 0), 1.0), ((0, 1), 1.0), ((1, 1), 0.5), ((1, -1), 0.5)]
    for j in range(ny):
        for i in range(nx):
            for (di, dj), ks in springs:
                i2, j2 = i + di, j + dj
                if not (0 <= i2 < nx and 0 <= j2 < ny):
                    continue
                e = np.array([di, -dj], float)  # rows go down, v goes up
                e /= np.linalg.norm(e)
                block = ks * np.outer(e, e)
                a, b = 2 * node(i, j), 2 * node(i2, j2)
                for p, q, sgn in ((a, a, 1), (b, b, 1), (a, b, -1), (b, a, -1)):
                    k[p : p + 2, q : q + 2] += sgn * block
    k += 0.05 * np.eye(2 * n)  # anchor springs: no rigid motion
    border = {node(i, j) for j in range(ny) for i in range(nx) if i in (0, nx - 1) or j in (0, ny - 1)}
    free = np.array([2 * m + c for m in range(n) if m not in border for c in (0, 1)])
    return k, free


def _integrate(
    omega: np.ndarray, xi: float, modal_force: np.ndarray, dt_s: float, substeps: int
) -> np.ndarray:
    """Exact ZOH integration of η̈ + 2ξωη̇ + ω²η = g; g given per sub-step (S, M); returns η per frame."""
    m = len(omega)
    aug = np.zeros((m, 3, 3))
    aug[:, 0, 1], aug[:, 1, 0], aug[:, 1, 1], aug[:, 1, 2] = 1.0, -(omega**2), -2 * xi * omega, 1.0
    ex = expm(aug * (dt_s / substeps))
    e, gam = ex[:, :2, :2], ex[:, :2, 2]
    q, qd = np.zeros(m), np.zeros(m)
    out = np.zeros((modal_force.shape[0] // substeps, m))
    for s in range(modal_force.shape[0]):
        if s % substeps == 0:
            out[s // substeps] = q
        g = modal_force[s]
        q, qd = (
            e[:, 0, 0] * q + e[:, 0, 1] * qd + gam[:, 0] * g,
            e[:, 1, 0] * q + e[:, 1, 1] * qd + gam[:, 1] * g,
        )
    return out


def _interpolation(cfg: LatticeConfig) -> sparse.csr_matrix:
    """Bilinear spread of node values to pixels: sparse (H·W, ny·nx), zero outside the lattice."""
    h, w = cfg.image_hw
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    gx = (xs.ravel() - cfg.margin_px) / (w - 1 - 2 * cfg.margin_px) * (cfg.nx - 1)
    gy = (ys.ravel() - cfg.margin_px) / (h - 1 - 2 * cfg.margin_px) * (cfg.ny - 1)
    inside = (gx >= 0) & (gx <= cfg.nx - 1) & (gy >= 0) & (gy <= cfg.ny - 1)
    i0 = np.clip(np.floor(gx), 0, cfg.nx - 2).astype(np.int64)
    j0 = np.clip(np.floor(gy), 0, cfg.ny - 2).astype(np.int64)
    fx, fy = gx - i0, gy - j0
    pix = np.arange(h * w)
    rows, cols, vals = [], [], []
    for di, dj, wgt in (
        (0, 0, (1 - fx) * (1 - fy)),
        (1, 0, fx * (1 - fy)),
        (0, 1, (1 - fx) * fy),
        (1, 1, fx * fy),
    ):
        rows.append(pix[inside])
        cols.append(((j0 + dj) * cfg.nx + (i0 + di))[inside])
        vals.append(wgt[inside])
    return sparse.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(h * w, cfg.nx * cfg.ny)
    )


def _render(
    texture: np.ndarray, node_disp: np.ndarray, interp: sparse.csr_matrix, cfg: LatticeConfig
) -> np.ndarray:
    """Warp the texture by the bilinearly spread node displacement: (T, ny·nx·2) -> (T, H, W, 3)."""
    h, w = cfg.image_hw
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    u_all = np.asarray(interp @ node_disp[:, 0::2].T, np.float32)  # (H·W, T)
    v_all = np.asarray(interp @ node_disp[:, 1::2].T, np.float32)
    frames = np.empty((len(node_disp), h, w, 3), np.uint8)
    for t in range(len(node_disp)):
        mx = xs - u_all[:, t].reshape(h, w)
        my = ys + v_all[:, t].reshape(h, w)  # v up: the source lies below when v > 0
        frames[t] = cv2.remap(texture, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    return frames


def _render_scalar(values: np.ndarray, node_disp: np.ndarray, interp: sparse.csr_matrix,
                   cfg: LatticeConfig) -> np.ndarray:  # fmt: skip
    """A per-node scalar (T, ny·nx) (e.g. depth) spread to pixels and warped like :func:`_render`: (T, H, W) float32."""
    h, w = cfg.image_hw
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    field = np.asarray(interp @ values.T, np.float32)  # (H·W, T)
    u_all = np.asarray(interp @ node_disp[:, 0::2].T, np.float32)
    v_all = np.asarray(interp @ node_disp[:, 1::2].T, np.float32)
    out = np.empty((len(values), h, w), np.float32)
    for t in range(len(values)):
        mx, my = xs - u_all[:, t].reshape(h, w), ys + v_all[:, t].reshape(h, w)
        out[t] = cv2.remap(field[:, t].reshape(h, w), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return out


def make_synthetic(config: LatticeConfig | None = None, *, seed: int = 0) -> SyntheticSession:
    """Generate both clips and the ground truth; deterministic for a given seed."""
    cfg = config or LatticeConfig()
    rng = np.random.default_rng(seed)
    k, free = _stiffness(cfg)
    kf = k[np.ix_(free, free)]
    lam, vec = eigh(kf)
    scale = (2 * np.pi * cfg.f_low_hz) ** 2 / lam[0]
    omega = np.sqrt(lam * scale)
    n_all = 2 * cfg.nx * cfg.ny
    modes_all = np.zeros((n_all, len(free)))
    modes_all[free] = vec
    dt = 1.0 / cfg.fps
    sub = cfg.substeps

    def natural_motion(n_frames: int, rms_px: float) -> np.ndarray:
        white = rng.standard_normal((n_frames * sub, len(free)))
        smooth = gaussian_filter1d(white, sigma=0.5 * sub, axis=0)  # band-limit below ~fps/2
        eta = _integrate(omega, cfg.xi, smooth @ vec, dt, sub)
        disp = eta @ modes_all.T
        return disp * (rms_px / (np.sqrt(np.mean(disp[:, free] ** 2)) + 1e-300))

    nat = natural_motion(cfg.n_natural, cfg.natural_rms_px)

    ci, cj = cfg.contact_node or (cfg.nx // 2, cfg.ny // 2)
    contact = 2 * (cj * cfg.nx + ci)
    ang = np.deg2rad(cfg.poke_angle_deg)
    direction = np.array([np.cos(ang), np.sin(ang)])
    dur = cfg.n_interaction * dt
    t_sub = np.arange(cfg.n_interaction * sub) * (dt / sub)
    ramp, hold = 0.12 * dur, 0.08 * dur
    pokes = [(0.08 * dur, 1.0), (0.55 * dur, 0.6)]
    a_sub = poke_profile(t_sub, pokes, ramp_s=ramp, hold_s=hold)
    f_sub = np.zeros((len(t_sub), n_all))
    f_sub[:, contact : contact + 2] = a_sub[:, None] * direction[None, :]
    eta = _integrate(omega, cfg.xi, f_sub[:, free] @ vec, dt, sub)
    poke = eta @ modes_all.T
    gain = cfg.poke_peak_px / (np.max(np.hypot(poke[:, contact], poke[:, contact + 1])) + 1e-300)
    poke *= gain
    if cfg.background_rms_px > 0:
        poke = poke + natural_motion(cfg.n_interaction, cfg.background_rms_px)
    a_frames = poke_profile(np.arange(cfg.n_interaction) * dt, pokes, ramp_s=ramp, hold_s=hold) * gain
    force_uv = a_frames[:, None] * direction[None, :]

    h, w = cfg.image_hw
    interp = _interpolation(cfg)
    texture = speckle_texture(seed + 1, (h, w), blob_px=cfg.blob_px)
    mask = np.zeros((h, w), bool)
    mask[cfg.margin_px + 1 : h - cfg.margin_px - 1, cfg.margin_px + 1 : w - cfg.margin_px - 1] = True
    xs = cfg.margin_px + np.arange(cfg.nx) * (w - 1 - 2 * cfg.margin_px) / (cfg.nx - 1)
    ys = cfg.margin_px + np.arange(cfg.ny) * (h - 1 - 2 * cfg.margin_px) / (cfg.ny - 1)
    node_xy = np.stack(np.meshgrid(xs, ys), axis=-1)
    return SyntheticSession(
        natural=Clip.from_array(
            _render(texture, nat, interp, cfg), fps=cfg.fps, source="<synthetic natural>"
        ),
        interaction=Clip.from_array(
            _render(texture, poke, interp, cfg), fps=cfg.fps, source="<synthetic interaction>"
        ),
        natural_disp=nat,
        interaction_disp=poke,
        interp=interp,
        mask=mask,
        force_uv=force_uv,
        force_norm=np.hypot(force_uv[:, 0], force_uv[:, 1]),
        node_xy=node_xy,
        freqs_hz=omega / (2 * np.pi),
        node_modes=modes_all,
        contact_xy=(float(node_xy[cj, ci, 0]), float(node_xy[cj, ci, 1])),
    )
