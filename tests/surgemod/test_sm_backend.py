"""numpy and torch backends give the same numbers on the CPU (float tolerance)."""

from __future__ import annotations

import numpy as np
import pytest

from surgemod.backend import NumpyBackend, get_backend
from surgemod.errors import ConfigError
from surgemod.masks import Roi
from surgemod.modes import ModeConfig, StreamingModes, modes_from_displacements
from surgemod.solve import SolveConfig, roi_system, solve_contact_force
from surgemod.texture import TextureSolver

pytest.importorskip("torch")


@pytest.fixture(scope="module")
def data(small_lattice):
    s = small_lattice
    return s, s.true_displacement(s.natural_disp), s.true_displacement(s.interaction_disp)


@pytest.fixture(scope="module")
def torch_be():
    return get_backend("torch", device="cpu")


def test_full_and_streaming_modes_match(data, torch_be) -> None:
    s, xn, _ = data
    cfg = ModeConfig(k=8, chunk_dofs=1000)
    ref = s.natural.frames[0]
    a = modes_from_displacements(xn, fps=30.0, mask=s.mask, ref_frame=ref, config=cfg, backend=NumpyBackend())
    b = modes_from_displacements(xn, fps=30.0, mask=s.mask, ref_frame=ref, config=cfg, backend=torch_be)
    np.testing.assert_array_equal(a.bins, b.bins)
    np.testing.assert_allclose(a.phi, b.phi, atol=1e-4)
    np.testing.assert_allclose(a.power, b.power, rtol=1e-4)
    sm = StreamingModes(n_frames=len(xn), n_dof=xn.shape[1], fps=30.0, config=cfg, backend=torch_be)
    for row in xn:
        sm.update(row)
    c = sm.finish(mask=s.mask, ref_frame=ref)
    np.testing.assert_allclose(c.phi, a.phi, atol=2e-4)


@pytest.mark.parametrize("method", ["A", "B", "C", "vel"])
def test_solves_and_textures_match(data, torch_be, method: str) -> None:
    s, xn, xi = data
    modes = modes_from_displacements(
        xn, fps=30.0, mask=s.mask, ref_frame=s.natural.frames[0], config=ModeConfig(k=8)
    )
    roi = Roi(box=s.roi_box(6))
    system = roi_system(modes, roi.pixels_in(s.mask), area_px=roi.area_px)
    q = xi @ modes.phi
    cfg = SolveConfig(method=method)
    a = solve_contact_force(
        xi[:, system.rows], system, fps=30.0, config=cfg, q_full=q, backend=NumpyBackend()
    )
    b = solve_contact_force(xi[:, system.rows], system, fps=30.0, config=cfg, q_full=q, backend=torch_be)
    scale = np.abs(a.norm).max()
    assert scale > 0
    np.testing.assert_allclose(b.u, a.u, atol=1e-9 * scale)
    np.testing.assert_allclose(b.v, a.v, atol=1e-9 * scale)
    ta, tb = (
        TextureSolver(modes, fps=30.0, config=cfg),
        TextureSolver(modes, fps=30.0, config=cfg, backend=torch_be),
    )
    for i in (5, 20):
        kw = {"q_pred": None if a.q_pred is None else a.q_pred[i], "g": None if a.g is None else a.g[i]}
        fa, fb = ta.frame(xi[i], **kw), tb.frame(xi[i], **kw)
        np.testing.assert_allclose(fb, fa, rtol=1e-5, atol=1e-6 * np.abs(fa).max())


def test_backend_names() -> None:
    assert get_backend("auto").name in ("numpy", "torch")
    with pytest.raises(ConfigError, match="backend must be one of numpy, torch, auto"):
        get_backend("jax")
