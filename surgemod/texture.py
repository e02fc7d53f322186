"""Per-pixel force textures over the whole organ mask (the paper's F_t(ψ) maps, §3.3.2).

Each mask pixel p is its own one-pixel ROI: B_p = Φ_p (2 × K, its u and v rows), so every solve
is a 2 × 2 pseudo-inverse of the Gram G_p = B_p W B_pᵀ, done in closed form for all pixels at once
(no Python loop over pixels; estimator.md §5). Same truncation rule as the ROI solve: the second
singular value is kept when σ₂/σ₁ > rcond. Axes: u right, v up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from surgemod.backend import Backend, NumpyBackend
from surgemod.modes import ModeBasis
from surgemod.solve import SolveConfig, modal_step

__all__ = ["PixelPinv", "pixel_pinv", "TextureSolver"]


@dataclass(frozen=True, kw_only=True, eq=False)
class PixelPinv:
    """Entries of the symmetric 2 × 2 pseudo-inverse [[pa, pb], [pb, pc]] of each pixel's Gram, (N,) each."""

    pa: np.ndarray
    pb: np.ndarray
    pc: np.ndarray


def pixel_pinv(phi: np.ndarray, *, weights: np.ndarray | None = None, rcond: float = 1e-6) -> PixelPinv:
    """Closed-form pseudo-inverses of G_p = Φ_p diag(w) Φ_pᵀ for all N pixels.

    :param phi: ndarray, shape (2N, K): u rows then v rows.
    :param weights: ndarray, shape (K,) ≥ 0, or None for identity.
    """
    n = phi.shape[0] // 2
    pu, pv = phi[:n].astype(np.float64), phi[n:].astype(np.float64)
    w = np.ones(phi.shape[1]) if weights is None else np.asarray(weights, np.float64)
    a = np.einsum("nk,k,nk->n", pu, w, pu)
    b = np.einsum("nk,k,nk->n", pu, w, pv)
    c = np.einsum("nk,k,nk->n", pv, w, pv)
    half_tr = 0.5 * (a + c)
    disc = np.sqrt(np.maximum(half_tr**2 - (a * c - b * b), 0.0))
    l1, l2 = half_tr + disc, np.maximum(half_tr - disc, 0.0)
    full = l2 > (rcond**2) * l1
    rank1 = ~full & (l1 > 1e-300)
    det = np.where(full, l1 * l2, 1.0)
    # full rank: adj(G)/det; rank one: e₁e₁ᵀ/λ₁ with e₁e₁ᵀ = (G − λ₂I)/(λ₁ − λ₂); else 0
    gap = np.where(rank1, (l1 - l2) * l1, 1.0)
    pa = np.where(full, c / det, np.where(rank1, (a - l2) / gap, 0.0))
    pc = np.where(full, a / det, np.where(rank1, (c - l2) / gap, 0.0))
    pb = np.where(full, -b / det, np.where(rank1, b / gap, 0.0))
    return PixelPinv(pa=pa, pb=pb, pc=pc)


class TextureSolver:
    """Force texture of one frame at a time, for any method, batched over all mask pixels.

    A: F(p) = G_p⁺ x_p. B/disp/vel/acc: F(p) = G_p(d)⁺ r_p with r the method's residual (B needs
    the predicted modal state from the ROI solve). C: f = Φ g_t (needs g_t from the ROI solve).
    Call `frame` in frame order; the solver remembers the last two displacements for vel/acc.
    """

    def __init__(
        self,
        modes: ModeBasis,
        *,
        fps: float,
        config: SolveConfig | None = None,
        backend: Backend | None = None,
    ) -> None:
        self.config = config or SolveConfig()
        self.be = backend or NumpyBackend()
        self.n = modes.n_pixels
        weights = None
        if self.config.method in ("B", "disp", "vel", "acc"):
            step = modal_step(modes.omega, self.config.xi, 1.0 / fps)
            weights = np.maximum(step.gamma[:, 0], 0.0)
        phi_uv = modes.phi[: 2 * self.n]  # an RGB-D basis: the texture is the in-plane (u, v) one
        p = pixel_pinv(phi_uv, weights=weights, rcond=self.config.rcond)
        be = self.be
        self.pa, self.pb, self.pc = (be.asarray(v, "float64") for v in (p.pa, p.pb, p.pc))
        self.phi = be.asarray(phi_uv, "float64")
        self.prev: list = []

    def frame(
        self, x: np.ndarray, *, q_pred: np.ndarray | None = None, g: np.ndarray | None = None
    ) -> np.ndarray:
        """Force texture (2N,) float32 (u rows then v rows) for frame displacement x (2N,)."""
        be, n, method = self.be, self.n, self.config.method
        xb = be.asarray(x[: 2 * n], "float64")
        if method == "C":
            if g is None:
                raise ValueError("method C textures need g_t from solve_contact_force")
            return be.to_numpy(be.matmul(self.phi, be.asarray(g, "float64"))).astype(np.float32)
        r = xb
        if method == "B":
            if q_pred is None:
                raise ValueError("method B textures need q_pred_t from solve_contact_force")
            r = xb - be.matmul(self.phi, be.asarray(q_pred, "float64"))
        elif method in ("vel", "acc"):
            p1 = self.prev[-1] if self.prev else xb * 0
            if method == "vel":
                r = xb - p1
            else:
                p2 = self.prev[-2] if len(self.prev) > 1 else xb * 0
                r = xb - 2 * p1 + p2
        self.prev = (self.prev + [xb])[-2:]
        ru, rv = r[:n], r[n:]
        fu = self.pa * ru + self.pb * rv
        fv = self.pb * ru + self.pc * rv
        out = np.empty(2 * n, np.float32)
        out[:n], out[n:] = be.to_numpy(fu), be.to_numpy(fv)
        return out
