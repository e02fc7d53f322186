"""Robustness to real footage on constructed cases: a known camera shift removed, highlights and a tool masked."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from surgemod.clip import Clip
from surgemod.displacement import iter_displacements
from surgemod.robust import InstrumentMask, RobustConfig, reference_region, specular_mask

HW = (240, 320)


def speckle(seed: int = 0) -> np.ndarray:
    """A smooth random texture in [0, 1], (H, W) float32: what the flow tracks."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.standard_normal(HW).astype(np.float32), (0, 0), 2.0)
    return (noise - noise.min()) / np.ptp(noise)


def colour(level: np.ndarray) -> np.ndarray:
    """Texture levels as reddish tissue, (H, W, 3) uint8 RGB."""
    rgb = np.stack([120 + 110 * level, 40 + 60 * level, 40 + 50 * level], axis=-1)
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def tissue(seed: int = 0) -> np.ndarray:
    return colour(speckle(seed))


def shifted(level: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """``level`` translated by exactly (dx right, dy down) px (a phase ramp: no interpolation error)."""
    fy = np.fft.fftfreq(level.shape[0])[:, None]
    fx = np.fft.fftfreq(level.shape[1])[None]
    return np.real(np.fft.ifft2(np.fft.fft2(level) * np.exp(-2j * np.pi * (fx * dx + fy * dy)))).astype(np.float32)


def poked(level: np.ndarray, centre: tuple[float, float], depth_px: float) -> np.ndarray:
    """The texture pulled down around ``centre`` by a Gaussian bump of ``depth_px`` (a local contact)."""
    ys, xs = np.mgrid[0 : HW[0], 0 : HW[1]].astype(np.float32)
    g = np.exp(-((xs - centre[0]) ** 2 + (ys - centre[1]) ** 2) / (2 * 8.0**2)).astype(np.float32)
    return cv2.remap(level, xs, ys - depth_px * g, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


def test_a_known_camera_shift_is_removed_to_within_5_hundredths_of_a_pixel() -> None:
    """Camera drift of (0.6, −0.4) px on top of a local poke: the reference region reads ~0 after removal."""
    base = speckle()
    shifts = [(0.0, 0.0), (0.3, -0.2), (0.6, -0.4), (0.45, -0.1), (-0.2, 0.35)]
    frames = [colour(shifted(poked(base, (160, 120), 1.5 * (i > 0)), dx, dy)) for i, (dx, dy) in enumerate(shifts)]
    clip = Clip.from_array(np.stack(frames), fps=30.0)
    organ = np.zeros(HW, bool)
    organ[20:-20, 20:-20] = True
    roi = np.zeros(HW, bool)
    roi[110:131, 150:171] = True
    ref = reference_region(organ, roi)
    assert not (ref & roi).any() and ref.sum() > 0.5 * organ.sum()
    n = int(organ.sum())
    on = list(iter_displacements(clip, organ, reference=ref))
    off = list(iter_displacements(clip, organ, robust=RobustConfig.off(), reference=ref))
    still_frames = [colour(poked(base, (160, 120), 1.5 * (i > 0))) for i in range(len(shifts))]
    still = list(iter_displacements(Clip.from_array(np.stack(still_frames), fps=30.0), organ, reference=ref))
    in_ref = ref[organ]
    for i, (dx, dy) in enumerate(shifts[1:], start=1):
        assert on[i].shift_px == pytest.approx((dx, dy), abs=0.05)
        u, v = on[i].x[:n][in_ref], on[i].x[n:][in_ref]
        assert abs(np.median(u)) < 0.05 and abs(np.median(v)) < 0.05  # v up: the drift is gone in both axes
        u_off, v_off = off[i].x[:n][in_ref], off[i].x[n:][in_ref]
        assert np.median(u_off) == pytest.approx(dx, abs=0.05) and np.median(v_off) == pytest.approx(-dy, abs=0.05)
        assert off[i].shift_px == (0.0, 0.0)
        # the poke is kept: the ROI still moves down (v < 0, v up), by what it moves with a still camera
        poke_v = on[i].x[n:][roi[organ]].mean()
        assert poke_v < -0.3 and poke_v == pytest.approx(still[i].x[n:][roi[organ]].mean(), abs=0.05)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def test_a_specular_highlight_is_masked_with_iou_above_0_8() -> None:
    frame = tissue(1)
    ys, xs = np.mgrid[0 : HW[0], 0 : HW[1]]
    truth = ((xs - 180) / 12.0) ** 2 + ((ys - 100) / 6.0) ** 2 <= 1.0  # an elongated wet glint
    frame[truth] = (252, 250, 248)
    found = specular_mask(frame)
    core = specular_mask(frame, RobustConfig(specular_dilate_px=0))
    assert iou(core, truth) >= 0.8
    assert found[truth].all() and not found[:60].any()  # the dilation covers the edge, nothing far away
    assert not specular_mask(tissue(1)).any()  # bright red tissue is not a highlight


def test_highlights_carry_no_weight_in_the_displacement() -> None:
    """A glint that slides over still tissue: with the mask the tissue under it reads ~0, without it moves."""
    base = tissue(2)
    frames = []
    for i in range(4):
        f = base.copy()
        cv2.circle(f, (120 + 3 * i, 120), 6, (253, 253, 253), -1)
        frames.append(f)
    clip = Clip.from_array(np.stack(frames), fps=30.0)
    organ = np.ones(HW, bool)
    near = np.zeros(HW, bool)
    near[112:129, 112:140] = True
    n = int(organ.sum())
    on = list(iter_displacements(clip, organ, robust=RobustConfig(global_motion=False)))[-1]
    off = list(iter_displacements(clip, organ, robust=RobustConfig.off()))[-1]
    mag_on = np.hypot(on.x[:n], on.x[n:])[near.ravel()]
    mag_off = np.hypot(off.x[:n], off.x[n:])[near.ravel()]
    assert mag_on.max() < 0.5 * mag_off.max() and on.reliable_fraction < off.reliable_fraction


def test_a_grey_instrument_on_plain_video_is_masked_with_iou_above_0_8() -> None:
    frame = tissue(3)
    truth = np.zeros(HW, bool)
    pts = np.array([[140, 0], [168, 0], [164, 140], [144, 140]], np.int32)  # a shaft coming in from the top
    cv2.fillPoly(truth.view(np.uint8), [pts], 1)
    shade = np.linspace(90, 170, HW[1]).astype(np.uint8)  # metal, lit from one side
    frame[truth] = np.stack([shade, shade + 5 * (shade < 250), shade], axis=-1)[None].repeat(HW[0], 0)[truth]
    found = InstrumentMask(dilate_px=0)(0, frame)
    assert iou(found, truth) >= 0.8
    assert not InstrumentMask()(0, tissue(3)).any()  # tissue alone: no tool
    black = tissue(3)
    black[:, :20] = 0  # a dark background at the border is not an instrument
    assert not InstrumentMask()(0, black).any()


def test_modes_of_a_clip_with_only_camera_noise_say_so_plainly() -> None:
    """A still scene seen through a noisy sensor: no motion above the noise floor, and the message says so."""
    from surgemod.errors import NoMotionError
    from surgemod.modes import ModeConfig
    from surgemod.pipeline import ModesPipelineConfig, compute_modes

    rng = np.random.default_rng(5)
    base = speckle(4)
    organ = np.zeros(HW, bool)
    organ[40:200, 60:260] = True
    cfg = ModesPipelineConfig(modes=ModeConfig(k=5))

    def noisy(level: np.ndarray) -> np.ndarray:
        return np.clip(colour(level).astype(np.float32) + rng.normal(0, 1.5, (*HW, 3)), 0, 255).astype(np.uint8)

    still = np.stack([noisy(base) for _ in range(40)])
    with pytest.raises(NoMotionError, match="no motion above the noise floor.*longer clip"):
        compute_modes(Clip.from_array(still, fps=20.0), organ, config=cfg)
    # the same camera, the tissue breathing by 0.4 px at bin 2: modes are built
    ys = np.arange(HW[0], dtype=np.float32)[:, None] * np.ones(HW[1], np.float32)
    xs = np.ones(HW[0], np.float32)[:, None] * np.arange(HW[1], dtype=np.float32)
    breathing = []
    for i in range(40):
        a = 0.4 * np.sin(2 * np.pi * 2 * i / 40) * np.exp(-((xs - 160) ** 2 + (ys - 120) ** 2) / (2 * 60.0**2))
        breathing.append(noisy(cv2.remap(base, xs, ys - a.astype(np.float32), cv2.INTER_CUBIC)))
    basis = compute_modes(Clip.from_array(np.stack(breathing), fps=20.0), organ, config=cfg)
    assert basis.n_modes > 0


def test_a_roi_the_tool_hides_says_so(small_lattice) -> None:
    """The force of a ROI under the instrument rests on filled-in flow: the result warns; a clear ROI does not."""
    from surgemod.flow import ArrayToolMask
    from surgemod.masks import Roi
    from surgemod.modes import ModeConfig
    from surgemod.pipeline import ModesPipelineConfig, compute_modes, estimate_forces

    s = small_lattice
    modes = compute_modes(s.natural, s.mask, config=ModesPipelineConfig(modes=ModeConfig(k=5)))
    x, y = (int(round(c)) for c in s.contact_xy)
    roi = Roi(box=(x - 4, y - 4, 9, 9))
    clear = estimate_forces(s.interaction, modes, roi)
    assert clear.warnings() == [] and clear.roi_reliable_fraction is not None
    covered = np.zeros((s.interaction.n_frames, *s.mask.shape), bool)
    covered[:, y - 6 : y + 7, x - 6 : x + 7] = True  # a tool tip over the whole ROI in every frame
    hidden = estimate_forces(s.interaction, modes, roi, tool_mask=ArrayToolMask(masks=covered))
    (warning,) = hidden.warnings()
    assert "ROI is mostly masked" in warning and float(np.median(hidden.roi_reliable_fraction[1:])) < 0.5


def test_the_force_low_pass_keeps_a_poke_and_the_pump_and_cuts_white_noise() -> None:
    """Constructed: a 1 s plateau plus a 2 Hz square ripple, plus white noise; frame by frame = whole series."""
    from surgemod.pipeline import smoothed_force
    from surgemod.robust import ForceLowPass, force_lowpass

    fps, t = 30.0, np.arange(300) / 30.0
    force = ((t > 3) & (t < 4)).astype(float) + 0.2 * np.sign(np.sin(2 * np.pi * 2.0 * t))
    noise = np.random.default_rng(0).standard_normal(t.size) * 0.1
    u, v, _ = smoothed_force(force + noise, np.zeros_like(t), RobustConfig(), fps)
    clean, _, _ = smoothed_force(force, np.zeros_like(t), RobustConfig(), fps)
    assert np.std(u - clean) < 0.7 * np.std(noise)  # (linear) white noise: 5 of its 15 Hz pass, σ × 0.6
    assert np.corrcoef(clean[1:], force[:-1])[0, 1] > 0.95  # the plateau and the 2 Hz ripple pass, a frame late
    assert np.all(v == 0)
    live = ForceLowPass(5.0, fps=fps)
    per_frame = np.vstack([live(np.array([[a, b]])) for a, b in zip(force + noise, np.zeros_like(t), strict=True)])
    np.testing.assert_allclose(per_frame[:, 0], u, rtol=0, atol=1e-12)  # the live estimate's way: the same numbers
    assert force_lowpass(RobustConfig(lowpass_hz=None), fps) is None and force_lowpass(RobustConfig(), 10.0) is None
    raw_u, _, _ = smoothed_force(force + noise, np.zeros_like(t), RobustConfig(lowpass_hz=None), fps)
    assert np.array_equal(raw_u, force + noise)
    with pytest.raises(Exception, match="lowpass_hz"):
        RobustConfig(lowpass_hz=0.0)


def test_the_registration_resamples_with_the_interpolation_asked_for_and_refuses_an_unknown_one() -> None:
    import argparse

    from surgemod.errors import ConfigError
    from surgemod.robust import Stabiliser, add_robust_arguments, robust_from_args

    region = np.zeros(HW, bool)
    region[40:200, 60:260] = True
    rest, moved = tissue(3), colour(shifted(speckle(3), 0.5, -0.25))  # the scene moved right and up
    backs = {}
    for name in ("linear", "cubic", "lanczos"):
        stab = Stabiliser(region, interpolation=name)
        stab(rest)
        backs[name], shift = stab(moved)
        assert shift == pytest.approx((0.5, -0.25), abs=0.02)
    assert not np.array_equal(backs["linear"], backs["cubic"]) and not np.array_equal(backs["cubic"], backs["lanczos"])
    assert RobustConfig().register_interpolation == "linear"
    with pytest.raises(ConfigError, match="register_interpolation"):
        RobustConfig(register_interpolation="nearest")  # type: ignore[arg-type]
    p = argparse.ArgumentParser()
    add_robust_arguments(p)
    assert robust_from_args(p.parse_args(["--register-interpolation", "cubic"])).register_interpolation == "cubic"
    assert robust_from_args(p.parse_args([])) == RobustConfig()
