"""Force solves on a modal system with known forces, the thin-SVD numerics, and per-pixel textures."""

from __future__ import annotations

import numpy as np
import pytest

from surgemod.modes import ModeBasis
from surgemod.solve import (
    RoiSystem,
    SolveConfig,
    modal_step,
    roi_system,
    solve_contact_force,
    thin_pinv_factors,
)
from surgemod.texture import TextureSolver, pixel_pinv

FPS = 30.0


def _basis(n: int, k: int, seed: int) -> ModeBasis:
    rng = np.random.default_rng(seed)
    phi, _ = np.linalg.qr(rng.standard_normal((2 * n, k)))
    mask = np.zeros((10, n // 10 + 1), bool)
    mask.ravel()[:n] = True
    freqs = np.linspace(0.3, 3.0, k)
    return ModeBasis(
        phi=phi.astype(np.float32), mask=mask, bins=np.arange(1, k + 1), freqs_hz=freqs,
        spectrum_freqs_hz=np.zeros(3), power=np.zeros(3), fps=FPS, n_frames=2 * k, window="hann",
        selection="bins", components="rotate", ref_frame=np.zeros((*mask.shape, 3), np.uint8),
    )  # fmt: skip


def _system(modes: ModeBasis, n_roi: int) -> RoiSystem:
    roi = np.zeros(modes.mask.shape, bool)
    roi.ravel()[modes.flat_idx[:n_roi]] = True
    return roi_system(modes, roi, area_px=float(n_roi))


def _simulate(
    modes: ModeBasis, system: RoiSystem, lam: np.ndarray, xi: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact modal response to ROI forces held over each frame: x (T, 2N), q (T, K)."""
    step = modal_step(modes.omega, xi, 1 / FPS)
    b = system.b
    q, qd = np.zeros(modes.n_modes), np.zeros(modes.n_modes)
    qs = np.zeros((len(lam), modes.n_modes))
    for t in range(1, len(lam)):
        g = b.T @ lam[t]  # g = Φᵀ Sᵀ λ
        q, qd = (
            step.e[:, 0, 0] * q + step.e[:, 0, 1] * qd + step.gamma[:, 0] * g,
            step.e[:, 1, 0] * q + step.e[:, 1, 1] * qd + step.gamma[:, 1] * g,
        )
        qs[t] = q
    return qs @ modes.phi.T.astype(np.float64), qs


def _push(t: int) -> np.ndarray:
    tt = np.arange(t) / FPS
    return np.clip(np.sin(np.pi * tt / tt[-1]) * 1.5, 0, 1) ** 2


def test_method_b_recovers_the_applied_force_exactly() -> None:
    modes = _basis(200, 12, seed=0)
    system = _system(modes, 30)
    c = np.random.default_rng(1).standard_normal(12)
    a = _push(90)
    lam = a[:, None] * (system.b @ c)[None, :]  # forces in the range of B are fully observable
    x, _ = _simulate(modes, system, lam, xi=0.1)
    out = solve_contact_force(x[:, system.rows], system, fps=FPS, config=SolveConfig(method="B", xi=0.1))
    n = system.n_pixels
    true_u, true_v = lam[:, :n].sum(1) / n, lam[:, n:].sum(1) / n
    np.testing.assert_allclose(out.u, true_u, atol=1e-6 * np.abs(true_u).max())
    np.testing.assert_allclose(out.v, true_v, atol=1e-6 * np.abs(true_v).max())


def test_method_c_recovers_a_smooth_force() -> None:
    modes = _basis(200, 10, seed=2)
    system = _system(modes, 40)
    c = np.random.default_rng(3).standard_normal(10)
    lam = _push(150)[:, None] * (system.b @ c)[None, :]
    x, q = _simulate(modes, system, lam, xi=0.2)
    out = solve_contact_force(
        x[:, system.rows], system, fps=FPS, config=SolveConfig(method="C", xi=0.2), q_full=x @ modes.phi
    )
    assert out.g is not None
    true_g = lam @ system.b  # g = Bᵀλ
    err = np.abs(out.g[10:-10] - true_g[10:-10]).max()
    assert err < 0.05 * np.abs(true_g).max()  # SG derivatives: a few % of the peak, away from the ends
    # C reports the modal projection of the force, f = Φg, so the ROI sum is 1ᵀBBᵀλ (smoothed), not 1ᵀλ
    n = system.n_pixels
    np.testing.assert_allclose(out.u, (out.g @ system.b.T)[:, :n].sum(1) / n)


def test_method_a_is_the_min_norm_solution_through_the_thin_svd() -> None:
    modes = _basis(300, 15, seed=4)
    system = _system(modes, 50)
    b = system.b
    c = np.random.default_rng(5).standard_normal((20, 15))
    x_roi = c @ b.T  # x_S = B c
    out = solve_contact_force(x_roi, system, fps=FPS, config=SolveConfig(residual=0.0))  # the paper's inverse
    lam = np.linalg.lstsq(b.T, c.T, rcond=None)[0].T  # min-norm λ with Bᵀλ = c, i.e. (BBᵀ)⁺ B c
    np.testing.assert_allclose(out.u, lam[:, :50].sum(1) / 50, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(out.v, lam[:, 50:].sum(1) / 50, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(out.norm, np.hypot(out.u, out.v))


def test_thin_svd_avoids_the_default_tolerance_pinv_trap() -> None:
    rng = np.random.default_rng(6)
    b = np.linalg.qr(rng.standard_normal((800, 20)))[0].astype(np.float32) * np.logspace(0, -3, 20).astype(
        np.float32
    )
    y = (b @ rng.standard_normal(20)).astype(np.float32)
    u, inv_s2 = thin_pinv_factors(b, 1e-6)
    ours = u @ (inv_s2 * (u.T @ y))
    b64 = b.astype(np.float64)
    ref = np.linalg.lstsq(b64.T, np.linalg.lstsq(b64, y.astype(np.float64), rcond=None)[0], rcond=None)[0]
    np.testing.assert_allclose(ours, ref, rtol=1e-4, atol=1e-4 * np.abs(ref).max())
    naive = np.linalg.pinv(b @ b.T, rcond=1e-15) @ y  # the 2P×2P pinv with a tiny tolerance in float32
    assert np.abs(naive).max() > 10 * np.abs(ref).max()


def test_modal_step_is_exact_and_stable() -> None:
    w, xi, dt = np.array([2.0, 900.0]), 0.1, 1 / 30
    st = modal_step(w, xi, dt)
    wd, a = w[0] * np.sqrt(1 - xi**2), xi * w[0]
    e00 = np.exp(-a * dt) * (np.cos(wd * dt) + a / wd * np.sin(wd * dt))
    assert st.e[0, 0, 0] == pytest.approx(e00, rel=1e-10)
    assert st.gamma[0, 0] == pytest.approx((1 - e00) / w[0] ** 2, rel=1e-8)  # step response of q
    assert st.gamma[0, 0] == pytest.approx(dt**2 / 2, rel=0.01)  # ≈ Δt²/2 for ωΔt ≪ 1
    assert np.max(np.abs(np.linalg.eigvals(st.e[1]))) < 1.0  # ωΔt = 30: still stable (Euler is not)


def test_velocity_and_acceleration_variants_difference_the_displacement_variant() -> None:
    modes = _basis(200, 8, seed=7)
    system = _system(modes, 25)
    x_roi = np.random.default_rng(8).standard_normal((40, 50))
    d = solve_contact_force(x_roi, system, fps=FPS, config=SolveConfig(method="disp"))
    v = solve_contact_force(x_roi, system, fps=FPS, config=SolveConfig(method="vel"))
    a = solve_contact_force(x_roi, system, fps=FPS, config=SolveConfig(method="acc"))
    np.testing.assert_allclose(v.u[1:], np.diff(d.u), atol=1e-9)
    np.testing.assert_allclose(a.u[2:], np.diff(d.u, 2), atol=1e-9)


def test_pixel_pinv_matches_per_pixel_pinv_including_degenerate_pixels() -> None:
    rng = np.random.default_rng(9)
    n, k = 50, 6
    phi = rng.standard_normal((2 * n, k))
    phi[n + 3] = 2.0 * phi[3]  # pixel 3: v row = 2·u row -> rank one
    phi[7], phi[n + 7] = 0.0, 0.0  # pixel 7: no motion at all -> zero
    phi[n + 9] = phi[9] * 1e-9  # pixel 9: nearly rank one, below rcond
    p = pixel_pinv(phi, rcond=1e-6)
    for i in range(n):
        bp = np.stack([phi[i], phi[n + i]])
        ref = (
            np.linalg.pinv(bp @ bp.T, rcond=1e-12, hermitian=True)
            if i != 9
            else np.linalg.pinv(bp @ bp.T, rcond=1e-9)
        )
        got = np.array([[p.pa[i], p.pb[i]], [p.pb[i], p.pc[i]]])
        np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-9 * np.abs(ref).max() + 1e-300)


def test_texture_solver_a_is_per_pixel_solve() -> None:
    modes = _basis(100, 5, seed=10)
    x = np.random.default_rng(11).standard_normal(200).astype(np.float32)
    tex = TextureSolver(modes, fps=FPS).frame(x)
    phi = modes.phi.astype(np.float64)
    for i in (0, 17, 99):
        bp = np.stack([phi[i], phi[100 + i]])
        ref = np.linalg.solve(bp @ bp.T, [x[i], x[100 + i]])
        np.testing.assert_allclose([tex[i], tex[100 + i]], ref, rtol=1e-4)


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match=r"solve\.method must be one of A, B, C"):
        SolveConfig(method="D")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"solve\.xi"):
        SolveConfig(xi=1.5)
