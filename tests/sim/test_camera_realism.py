"""The simulated camera's realism: seeded, the size of a lab camera's noise and sway, a lens OpenCV's model recovers."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sim.camera_realism import CameraDegrader, CameraRealism, camera_realism

HW = (240, 320)
K = np.array([[300.0, 0.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])


def scene(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.standard_normal(HW).astype(np.float32), (0, 0), 2.0)
    level = (noise - noise.min()) / np.ptp(noise)
    return np.clip(np.stack([60 + 150 * level, 30 + 60 * level, 30 + 50 * level], -1), 0, 255).astype(np.uint8)


def test_clean_is_the_render_itself_and_unknown_presets_are_refused() -> None:
    im = scene()
    out = CameraDegrader(camera_realism("clean"), K, HW, seed=3).degrade([im], 0.5)
    assert out is im
    with pytest.raises(ValueError, match="expected one of clean, realistic"):
        camera_realism("cinematic")
    with pytest.raises(ValueError, match="unknown setting"):
        camera_realism("realistic", grain=1.0)
    with pytest.raises(ValueError, match="read_noise_dn"):
        CameraRealism(read_noise_dn=-1)


def test_realistic_frames_are_seeded_and_noisy_like_a_lab_camera() -> None:
    im = scene()
    real = camera_realism("realistic")
    a = CameraDegrader(real, K, HW, seed=1)
    b = CameraDegrader(real, K, HW, seed=1)
    c = CameraDegrader(real, K, HW, seed=2)
    fa = [a.degrade([im, im], k / 30) for k in range(3)]
    fb = [b.degrade([im, im], k / 30) for k in range(3)]
    fc = c.degrade([im, im], 0.0)
    assert all(np.array_equal(x, y) for x, y in zip(fa, fb, strict=True))  # same seed, same frames
    assert not np.array_equal(fa[0], fc)
    # frame-to-frame noise of a still scene, no sway: about a grey level, as a real camera's (~1.3 on footage)
    still = CameraDegrader(camera_realism("realistic", sway_px=0, drift_px=0, vibration_px=0), K, HW, seed=4)
    x, y = (still.degrade([im, im], 0.0).astype(float) for _ in range(2))
    centre = (slice(60, 180), slice(80, 240))
    noise = (x - y)[centre].std() / np.sqrt(2)
    assert 0.5 < noise < 3.0
    assert abs(x[centre].mean() - im[centre].mean()) < 0.06 * im[centre].mean()  # exposure kept
    corner = x[:20, :20].mean() / im[:20, :20].mean()
    assert corner < 0.92  # vignetting darkens the corners


def test_the_mount_sways_by_under_a_pixel_and_the_image_moves_with_it() -> None:
    real = camera_realism("realistic", full_well_e=0, read_noise_dn=0, gain_flicker=0, vignetting=0, defocus_px=0,
                          k1=0, k2=0, jpeg_quality=0)  # fmt: skip
    cam = CameraDegrader(real, K, HW, seed=5)
    shifts = np.array([cam.sway.shift_px(k / 30) for k in range(30 * 120)])
    sd = shifts.std(axis=0)
    assert np.all((0.3 < sd) & (sd < 1.0))  # rigid image motion of 0.3–1 px
    step = np.abs(np.diff(shifts, axis=0)).mean(axis=0)
    assert np.all((0.005 < step) & (step < 0.2))  # slow and fast parts, no jumps
    im = scene(1)
    cam = CameraDegrader(real, K, HW, seed=6)
    f0, s0 = cam.degrade([im], 0.0), cam.last_shift_px.copy()
    f1, s1 = cam.degrade([im], 3.0), cam.last_shift_px.copy()
    window = cv2.createHanningWindow(HW[::-1], cv2.CV_32F)
    (dx, dy), _ = cv2.phaseCorrelate(*(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY).astype(np.float32) for f in (f0, f1)), window)
    assert (dx, dy) == pytest.approx(tuple(s1 - s0), abs=0.1)


def test_the_lens_follows_opencvs_distortion_model() -> None:
    """A dot at its pinhole position lands where cv2.projectPoints puts it with the camera's coefficients."""
    real = CameraRealism(k1=-0.05, k2=0.01)
    cam = CameraDegrader(real, K, HW, seed=0)
    ys, xs = np.mgrid[0 : HW[0], 0 : HW[1]].astype(np.float64)
    for ray in ([0.45, 0.3], [-0.4, -0.28], [0.1, 0.35]):
        p_u = K[:2, :2] @ np.array(ray) + K[:2, 2]
        dot = np.exp(-((xs - p_u[0]) ** 2 + (ys - p_u[1]) ** 2) / (2 * 1.5**2))
        im = np.repeat((dot * 250).astype(np.uint8)[..., None], 3, axis=2)
        out = cam.degrade([im], 0.0)[..., 0].astype(float)
        w = out * (out > 20)
        centroid = np.array([(w * xs).sum(), (w * ys).sum()]) / w.sum()
        expect, _ = cv2.projectPoints(np.array([[*ray, 1.0]]), np.zeros(3), np.zeros(3), K, cam.dist_coeffs())
        assert centroid == pytest.approx(expect.ravel(), abs=0.15)
        assert np.linalg.norm(expect.ravel() - p_u) > 0.5  # the lens really moved it


def test_wet_glints_follow_the_surface_and_the_estimators_mask_finds_them() -> None:
    """Glints where the deformed, uneven top faces the camera; they move when it bulges; specular_mask finds them."""
    from sim.highlights import WetHighlights
    from sim.phantom import Phantom, PhantomConfig
    from surgemod.robust import RobustConfig, specular_mask

    ph = Phantom(PhantomConfig(width=320, height=240, cellcount=(4, 4, 1)))
    try:
        glints = WetHighlights(ph, seed=2)
        clean = ph.render()
        wet = glints(clean)
        truth = (wet.min(axis=2) >= 235) & (clean.min(axis=2) < 235)  # what the glints saturated
        slab = (clean.max(axis=2).astype(int) - clean.min(axis=2) > 25).sum()
        assert 0.005 < truth.sum() / slab < 0.08  # a few % of the tissue glints
        found = specular_mask(wet, RobustConfig(specular_dilate_px=0))
        assert (found & truth).sum() / (found | truth).sum() >= 0.8
        assert not specular_mask(clean).any()  # the render alone has none
        ph.set_pressure_pa(20_000.0)  # the slab bulges: the glints slide
        ph.step(150)
        moved = glints(ph.render())
        later = (moved.min(axis=2) >= 235) & ~truth
        assert later.sum() > 0.1 * truth.sum()
    finally:
        ph.close()
