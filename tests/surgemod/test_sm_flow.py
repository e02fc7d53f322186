"""Optical flow: known shifts, the v-up convention, warm-started reference flow, reliability, tool mask, RAFT."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from surgemod.clip import Clip
from surgemod.errors import MissingDependencyError
from surgemod.filtering import contrast_weight, masked_vector, normalized_convolution, unmask
from surgemod.flow import ArrayToolMask, ColourToolMask, FlowConfig, forward_backward_reliability, iter_flow
from surgemod.synthetic import speckle_texture

HW = (96, 128)


def _shifted(tex: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """Content moved by (dx right, dy down) px."""
    m = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(
        tex, m, (tex.shape[1], tex.shape[0]), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT
    )


@pytest.fixture(scope="module")
def tex() -> np.ndarray:
    return speckle_texture(7, HW, blob_px=1.5)


@pytest.mark.parametrize("method", ["dis", "farneback"])
def test_known_shift_and_v_up(tex: np.ndarray, method: str) -> None:
    frames = np.stack([tex, _shifted(tex, 1.5, -0.75)])  # right 1.5 px and up 0.75 px
    ff = list(iter_flow(Clip.from_array(frames, fps=30.0), config=FlowConfig(method=method)))
    assert np.all(ff[0].flow == 0)
    uv = ff[1].uv()[:, 16:-16, 16:-16]
    assert np.median(uv[0]) == pytest.approx(1.5, abs=0.1)  # px
    assert np.median(uv[1]) == pytest.approx(0.75, abs=0.1)  # v up: content moved up -> v > 0


def test_flow_is_relative_to_the_reference_frame(tex: np.ndarray) -> None:
    shifts = np.linspace(0, 6, 13)  # 0.5 px per frame, 6 px in total: a velocity would stay at 0.5
    frames = np.stack([_shifted(tex, s, 0.0) for s in shifts])
    last = list(iter_flow(Clip.from_array(frames, fps=30.0)))[-1]
    assert np.median(last.uv()[0][16:-16, 16:-16]) == pytest.approx(6.0, abs=0.15)


def test_forward_backward_marks_an_occlusion(tex: np.ndarray) -> None:
    cur = _shifted(tex, 1.0, 0.0)
    rng = np.random.default_rng(0)
    cur[30:60, 40:80] = rng.integers(0, 255, (30, 40, 3), dtype=np.uint8)  # something new covers a patch
    ff = list(iter_flow(Clip.from_array(np.stack([tex, cur]), fps=30.0)))[1]
    assert ff.reliable[38:52, 50:70].mean() < 0.5
    outside = np.ones(HW, bool)
    outside[20:70, 30:90] = False
    assert ff.reliable[outside].mean() > 0.9
    plain = FlowConfig(fb_check=False, photo_threshold_gray=None)
    assert list(iter_flow(Clip.from_array(np.stack([tex, cur]), fps=30.0), config=plain))[1].reliable.all()


def test_forward_backward_test_flags_inconsistent_flow() -> None:
    fwd = np.zeros((20, 20, 2), np.float32)
    fwd[..., 0] = 2.0
    bwd = -fwd.copy()
    bwd[5:10, 7:12, 0] = 1.0  # the backward flow does not undo the forward flow here
    rel = forward_backward_reliability(fwd, bwd)
    assert not rel[5:10, 5:10].any()  # p + f(p) lands in the bad region (shifted left by 2 px)
    assert rel[12:, :18].all() and not rel[:, 18:].any()  # mapped outside the image -> unreliable


def test_tool_masks(tex: np.ndarray) -> None:
    frames = np.stack([tex, _shifted(tex, 0.5, 0.0)])
    tool = np.zeros((2, *HW), bool)
    tool[1, 10:30, 10:30] = True
    cfg = FlowConfig(fb_check=False, photo_threshold_gray=None)
    ff = list(iter_flow(Clip.from_array(frames, fps=30.0), config=cfg, tool_mask=ArrayToolMask(masks=tool)))
    assert not ff[1].reliable[12:28, 12:28].any() and ff[1].reliable[60:, 60:].all()
    tool[0, 70:80, 100:110] = True  # hidden in the reference frame: unreliable in every later frame
    ff = list(iter_flow(Clip.from_array(frames, fps=30.0), config=cfg, tool_mask=ArrayToolMask(masks=tool)))
    assert not ff[1].reliable[72:78, 102:108].any() and not ff[1].reliable[12:28, 12:28].any()
    green = frames.copy()
    green[1, 50:60, 50:60] = (0, 200, 0)
    m = ColourToolMask(lo_rgb=(0, 150, 0), hi_rgb=(60, 255, 60))(1, green[1])
    assert m[50:60, 50:60].all() and m.sum() == 100


def test_raft_without_torchvision_or_weights_is_a_clear_error(tmp_path) -> None:
    with pytest.raises(MissingDependencyError, match="torchvision.*weights|weights"):
        list(
            iter_flow(
                Clip.from_array(np.zeros((2, 16, 16, 3), np.uint8), fps=30.0),
                config=FlowConfig(method="raft"),
            )
        )
    missing = tmp_path / "raft_large.pth"
    with pytest.raises(MissingDependencyError, match=str(missing.name)):
        list(
            iter_flow(
                Clip.from_array(np.zeros((2, 16, 16, 3), np.uint8), fps=30.0),
                config=FlowConfig(method="raft", raft_weights=missing),
            )
        )


def test_config_errors_name_field_and_allowed_set() -> None:
    with pytest.raises(ValueError, match=r"flow\.method must be one of dis, farneback, raft, got 'lk'"):
        FlowConfig(method="lk")  # type: ignore[arg-type]


# --- filtering --------------------------------------------------------------------------------


def test_normalized_convolution_keeps_sign_and_zero() -> None:
    rng = np.random.default_rng(1)
    c = rng.uniform(0, 1, (40, 50)).astype(np.float32)
    uv = np.stack([np.full((40, 50), -0.5, np.float32), np.zeros((40, 50), np.float32)])
    out = normalized_convolution(uv, c, sigma_px=3.0)
    np.testing.assert_allclose(out[0], -0.5, atol=1e-3)  # no min–max scaling: a constant stays itself
    np.testing.assert_allclose(out[1], 0.0, atol=1e-7)


def test_normalized_convolution_fills_unreliable_pixels() -> None:
    yy, xx = np.mgrid[0:40, 0:50].astype(np.float32)
    field = 0.02 * xx - 0.01 * yy
    c = np.ones((40, 50), np.float32)
    c[15:25, 20:30] = 0.0
    corrupt = field.copy()
    corrupt[15:25, 20:30] = 50.0  # garbage where the flow is unreliable
    out = normalized_convolution(corrupt[None], c, sigma_px=3.0)[0]
    assert np.abs(out[18:22, 23:27] - field[18:22, 23:27]).max() < 0.1  # px (slope 0.02 px/px)


def test_contrast_weight_is_zero_on_flat_images(tex: np.ndarray) -> None:
    flat = np.full(HW, 120, np.uint8)
    assert contrast_weight(flat).max() == pytest.approx(0.0, abs=1e-3)
    gray = cv2.cvtColor(tex, cv2.COLOR_RGB2GRAY)
    assert contrast_weight(gray).mean() > 5.0  # gray levels
    assert contrast_weight(gray, weighting="gradient").mean() > 0.0


def test_masked_vector_round_trip() -> None:
    rng = np.random.default_rng(2)
    mask = rng.uniform(size=(6, 7)) > 0.4
    uv = rng.standard_normal((2, 6, 7)).astype(np.float32)
    flat = np.flatnonzero(mask)
    x = masked_vector(uv, flat)
    assert x.shape == (2 * len(flat),)
    back = unmask(x, flat, (6, 7))
    np.testing.assert_array_equal(back[:, mask], uv[:, mask])
    assert np.all(back[:, ~mask] == 0)
