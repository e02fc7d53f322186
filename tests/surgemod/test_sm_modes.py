"""Mode extraction: frequencies, phase rotation, orthonormality, streaming = full FFT, file round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from surgemod.errors import ClipTooShortError, ModesFileError
from surgemod.modes import ModeBasis, ModeConfig, StreamingModes, modes_from_displacements, rotate_to_real

FPS = 30.0


def _mask(n: int) -> np.ndarray:
    m = np.zeros((8, 16), bool)
    m.ravel()[:n] = True
    return m


def _standing_waves(
    t: int, d: int, rng: np.random.Generator, bins: list[int]
) -> tuple[np.ndarray, np.ndarray]:
    """x_t = Σ_j s_j cos(2π b_j t/T + φ_j) with real shapes s_j, plus a little noise: (T, d), shapes (d, J)."""
    shapes = rng.standard_normal((d, len(bins)))
    tt = np.arange(t)
    x = sum(
        np.outer(np.cos(2 * np.pi * b * tt / t + rng.uniform(0, 2 * np.pi)), shapes[:, j])
        for j, b in enumerate(bins)
    )
    x = x + 0.01 * rng.standard_normal((t, d))
    return x.astype(np.float32), shapes


def test_bin_frequencies_and_real_shapes_are_recovered() -> None:
    rng = np.random.default_rng(0)
    t, n = 120, 64
    x, shapes = _standing_waves(t, 2 * n, rng, bins=[4, 9])
    modes = modes_from_displacements(
        x,
        fps=FPS,
        mask=_mask(n),
        ref_frame=np.zeros((8, 16, 3), np.uint8),
        config=ModeConfig(k=2, selection="peaks", window="none"),
    )
    assert list(modes.bins) == [4, 9]
    np.testing.assert_allclose(modes.freqs_hz, [4 * FPS / t, 9 * FPS / t])  # f_k = k·fps/T, no second 2π
    np.testing.assert_allclose(modes.omega, 2 * np.pi * modes.freqs_hz)
    # the first column is the (normalised) real shape of bin 4 up to sign: rotation keeps the sign pattern
    s0 = shapes[:, 0] / np.linalg.norm(shapes[:, 0])
    assert abs(float(modes.phi[:, 0] @ s0)) > 0.999
    assert int(np.argmax(modes.power[1:])) + 1 in (4, 9)


def test_rotation_to_real_keeps_sign_where_abs_would_not() -> None:
    shape = np.array([1.0, -2.0, 0.5, -0.25])
    u = (shape * np.exp(1j * 0.7))[None, :]  # a standing mode with an arbitrary common phase
    cols, _ = rotate_to_real(u.real, u.imag)
    r = cols[:, 0] / np.sign(cols[0, 0])
    np.testing.assert_allclose(r, shape, atol=1e-12)
    assert np.any(r < 0)  # |U_k| would have lost these signs


def test_basis_is_orthonormal_and_dc_dropped(lattice) -> None:
    x = lattice.true_displacement(lattice.natural_disp)
    modes = modes_from_displacements(x, fps=FPS, mask=lattice.mask, ref_frame=lattice.natural.frames[0])
    assert modes.n_modes == 20 and 0 not in modes.bins
    np.testing.assert_allclose(modes.phi.T.astype(np.float64) @ modes.phi, np.eye(20), atol=1e-5)


@pytest.mark.parametrize(
    "cfg",
    [
        ModeConfig(k=6),
        ModeConfig(k=6, window="none"),
        ModeConfig(k=4, selection="peaks"),
        ModeConfig(k=3, components="split"),
    ],
    ids=["bins-hann", "bins-none", "peaks", "split"],
)
def test_streaming_equals_full_fft(cfg: ModeConfig) -> None:
    rng = np.random.default_rng(5)
    t, n = 90, 100
    x, _ = _standing_waves(t, 2 * n, rng, bins=[2, 5, 7, 11])
    x += 0.3  # a static offset: removed exactly on both paths
    mask, ref = _mask(n), np.zeros((8, 16, 3), np.uint8)
    full = modes_from_displacements(
        x, fps=FPS, mask=mask, ref_frame=ref, config=ModeConfig(**{**cfg.__dict__, "chunk_dofs": 37})
    )
    acc = StreamingModes(n_frames=t, n_dof=2 * n, fps=FPS, config=cfg)
    for row in x:
        acc.update(row)
    stream = acc.finish(mask=mask, ref_frame=ref)
    assert list(stream.bins) == list(full.bins)
    np.testing.assert_allclose(stream.phi, full.phi, atol=2e-4)
    np.testing.assert_allclose(stream.power[stream.bins], full.power[full.bins], rtol=1e-3)


def test_short_clip_is_refused() -> None:
    with pytest.raises(ClipTooShortError, match="needs at least 40"):
        modes_from_displacements(
            np.zeros((39, 8), np.float32), fps=FPS, mask=_mask(4), ref_frame=np.zeros((8, 16, 3), np.uint8)
        )
    with pytest.raises(ClipTooShortError):
        StreamingModes(n_frames=10, n_dof=8, fps=FPS, config=ModeConfig(k=6))


def test_save_load_round_trip(tmp_path: Path, lattice) -> None:
    x = lattice.true_displacement(lattice.natural_disp)
    modes = modes_from_displacements(
        x, fps=FPS, mask=lattice.mask, ref_frame=lattice.natural.frames[0], config=ModeConfig(k=8)
    )
    path = tmp_path / "modes.npz"
    modes.save(path)
    back = ModeBasis.load(path)
    np.testing.assert_array_equal(back.phi, modes.phi)
    np.testing.assert_array_equal(back.mask, modes.mask)
    np.testing.assert_array_equal(back.bins, modes.bins)
    np.testing.assert_allclose(back.power, modes.power)
    assert back.fps == FPS and back.n_frames == 300 and back.window == "hann"
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ModesFileError):
        ModeBasis.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ModesFileError, match="missing"):
        ModeBasis.load(tmp_path / "other.npz")
