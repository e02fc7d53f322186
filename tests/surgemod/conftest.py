"""Shared fixtures for the estimator tests: the synthetic lattices."""

from __future__ import annotations

import pytest

from surgemod.synthetic import LatticeConfig, SyntheticSession, make_synthetic
from surgemod.threads import blas_threads


@pytest.fixture(scope="module", autouse=True)
def _one_blas_thread():
    """One BLAS thread in these tests (restored after each module): see surgemod/threads.py."""
    with blas_threads(1):
        yield


@pytest.fixture(scope="session")
def lattice() -> SyntheticSession:
    """The default synthetic lattice (128×128, 300 natural + 240 interaction frames), seed 0."""
    return make_synthetic(LatticeConfig(), seed=0)


@pytest.fixture(scope="session")
def small_lattice() -> SyntheticSession:
    """A small, fast lattice (64×64, 60 + 40 frames) for plumbing tests."""
    return make_synthetic(
        LatticeConfig(image_hw=(64, 64), nx=7, ny=7, n_natural=60, n_interaction=40, poke_peak_px=2.0), seed=3
    )
