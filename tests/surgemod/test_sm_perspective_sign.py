"""Issue 22: u with the right sign wherever the contact is (perspective lattice, and the modal inverse's trap).

The perspective lattice (surgemod/synthetic_perspective.py) pushes a node left or right of the image
centre with a known 3D force; the ground truth is that force projected at the contact pixel by
calibration.projection. A vertical push (into the tissue) must give u > 0 left of the centre and
u < 0 right of it, in the truth and in the estimate; a lateral push must keep its own u sign.
"""

from __future__ import annotations

import numpy as np
import pytest

from surgemod.evaluation.metrics import compare
from surgemod.masks import Roi
from surgemod.pipeline import compute_modes, estimate_forces
from surgemod.solve import RoiSystem, SolveConfig, solve_contact_force
from surgemod.synthetic import LatticeConfig
from surgemod.synthetic_perspective import SurfaceConfig, make_surface_synthetic

LEFT, RIGHT = (2, 3), (8, 3)  # nodes of an 11 × 11 lattice on 96 × 96 px: x ≈ 23 and 73 px, centre 47.5
VERTICAL, LATERAL = (0.0, 0.0, -1.0), (1.0, 0.0, -0.5)  # (u right, v up, w towards the camera)


def _session(node: tuple[int, int], force: tuple[float, float, float]):
    lat = LatticeConfig(image_hw=(96, 96), nx=11, ny=11, n_natural=160, n_interaction=120, contact_node=node)
    return make_surface_synthetic(SurfaceConfig(lattice=lat, focal_px=96.0, poke_force=force), seed=0)


@pytest.fixture(scope="module")
def sessions():
    return {(side, kind): _session(node, force) for side, node in (("left", LEFT), ("right", RIGHT))
            for kind, force in (("vertical", VERTICAL), ("lateral", LATERAL))}  # fmt: skip


@pytest.fixture(scope="module")
def modes(sessions):
    """One basis for all: the natural clip (w forced only, a pumped organ) is the same in every session."""
    first = sessions[("left", "vertical")]
    assert all(np.array_equal(s.natural_disp, first.natural_disp) for s in sessions.values())
    return compute_modes(first.natural, first.mask)


def test_projected_vertical_push_points_to_the_image_centre(sessions) -> None:
    """calibration.projection at the contact pixel: a push away from the camera moves towards the principal point."""
    left, right = sessions[("left", "vertical")].force_uv, sessions[("right", "vertical")].force_uv
    peak = int(np.argmax(np.hypot(left[:, 0], left[:, 1])))
    assert left[peak, 0] > 0 > right[peak, 0]
    assert left[peak, 1] < 0 and right[peak, 1] < 0  # both above the centre row: moving towards it is down
    np.testing.assert_allclose(left[:, 0], -right[:, 0], rtol=1e-9, atol=1e-12)  # mirror images
    lateral = sessions[("right", "lateral")].force_uv
    assert lateral[peak, 0] > 0  # the in-plane part dominates the perspective term


@pytest.mark.parametrize("kind", ["vertical", "lateral"])
@pytest.mark.parametrize("side", ["left", "right"])
def test_estimated_u_has_the_sign_of_the_projected_force(sessions, modes, side, kind) -> None:
    s = sessions[(side, kind)]
    r = estimate_forces(s.interaction, modes, Roi(box=s.roi_box(8)))
    m = compare(r.u, s.force_uv[:, 0], fps=s.interaction.fps)
    peak = int(np.argmax(np.abs(s.force_uv[:, 0])))
    late = min(peak + max(m.lag_frames, 0), len(r.u) - 1)  # the compliance estimate lags the force
    print(f"\n{side} {kind}: u NCC {m.ncc:.3f} (lag {m.lag_frames}), true u at peak {s.force_uv[peak, 0]:+.3g}, "
          f"estimate {r.u[late]:+.3g}")  # fmt: skip
    assert m.ncc >= 0.9 and 0 <= m.lag_frames <= 15
    assert np.sign(r.u[late]) == np.sign(s.force_uv[peak, 0])


def test_the_naive_baseline_is_the_rois_mean_flow_and_follows_the_lateral_push(sessions, modes) -> None:
    """ForceResult.roi_mean (what the evaluation scores beside the estimate) is the ROI's mean displacement."""
    s = sessions[("right", "lateral")]
    r = estimate_forces(s.interaction, modes, Roi(box=s.roi_box(8)))
    assert r.roi_mean is not None and r.roi_mean.shape == (s.interaction.n_frames, 2)
    m = compare(r.roi_mean[:, 0], s.force_uv[:, 0], fps=s.interaction.fps)
    assert m.ncc >= 0.9  # the lateral push drags the ROI along +u
    assert np.all(r.roi_mean[0] == 0.0)  # frame 0 is the rest reference: no displacement


def _pumped_roi_system(p: int, seed: int) -> RoiSystem:
    """An ROI basis like the phantom's at (15, 0): the coherent column moves every pixel along u:v = 1:1
    (the slab bulging or sinking) with a large ROI singular value; the complement (1, −1) is carried
    weakly (s/3) by one column, and flow-noise columns fill the rest."""
    rng = np.random.default_rng(seed)
    ones_u = np.concatenate([np.ones(p), np.zeros(p)])
    ones_v = np.concatenate([np.zeros(p), np.ones(p)])
    soft = (ones_u + ones_v) / np.sqrt(2 * p)
    stiff = (ones_u - ones_v) / np.sqrt(2 * p)
    noise = np.linalg.qr(rng.standard_normal((2 * p, 6)))[0]
    noise -= np.outer(soft, soft @ noise) + np.outer(stiff, stiff @ noise)
    b = np.column_stack([soft, stiff / 3.0, 0.2 * noise])
    return RoiSystem(rows=np.arange(2 * p), b=b, roi_flat_idx=np.arange(p), area_px=float(p),
                     omega=np.linspace(1.0, 20.0, b.shape[1]))  # fmt: skip


def test_residual_compliance_keeps_the_sign_the_pure_modal_inverse_flips() -> None:
    """The phantom's failure in miniature: the push moves the ROI along u:v = 0.6:1, the modes along 1:1.

    The pure inverse (ρ = 0) weights the complement of the modal direction by 1/s² of its weak
    column, and the complement's u has the opposite sign: u comes out inverted, as in the phantom
    (NCC −0.99 at lag 0). With the residual compliance (ρ = 1, and the default 30) u keeps the push's sign.
    """
    system = _pumped_roi_system(64, seed=1)
    p = system.n_pixels
    a = np.sin(np.linspace(0, np.pi, 60)) ** 2  # a push: rest, in, out
    x = np.zeros((60, 2 * p))
    x[:, :p] = -0.6 * a[:, None]  # right of the centre a push moves the image left (u < 0) ...
    x[:, p:] = -1.0 * a[:, None]  # ... and down (v < 0)
    x += 1e-3 * np.random.default_rng(2).standard_normal(x.shape)
    pure = solve_contact_force(x, system, fps=30.0, config=SolveConfig(residual=0.0))
    mild = solve_contact_force(x, system, fps=30.0, config=SolveConfig(residual=1.0))
    fixed = solve_contact_force(x, system, fps=30.0)
    assert SolveConfig().residual == 30.0 and mild.u[30] < 0  # ρ = 1 is enough for a 0.6 share
    assert np.corrcoef(pure.u, -a)[0, 1] < -0.9 and pure.u[30] > 0 > pure.v[30]  # u inverted: the trap
    assert fixed.u[30] < 0 and fixed.v[30] < 0
    assert compare(fixed.u, -a, fps=30.0).ncc > 0.99 and compare(fixed.v, -a, fps=30.0).ncc > 0.99
