"""End to end on the synthetic lattice rendered as video: flow → modes → force, scored against the truth."""

from __future__ import annotations

import numpy as np
import pytest

from surgemod.evaluation.metrics import compare
from surgemod.masks import Roi
from surgemod.modes import ModeConfig
from surgemod.pipeline import EstimateConfig, ModesPipelineConfig, compute_modes, estimate_forces
from surgemod.solve import SolveConfig


@pytest.fixture(scope="module")
def lattice_modes(lattice):
    return compute_modes(
        lattice.natural, lattice.mask
    )  # streaming K = 20, DIS medium, FB + photometric checks


def test_estimator_a_tracks_the_true_force_norm(lattice, lattice_modes) -> None:
    result = estimate_forces(lattice.interaction, lattice_modes, Roi(box=lattice.roi_box(8)))
    m = compare(result.norm, lattice.force_norm, fps=lattice.interaction.fps)
    print(
        f"\nsynthetic lattice, estimator A, K=20: max NCC {m.ncc:.3f} at lag {m.lag_frames} frames ({m.lag_s:.3f} s)"
    )
    assert m.ncc >= 0.9
    assert 0 <= m.lag_frames <= 20  # compliance lags the force by the tissue response time; never leads
    assert np.all(np.diff(result.t_ns) > 0) and len(result.t_ns) == lattice.interaction.n_frames
    u = compare(result.u, lattice.force_uv[:, 0], fps=30.0)
    v = compare(result.v, lattice.force_uv[:, 1], fps=30.0)
    print(f"  u NCC {u.ncc:.3f} (lag {u.lag_frames}), v NCC {v.ncc:.3f} (lag {v.lag_frames})")
    assert v.ncc >= 0.9  # v carries most of the applied force (direction −60°)


def test_no_contact_control_stays_flat(lattice, lattice_modes) -> None:
    rest = lattice.interaction.slice(0, 12)  # the first frames are before the first poke
    result = estimate_forces(rest, lattice_modes, Roi(box=lattice.roi_box(8)))
    poke = estimate_forces(lattice.interaction.slice(0, 80), lattice_modes, Roi(box=lattice.roi_box(8)))
    assert result.norm.max() < 0.1 * poke.norm.max()


@pytest.mark.slow
def test_method_table_on_the_lattice(lattice, lattice_modes) -> None:
    """All estimators side by side (the ordering the spec expects: C and A good, velocity/acceleration poor)."""
    rows = {}
    for method in ("A", "B", "C", "disp", "vel", "acc"):
        r = estimate_forces(
            lattice.interaction,
            lattice_modes,
            Roi(box=lattice.roi_box(8)),
            config=EstimateConfig(solve=SolveConfig(method=method)),
        )
        rows[method] = compare(r.norm, lattice.force_norm, fps=30.0)
    print("\n" + "\n".join(f"{k:5s} NCC {m.ncc:.3f} lag {m.lag_frames:+d}" for k, m in rows.items()))
    assert rows["C"].ncc >= 0.9 and rows["A"].ncc >= 0.9
    assert rows["acc"].ncc < rows["A"].ncc


def test_full_fft_and_streaming_pipelines_agree(small_lattice) -> None:
    s = small_lattice
    cfg = ModesPipelineConfig(modes=ModeConfig(k=6))
    full = compute_modes(s.natural, s.mask, config=ModesPipelineConfig(modes=cfg.modes, streaming=False))
    stream = compute_modes(s.natural, s.mask, config=cfg)
    np.testing.assert_array_equal(full.bins, stream.bins)
    np.testing.assert_allclose(full.phi, stream.phi, atol=2e-4)
