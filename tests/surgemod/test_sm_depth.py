"""RGB-D: the normal force that 2D flow cannot see, recovered from depth aligned to colour.

A synthetic surface (:mod:`surgemod.synthetic_perspective`, exact depth) seen nearly head-on (a long
focal length: a push along the ray hardly moves in the image) is pushed straight into the tissue at
the image centre, with a little natural motion going on (0.1 px rms). The push has no in-plane part,
so an RGB-only estimate has nothing to go on beyond that motion, while the change of depth at the
tracked points (w, :mod:`surgemod.depth`) carries the whole force. The lattice is stiff (2 Hz) so that
its response follows the force (quasi-static, as tissue at the bench); on the default 0.5 Hz lattice
the displacement lags the force by 0.2 s and the in-plane analogue scores 0.83 for u, n 0.955.

RGB-only's norm is non-negative noise, whose chance correlation with the two pushes' profile is
0.04–0.40 over seeds 0–3 (0.11 for the seed here): the seed-independent claim is the amplitude one
(RGB-only responds to the push no more than to the natural motion).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from surgemod.depth import depth_displacement
from surgemod.errors import ConfigError, InputFileError
from surgemod.evaluation.metrics import compare
from surgemod.masks import Roi
from surgemod.pipeline import ModesPipelineConfig, compute_modes, contact_system, estimate_forces
from surgemod.solve import SolveConfig, solve_contact_force
from surgemod.synthetic import LatticeConfig
from surgemod.synthetic_perspective import SurfaceConfig, make_surface_synthetic

NORMAL = (0.0, 0.0, -1.0)  # (u right, v up, w towards the camera): straight into the tissue


@pytest.fixture(scope="module")
def pushed():
    lat = LatticeConfig(image_hw=(96, 96), nx=11, ny=11, n_natural=160, n_interaction=120, contact_node=(5, 5),
                        background_rms_px=0.1, f_low_hz=2.0)  # fmt: skip
    cfg = SurfaceConfig(lattice=lat, focal_px=2000.0, poke_force=NORMAL, natural="all", poke_peak_w_px=3.0,
                        depth_m=0.15)  # fmt: skip
    s = make_surface_synthetic(cfg, seed=0)
    rgbd = compute_modes(s.natural, s.mask)  # the clip has depth: an RGB-D basis by default
    rgb = compute_modes(s.natural, s.mask, config=ModesPipelineConfig(depth=False))
    return s, rgbd, rgb


def test_an_rgbd_clip_gives_a_three_component_basis_and_an_rgb_only_one_on_request(pushed):
    s, rgbd, rgb = pushed
    n = int(s.mask.sum())
    assert rgbd.has_depth and rgbd.phi.shape[0] == 3 * n and rgbd.channels == 3
    assert not rgb.has_depth and rgb.phi.shape[0] == 2 * n
    gram = rgbd.phi.T.astype(np.float64) @ rgbd.phi
    np.testing.assert_allclose(gram, np.eye(rgbd.n_modes), atol=1e-4)  # orthonormal over all three components


def test_normal_only_push_rgb_only_sees_nothing_rgbd_recovers_n(pushed):
    s, rgbd, rgb = pushed
    assert s.force_n is not None and s.force_n.max() > 0 and np.abs(s.force_uv).max() < 1e-9 * s.force_n.max()
    roi = Roi(box=s.roi_box(4))
    only_rgb = estimate_forces(s.interaction, rgb, roi)
    with_depth = estimate_forces(s.interaction, rgbd, roi)
    assert only_rgb.n is None and only_rgb.norm3 is None  # RGB-only: n absent, not zero
    cc_rgb = compare(only_rgb.norm, s.force_n, fps=s.interaction.fps).ncc
    cc_n = compare(with_depth.n, s.force_n, fps=s.interaction.fps)
    assert cc_rgb < 0.3, cc_rgb
    assert cc_n.ncc >= 0.95 and abs(cc_n.lag_s) < 0.15, cc_n
    assert float(np.corrcoef(with_depth.n, s.force_n)[0, 1]) > 0.9  # positive into the tissue
    pushing = s.force_n > 0.5 * s.force_n.max()
    resting = s.force_n == 0
    assert only_rgb.norm[pushing].mean() < 1.5 * only_rgb.norm[resting].mean()  # no response to the push
    assert with_depth.n[pushing].mean() > 10 * np.abs(with_depth.n[resting]).mean()
    np.testing.assert_allclose(with_depth.norm3, np.sqrt(with_depth.u**2 + with_depth.v**2 + with_depth.n**2))


def test_n_comes_from_the_wider_depth_region_and_u_v_from_the_roi_itself(pushed):
    """n is solved from the w of a region ``depth_roi_scale`` × the ROI (depth is the noisier signal), u and v
    from the ROI's pixels; with a residual compliance that dominates, method A is each region's mean (× 1/(ρs₀²))."""
    s, rgbd, rgb = pushed
    roi = Roi(box=s.roi_box(4))
    own = contact_system(rgbd, roi, SolveConfig(depth_roi_scale=1.0))
    wide = contact_system(rgbd, roi, SolveConfig())  # default: twice the width and height
    p = own.n_pixels
    assert wide.n_pixels == p and own.n_depth_rows == p and wide.n_depth_rows == 4 * p  # the box lies in the organ
    np.testing.assert_array_equal(wide.rows[: 2 * p], own.rows[: 2 * p])
    assert wide.depth_area_px == 4 * roi.area_px and contact_system(rgb, roi, SolveConfig()).n_depth_rows == 0
    x = np.random.default_rng(0).standard_normal((5, len(wide.rows))).astype(np.float32)
    cf = solve_contact_force(x, wide, fps=30.0, config=SolveConfig(residual=1e6))
    scale = cf.u / (x[:, :p].sum(1) / roi.area_px)
    np.testing.assert_allclose(scale, scale[0], rtol=1e-3)
    np.testing.assert_allclose(cf.n / (x[:, 2 * p :].sum(1) / wide.depth_area_px), scale[0], rtol=1e-3)
    with pytest.raises(ConfigError, match="depth_roi_scale"):
        SolveConfig(depth_roi_scale=0.5)


def test_rgbd_forces_csv_has_n_and_norm3_and_rgb_only_has_neither(pushed, tmp_path):
    import pandas as pd

    s, rgbd, rgb = pushed
    roi = Roi(box=s.roi_box(4))
    estimate_forces(s.interaction, rgbd, roi).write_csv(tmp_path / "d.csv")
    estimate_forces(s.interaction, rgb, roi).write_csv(tmp_path / "c.csv")
    d, c = pd.read_csv(tmp_path / "d.csv"), pd.read_csv(tmp_path / "c.csv")
    assert list(d.columns) == ["t_ns", "t_s", "u", "v", "norm", "reliable_fraction", "n", "norm3"]
    assert list(c.columns) == ["t_ns", "t_s", "u", "v", "norm", "reliable_fraction"]
    assert '"n": "force along the camera ray' in (tmp_path / "d.json").read_text()


def test_rgbd_modes_on_an_rgb_only_clip_is_a_clear_error(pushed):
    s, rgbd, _ = pushed
    with pytest.raises(InputFileError, match="the modes are RGB-D .* but this clip has no depth"):
        estimate_forces(replace(s.interaction, depth=None), rgbd, Roi(box=s.roi_box(6)))
    with pytest.raises(InputFileError, match="needs depth aligned to the frames"):
        compute_modes(replace(s.natural, depth=None), s.mask, config=ModesPipelineConfig(depth=True))


def test_w_follows_the_tracked_point_and_ignores_holes():
    z0 = np.full((20, 20), 0.2, np.float32)
    z0[:, 10:] = 0.1  # a step: near on the right
    zt = np.roll(z0, 2, axis=1)  # the scene moved 2 px right, no depth change of any point
    zt[:, :2] = 0.2
    flow = np.zeros((20, 20, 2), np.float32)
    flow[..., 0] = 2.0
    w, ok = depth_displacement(zt, z0, flow, fx_px=100.0)
    assert np.allclose(w[ok], 0.0, atol=1e-4) and ok[:, :17].all()  # tracked: no spurious w at the step
    zt[5, 7] = 0.0  # a hole where pixel (5, 5) now is
    w, ok = depth_displacement(zt, z0, flow, fx_px=100.0)
    assert not ok[5, 5] and w[5, 5] == 0.0 and ok[5, 3]
    w, ok = depth_displacement(zt, z0, flow, fx_px=100.0, camera_shift_px=(0.0, 1.0))  # the stabiliser moved it
    assert not ok[4, 5] and ok[5, 5]


def test_the_reference_depth_averages_the_first_frames_so_its_noise_is_no_fixed_offset_of_w():
    """A still, textured plane with 0.5 mm of range noise a frame: against frame 0 alone, that frame's
    noise stays in every w as one pattern (its time mean); against the mean of the first 15 frames it
    is under half as large, while each frame's own noise is as before."""
    from surgemod.clip import Clip
    from surgemod.displacement import iter_displacements
    from surgemod.filtering import FilterConfig

    rng = np.random.default_rng(3)
    t, hw = 60, (64, 64)
    texture = (rng.uniform(40, 215, (16, 16, 3))).astype(np.uint8)
    frame = np.kron(texture, np.ones((4, 4, 1), np.uint8))
    depth = (0.2 + rng.normal(0.0, 0.0005, (t, *hw))).astype(np.float32)
    clip = Clip(frames=np.repeat(frame[None], t, axis=0), fps=30.0, t_ns=np.arange(t, dtype=np.int64) * 33_333_333,
                depth=depth, fx_px=600.0)  # fmt: skip
    mask = np.zeros(hw, bool)
    mask[8:56, 8:56] = True
    n = int(mask.sum())

    def pattern(frames: int) -> tuple[float, float]:
        """(rms of w's time mean over frames 20..: the fixed part, mean rms of w per frame)."""
        ws = [d.x[2 * n:] for d in iter_displacements(clip, mask, depth=True,
                                                        filtering=FilterConfig(depth_reference_frames=frames))
              if d.index >= 20]  # fmt: skip
        ws = np.asarray(ws, np.float64)
        return float(np.sqrt(np.mean(ws.mean(axis=0) ** 2))), float(np.sqrt(np.mean(ws**2)))

    one, one_total = pattern(1)
    fifteen, fifteen_total = pattern(15)
    assert one > 0.05, one  # the noise is there to see: 0.5 mm at 0.2 m is 1.5 px before smoothing
    assert fifteen < 0.45 * one, (fifteen, one)
    assert fifteen_total < one_total
    with pytest.raises(ConfigError, match="depth_reference_frames"):
        FilterConfig(depth_reference_frames=0)
