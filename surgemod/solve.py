"""Contact force from observed displacement and mode shapes (estimator.md §4–5, paper eqs. 4–9).

Modal model (uniform mass, Φ orthonormal): q̈_k + 2ξ_kω_kq̇_k + ω_k²q_k = g_k, g = Φᵀf, x = Φq. S
selects the 2P rows of the ROI pixels, B = SΦ (2P × K). Methods:

* "A" displacement / compliance (default): λ_t = (BBᵀ + ρs₀²I)⁻¹ x*_{S,t} (ρ = 0: the paper's
  (BBᵀ)⁺; see "Residual compliance" below). Lags the force by the tissue response time.
* "B" one-step constraint with the exact modal exponential: the free modal state is predicted one
  frame ahead with e^{A_kΔt}, A_k = [[0, 1], [−ω_k², −2ξ_kω_k]], then
  λ_t = (B diag(d) Bᵀ)⁺ (x*_{S,t} − B q_pred,t), d_k the displacement a unit modal force held for
  one frame produces (d_k = Δt²/2 · D_k, D_k → 1 for ω_kΔt ≪ 1), and the state is corrected.
* "disp", "vel", "acc": the paper's displacement / velocity / acceleration variants: B q_pred is
  replaced by rest, the previous displacement, or the linear extrapolation 2x_{t−1} − x_{t−2}.
* "C" modal inverse dynamics: q_t = Φᵀx_t over the whole mask, Savitzky–Golay derivatives,
  g_t = q̈ + 2ξωq̇ + ω²q, f_t = Φg_t.

**Residual compliance** (A, disp, vel, acc; SolveConfig.residual = ρ). The natural clip's basis
does not span what a push does: in the simulated datasets only 3 of the K = 20 bins of a 7 s
pumping clip hold motion (the 2 Hz bin and its neighbours; a slow settling drift fills bin 1), the
other columns are orthonormalised flow noise. Its coherent columns move each ROI pixel along one
image direction (the slab bulging or sinking: u:v ≈ 1:1 at x = ±15 mm), while a 4 N push there
moves it along u:v ≈ 0.6:1. The pure modal inverse (BBᵀ)⁺ splits the displacement into that soft
direction and its complement, which only the noise columns span, and weights the complement by
1/s² of noise: the complement's u has the opposite sign of the push's, so u came out inverted
(phantom force positioning at (±15, 0) and (10, 10): NCC −0.99 at lag 0, where the mean ROI flow
gives +0.999 against the projected sensor u). The directions the K modes leave out are not rigid:
they belong to the truncated modes, whose static compliance the "residual flexibility" of modal
analysis adds back. Here it is taken local and uniform, ρ·s₀² per dof (s₀ the largest singular
value of the ROI basis), so (BBᵀ + ρs₀²I)⁻¹ y = U diag(1/(s²+ρs₀²) − 1/(ρs₀²)) Uᵀ y + y/(ρs₀²):
out-of-span displacement maps to force through that compliance instead of being amplified.
How much is needed follows from the cross-talk it leaves: with ρ every direction is at most
(1 + 1/ρ)× softer than another, so v leaks into u by up to ~1/(2ρ) of v, and u survives only where
its share of the image-space force exceeds that. Projected u is 0.12–0.21 of the norm at the
off-centre contacts of the datasets; measured on the paper-size dataset's ex-vivo push at (10, 10)
(u share 0.12): u NCC −0.447 (ρ = 0), −0.431 (1), −0.328 (3), +0.708 (10), +0.891 (30), +0.928 for
the plain ROI mean. Hence ρ = 30 (DEFAULT_RESIDUAL): the modal correction stays a few-% perturbation
of a force that follows the ROI displacement, which is all a basis learned from pumping alone can
support; ρ = 0 is the paper's inverse, for a natural clip that spans the interaction.

Every pseudo-inverse goes through the thin SVD of the 2P × K ROI basis, truncated at
s > rcond·s₀ (SolveConfig.rcond); the 2P × 2P matrix is never formed or pinv'ed (§5). The contact force is the ROI sum
divided by w·h (paper eq. 9). Image-space axes: u right, v up. Forces are in arbitrary units
(m·px/s² for B/C with unit mass); out-of-plane force is invisible to 2D flow (weak perspective).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.linalg import expm
from scipy.signal import savgol_filter
from tqdm import tqdm

from surgemod.backend import Backend, NumpyBackend
from surgemod.errors import ClipTooShortError, ConfigError
from surgemod.modes import ModeBasis

__all__ = [
    "Method",
    "METHODS",
    "SolveConfig",
    "RoiSystem",
    "ContactForce",
    "roi_system",
    "modal_step",
    "solve_contact_force",
    "thin_pinv_factors",
    "compliance_inverse",
    "DEFAULT_RESIDUAL",
    "DEFAULT_DEPTH_ROI_SCALE",
]

Method = Literal["A", "B", "C", "disp", "vel", "acc"]
METHODS: tuple[str, ...] = ("A", "B", "C", "disp", "vel", "acc")
#: residual compliance ρ of the directions the ROI basis leaves out, × s₀² (module doc)
DEFAULT_RESIDUAL = 30.0
#: n from the w of a region this many times the ROI's width and height (SolveConfig.depth_roi_scale)
DEFAULT_DEPTH_ROI_SCALE = 2.0


@dataclass(frozen=True, kw_only=True)
class SolveConfig:
    """Force-solve parameters.

    :param method: one of A (default), B, C, disp, vel, acc (see module doc).
    :param xi: modal damping ratio ξ for B and C (default 0.1).
    :param rcond: singular values of the ROI basis at or below rcond·s₀ are dropped. Default 1e-2,
        not the numerical-rank floor 1e-6: with flow noise, directions under ~1 % of s₀ only amplify
        noise by 1/s² (on the synthetic lattice this raised the worst norm NCC of 9 cases from 0.82
        to 0.89 and the u-component NCC markedly); pass 1e-6 for the rank-only cut.
    :param residual: residual compliance ρ of the directions the ROI basis leaves out, relative to
        s₀² (module doc); used by A, disp, vel and acc. 0 is the paper's pure modal inverse.
    :param depth_roi_scale: with an RGB-D basis, n is solved from the w of a region this many times the
        ROI's width and height about its centre (u and v from the ROI's own pixels). Depth noise is far
        above the flow's and white in space, and an indentation's bowl is wider than the in-plane ROI:
        on an ex-vivo 1.5 N push the mean w of the 2× box keeps its signal (0.081 against 0.067 px) at
        0.73× the noise (0.039 against 0.054 px a frame), so n's signal-to-noise rises 1.75× (3× gains
        no more, 4× less: the bowl's edge). On the paper-size realistic dataset (seed 0) 2× took CC of n
        from 0.925 to 0.951 and of norm3 from 0.946 to 0.964 (ex-vivo static shear 0.759 → 0.838, the
        RGB-only norm there 0.817), with u and v unchanged. 1 is the ROI itself.
    :param sg_window: Savitzky–Golay window in frames for C (odd).
    :param sg_order: Savitzky–Golay polynomial order for C.
    """

    method: Method = "A"
    xi: float = 0.1
    rcond: float = 1e-2
    residual: float = DEFAULT_RESIDUAL
    depth_roi_scale: float = DEFAULT_DEPTH_ROI_SCALE
    sg_window: int = 9
    sg_order: int = 3

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError("solve.method", self.method, f"one of {', '.join(METHODS)}")
        if not (0.0 <= self.xi < 1.0):
            raise ConfigError("solve.xi", self.xi, "a damping ratio in [0, 1)")
        if not (0.0 < self.rcond < 1.0):
            raise ConfigError("solve.rcond", self.rcond, "a number in (0, 1)")
        if not (0.0 <= self.residual <= 1e6):
            raise ConfigError("solve.residual", self.residual, "a compliance ratio in [0, 1e6]")
        if not (1.0 <= self.depth_roi_scale <= 10.0):
            raise ConfigError("solve.depth_roi_scale", self.depth_roi_scale, "a scale of the ROI in [1, 10]")
        if self.sg_window < 3 or self.sg_window % 2 == 0:
            raise ConfigError("solve.sg_window", self.sg_window, "an odd integer >= 3")
        if not (2 <= self.sg_order < self.sg_window):
            raise ConfigError("solve.sg_order", self.sg_order, f"an integer in 2..{self.sg_window - 1}")


def thin_pinv_factors(b: np.ndarray, rcond: float) -> tuple[np.ndarray, np.ndarray]:
    """U and 1/s² of the thin SVD of b (2P × K), so (b bᵀ)⁺ y = U diag(1/s²) Uᵀ y (§5)."""
    u, s, _ = np.linalg.svd(np.asarray(b, np.float64), full_matrices=False)
    keep = s > rcond * (s[0] if len(s) else 0.0)
    return u[:, keep], 1.0 / s[keep] ** 2


def compliance_inverse(b: np.ndarray, y: np.ndarray, *, rcond: float, residual: float) -> np.ndarray:
    """(b bᵀ + ρs₀²I)⁻¹ y through the thin SVD of b (2P × K), y (2P, m); ρ = 0: (b bᵀ)⁺ y (module doc)."""
    u, inv_s2 = thin_pinv_factors(b, rcond)
    if residual <= 0 or len(inv_s2) == 0:
        return u @ (inv_s2[:, None] * (u.T @ y))
    lam = residual / float(inv_s2.min())  # ρ·s₀², s₀ the largest singular value
    w = 1.0 / (1.0 / inv_s2 + lam) - 1.0 / lam
    return u @ (w[:, None] * (u.T @ y)) + y / lam


@dataclass(frozen=True, kw_only=True, eq=False)
class RoiSystem:
    """The ROI rows of the basis, factored once per ROI.

    :param rows: ndarray, shape (R,), int: rows of x (and Φ) that enter the solve: the P ROI pixels' u rows,
        then their v rows, then for an RGB-D basis ``n_depth_rows`` w rows (R = 2P or 2P + that).
    :param b: ndarray, shape (R, K), float64: B = SΦ.
    :param roi_flat_idx: ndarray, shape (P,), int: row-major pixel index of each ROI pixel.
    :param area_px: w·h of the ROI's bounding box (paper eq. 9 normaliser).
    :param n_depth_rows: how many w rows follow the u and v rows (RGB-D; 0 otherwise): they may come from
        a wider region than the ROI (:func:`roi_system`), and ``depth_area_px`` is their normaliser.
    """

    rows: np.ndarray
    b: np.ndarray
    roi_flat_idx: np.ndarray
    area_px: float
    omega: np.ndarray
    channels: int = 2
    n_depth_rows: int = 0
    depth_area_px: float = 0.0

    @property
    def n_pixels(self) -> int:
        """P."""
        return len(self.roi_flat_idx)


def roi_system(modes: ModeBasis, roi_pixels: np.ndarray, *, area_px: float | None = None,
               depth_pixels: np.ndarray | None = None, depth_area_px: float | None = None) -> RoiSystem:  # fmt: skip
    """Build the ROI system from a (H, W) bool mask of ROI pixels (must lie inside the organ mask).

    :param depth_pixels: for an RGB-D basis, the (H, W) bool pixels whose w rows enter the solve (default:
        the ROI's own); ``depth_area_px`` their normaliser (default: their count), as ``area_px`` is u's and v's.
    """
    pos, roi_flat = _mask_rows(modes, roi_pixels)
    area = float(area_px if area_px is not None else len(roi_flat))
    blocks = [pos + c * modes.n_pixels for c in range(min(modes.channels, 2))]
    w_pos, w_area = pos[:0], 0.0
    if modes.channels == 3:
        if depth_pixels is None:
            w_pos, w_area = pos, area
        else:
            w_pos = _mask_rows(modes, depth_pixels)[0]
            w_area = float(depth_area_px if depth_area_px is not None else len(w_pos))
        blocks.append(w_pos + 2 * modes.n_pixels)
    rows = np.concatenate(blocks)
    return RoiSystem(
        channels=modes.channels,
        rows=rows,
        b=modes.phi[rows].astype(np.float64),
        roi_flat_idx=roi_flat,
        area_px=area,
        omega=modes.omega,
        n_depth_rows=len(w_pos),
        depth_area_px=w_area,
    )


def _mask_rows(modes: ModeBasis, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(positions in the mask's pixel order, row-major pixel indices) of the ``pixels`` inside the organ mask."""
    flat = modes.flat_idx
    want = np.flatnonzero(pixels.ravel())
    pos = np.searchsorted(flat, want)
    ok = (pos < len(flat)) & (flat[np.minimum(pos, len(flat) - 1)] == want)
    return pos[ok], want[ok]


@dataclass(frozen=True, kw_only=True)
class ModalStep:
    """Exact one-frame propagation of each mode: s_{t+1} = E s_t + Γ g (g held over the frame).

    :param e: ndarray, shape (K, 2, 2): e^{A_kΔt} on the state (q, q̇).
    :param gamma: ndarray, shape (K, 2): response of (q, q̇) to a unit modal force held for Δt.
    """

    e: np.ndarray
    gamma: np.ndarray


def modal_step(omega: np.ndarray, xi: float, dt_s: float) -> ModalStep:
    """Exact discretisation through the augmented matrix exponential of [[A, b], [0, 0]] (stable for any ωΔt)."""
    k = len(omega)
    aug = np.zeros((k, 3, 3))
    aug[:, 0, 1] = 1.0
    aug[:, 1, 0] = -(omega**2)
    aug[:, 1, 1] = -2.0 * xi * omega
    aug[:, 1, 2] = 1.0
    m = expm(aug * dt_s)
    return ModalStep(e=m[:, :2, :2], gamma=m[:, :2, 2])


@dataclass(frozen=True, kw_only=True, eq=False)
class ContactForce:
    """Contact force per frame in image space (u right, v up), arbitrary units.

    :param u: ndarray, shape (T,). :param v: ndarray, shape (T,). :param norm: sqrt(u² + v²), (T,).
    :param n: ndarray, shape (T,), or None: along the camera ray, positive into the tissue (RGB-D bases only).
    :param q_pred: ndarray, shape (T, K) or None: B's predicted modal state (for force textures).
    :param g: ndarray, shape (T, K) or None: C's modal forces (for force textures).
    """

    u: np.ndarray
    v: np.ndarray
    norm: np.ndarray
    method: str
    q_pred: np.ndarray | None = None
    g: np.ndarray | None = None
    n: np.ndarray | None = None


def _sum_vectors(system: RoiSystem) -> np.ndarray:
    """(rows, C): columns select the u rows, the v rows (and the w rows)."""
    sizes = [system.n_pixels] * min(system.channels, 2) + ([system.n_depth_rows] if system.channels == 3 else [])
    ones = np.zeros((sum(sizes), len(sizes)))
    start = 0
    for c, size in enumerate(sizes):
        ones[start : start + size, c] = 1.0
        start += size
    return ones


def solve_contact_force(
    x_roi: np.ndarray,
    system: RoiSystem,
    *,
    fps: float,
    config: SolveConfig | None = None,
    q_full: np.ndarray | None = None,
    backend: Backend | None = None,
    progress: bool = False,
) -> ContactForce:
    """Contact force of every frame.

    :param x_roi: ndarray, shape (T, R), px: displacement at ``system.rows`` (u rows, v rows, then any w rows),
        relative to the rest (reference) frame.
    :param q_full: ndarray, shape (T, K): Φᵀx_t over the whole mask; required for method C.
    """
    config = config or SolveConfig()
    be = backend or NumpyBackend()
    t = len(x_roi)
    dt = 1.0 / fps
    b = system.b
    ones = _sum_vectors(system)
    xb = be.asarray(x_roi, "float64")

    chunk = 1024

    def batched(m: np.ndarray) -> np.ndarray:
        mb = be.asarray(m, "float64")
        parts = range(0, t, chunk)
        bar = tqdm(parts, desc=f"solve {config.method}", unit="chunk", disable=not progress)
        return np.concatenate([be.to_numpy(be.matmul(xb[i : i + chunk], mb)) for i in bar], axis=0)

    q_pred = g = None
    if config.method == "A":
        a = compliance_inverse(
            b, ones, rcond=config.rcond, residual=config.residual
        )  # (BBᵀ + ρs₀²I)⁻¹ 1_u, 1_v
        sums = batched(a)
    elif config.method in ("B", "disp", "vel", "acc"):
        step = modal_step(system.omega, config.xi, dt)
        d = np.maximum(step.gamma[:, 0], 0.0)
        u, inv_s2 = thin_pinv_factors(b * np.sqrt(d)[None, :], config.rcond)
        a = u @ (inv_s2[:, None] * (u.T @ ones))  # (B d Bᵀ)⁺ 1_u, (B d Bᵀ)⁺ 1_v: (2P, 2)
        if config.method != "B":  # the displacement family: with the residual compliance, as A
            a = compliance_inverse(
                b * np.sqrt(d)[None, :], ones, rcond=config.rcond, residual=config.residual
            )
        if config.method == "B":
            h = (b.T @ u) @ (inv_s2[:, None] * u.T)  # (K, 2P): g = Bᵀλ = H (x − B q_pred)
            proj = batched(np.concatenate([h.T, a], axis=1))  # (T, K + 2)
            hx, ax = proj[:, : b.shape[1]], proj[:, b.shape[1] :]
            hb, ab = h @ b, a.T @ b
            q_pred, sums = _b_recursion(hx, ax, hb, ab, step, progress=progress)
        else:
            xa = batched(a)
            if config.method == "disp":
                sums = xa
            elif config.method == "vel":
                sums = xa - np.vstack([np.zeros((1, xa.shape[1])), xa[:-1]])
            else:
                prev = np.vstack([np.zeros((1, xa.shape[1])), xa[:-1]])
                prev2 = np.vstack([np.zeros((2, xa.shape[1])), xa[:-2]])
                sums = xa - 2.0 * prev + prev2
    else:  # C
        if q_full is None:
            raise ConfigError("q_full", None, "the (T, K) modal coordinates Φᵀx for method C")
        g = modal_forces(q_full, system.omega, fps=fps, config=config)
        sums = g @ (b.T @ ones)  # Σ_ROI f = 1ᵀ B g
    uu, vv = sums[:, 0] / system.area_px, sums[:, 1] / system.area_px
    nn = sums[:, 2] / system.depth_area_px if system.channels == 3 else None
    assert len(uu) == t
    return ContactForce(u=uu, v=vv, norm=np.hypot(uu, vv), method=config.method, q_pred=q_pred, g=g, n=nn)


def _b_recursion(
    hx: np.ndarray, ax: np.ndarray, hb: np.ndarray, ab: np.ndarray, step: ModalStep, *, progress: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Method B's frame recursion in modal space (K-dimensional; the pixel work is batched before)."""
    t, k = hx.shape
    q = np.zeros(k)
    qd = np.zeros(k)
    q_pred_all = np.zeros((t, k))
    sums = np.zeros((t, ax.shape[1]))
    e, gam = step.e, step.gamma
    for i in tqdm(
        range(1, t), desc="solve B", unit="frame", disable=not progress
    ):  # frame 0 = rest: no force
        qp = e[:, 0, 0] * q + e[:, 0, 1] * qd
        qdp = e[:, 1, 0] * q + e[:, 1, 1] * qd
        g = hx[i] - hb @ qp
        sums[i] = ax[i] - ab @ qp
        q = qp + gam[:, 0] * g
        qd = qdp + gam[:, 1] * g
        q_pred_all[i] = qp
    return q_pred_all, sums


def modal_forces(q: np.ndarray, omega: np.ndarray, *, fps: float, config: SolveConfig) -> np.ndarray:
    """Method C: g_t = q̈ + 2ξωq̇ + ω²q with Savitzky–Golay derivatives, (T, K) -> (T, K)."""
    t = len(q)
    win = min(config.sg_window, t if t % 2 else t - 1)
    if win <= config.sg_order:
        raise ClipTooShortError(t, config.sg_order + 2, "method C's Savitzky–Golay derivatives")
    dt = 1.0 / fps
    qd = savgol_filter(q, win, config.sg_order, deriv=1, delta=dt, axis=0, mode="interp")
    qdd = savgol_filter(q, win, config.sg_order, deriv=2, delta=dt, axis=0, mode="interp")
    return qdd + 2.0 * config.xi * omega * qd + omega**2 * q
