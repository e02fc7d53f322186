"""Figures and overlays are written and carry what they should."""

from __future__ import annotations

import doctest
import importlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from surgemod.plots import overlay_frame, plot_force_comparison, plot_spectrum, plot_texture_frames


def test_figures_are_written(tmp_path: Path) -> None:
    t = np.linspace(0, 4, 120)
    p = plot_force_comparison(
        t, np.sin(t), tmp_path / "c.png", sensor=np.sin(t - 0.2), phases=[(0, 1, "rest"), (1, 2, "push")]
    )
    with Image.open(p) as img:
        assert img.size == (800, 300)
        plain = np.asarray(img.convert("RGB"))
    with Image.open(plot_force_comparison(t, np.sin(t), tmp_path / "n.png", sensor=np.sin(t - 0.2),
                                          also={"n": np.cos(t)})) as img:  # fmt: skip
        green = np.asarray(img.convert("RGB"))
    is_green = (green[..., 1] > 150) & (green[..., 0] < 80) & (green[..., 2] < 130)  # the n line's #27ae60
    assert is_green.sum() > 200 and ((plain[..., 1] > 150) & (plain[..., 0] < 80) & (plain[..., 2] < 130)).sum() < 20
    f = np.fft.rfftfreq(120, 1 / 30)
    s = plot_spectrum(f, 1.0 / (1 + f**2), f[1:21], tmp_path / "s.png")
    assert s.stat().st_size > 1000
    frame = np.full((32, 32, 3), 100, np.uint8)
    tex = np.zeros((32, 32, 2))
    tex[..., 1] = 1.0
    mask = np.ones((32, 32), bool)
    assert plot_texture_frames(
        [frame, frame], [tex, tex], mask, tmp_path / "t.png", titles=["a", "b"]
    ).is_file()


def test_overlay_draws_texture_and_upward_arrow() -> None:
    frame = np.full((64, 64, 3), 60, np.uint8)
    mask = np.zeros((64, 64), bool)
    mask[8:56, 8:56] = True
    tex = np.zeros((64, 64, 2))
    tex[..., 1] = 2.0  # force straight up (v up)
    out = overlay_frame(
        frame, tex, mask, scale=2.0, contact_uv=(0.0, 10.0), contact_xy=(32.0, 40.0), grid_px=16
    )
    assert out.shape == frame.shape and out.dtype == np.uint8
    assert np.array_equal(out[:4, :4], frame[:4, :4])  # outside the mask: untouched
    green = (out[..., 1] == 255) & (out[..., 0] == 0)
    ys = np.nonzero(green)[0]
    assert ys.min() < 35 and ys.max() <= 41  # the contact arrow goes up from y = 40 (image dy = −v)


@pytest.mark.parametrize(
    "name", ["surgemod.clip", "surgemod.masks", "surgemod.evaluation.metrics", "surgemod.backend", "surgemod.synthetic"]
)
def test_docstring_examples_run(name: str) -> None:
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0 and result.attempted > 0
