"""The simulated depth camera: MuJoCo's depth buffer in metres, and the L515-like degradation of it."""

from __future__ import annotations

import numpy as np
import pytest

from sim.camera_realism import CameraDegrader, camera_realism
from sim.depth import DepthDegrader, DepthRealism, depth_realism
from sim.phantom import Phantom, PhantomConfig


@pytest.mark.parametrize("view", ["overhead", "oblique"])
def test_depth_render_is_the_distance_along_the_optical_axis(view):
    ph = Phantom(PhantomConfig(view=view, width=320, height=240))
    try:
        ph.step(5)
        depth = ph.render_depth()
        rot, pos = ph.camera_pose_world()
        top = ph.surface_vertices()
        top = top[top[:, 2] > np.percentile(top[:, 2], 50)]  # the top surface
        pts = top[np.linalg.norm(top[:, :2], axis=1) > 0.012][::3]  # away from the tool above the centre
        uv = ph.project_world(pts)
        inside = (uv[:, 0] > 2) & (uv[:, 0] < 317) & (uv[:, 1] > 2) & (uv[:, 1] < 237)
        z_true = ((pts - pos) @ rot)[:, 2][inside]
        px = np.rint(uv[inside]).astype(int)
        z_img = depth[px[:, 1], px[:, 0]]
        assert len(z_true) > 20
        assert np.median(np.abs(z_img - z_true)) < 0.5e-3  # m: the render agrees with the geometry
    finally:
        ph.close()


def test_clean_depth_is_whole_millimetres_and_no_return_beyond_range():
    deg = DepthDegrader(depth_realism("clean"))
    out = deg.degrade(np.array([[0.1004, 0.1006, 18.5]], np.float32))
    assert out.dtype == np.uint16 and out.tolist() == [[100, 101, 0]]


def test_range_noise_grows_with_the_square_of_the_range():
    deg = DepthDegrader(DepthRealism(noise_mm=0.5, range_noise_mm=1.0), seed=1)
    near = deg.degrade(np.full((200, 200), 0.15, np.float32)).astype(float)
    far = deg.degrade(np.full((200, 200), 1.5, np.float32)).astype(float)
    assert near.mean() == pytest.approx(150, abs=0.05) and far.mean() == pytest.approx(1500, abs=0.05)
    assert near.std() == pytest.approx(np.sqrt(0.5225**2 + 1 / 12), rel=0.05)  # σ(z) ⊕ the mm step
    assert far.std() == pytest.approx(0.5 + 2.25, rel=0.05)


def test_holes_at_silhouette_edges_and_at_saturated_highlights():
    z = np.full((40, 40), 0.2, np.float32)
    z[10:30, 10:30] = 0.15  # a box 50 mm in front of a wall
    colour = np.full((40, 40, 3), 120, np.uint8)
    colour[20, 20] = 255  # a glint on the box
    out = DepthDegrader(DepthRealism(edge_jump_mm=4.0, highlight_holes=True)).degrade(z, colour)
    assert out[20, 20] == 0 and out[15, 15] == 150 and out[2, 2] == 200
    assert np.all(out[10, 12:28] == 0) and np.all(out[12:28, 29] == 0)  # the box's rim: mixed returns
    assert out[15, 15] != 0 and np.count_nonzero(out == 0) < 0.25 * out.size


def test_depth_moves_with_the_colour_frame_when_the_mount_sways():
    realism = camera_realism("clean", sway_px=0.0, drift_px=3.0)
    k = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    colour_deg = CameraDegrader(realism, k, (48, 64), seed=3)
    z = np.full((48, 64), 0.2, np.float32)
    z[:, 32:] = 0.1
    frame = np.zeros((48, 64, 3), np.uint8)
    frame[:, 32:] = 200
    colour = colour_deg.degrade([frame], 1.0)
    depth = DepthDegrader(depth_realism("clean"), warp=colour_deg.warp).degrade(z, colour)
    shift = colour_deg.last_shift_px
    assert abs(shift[0]) > 0.6  # the scene really moved
    edge_colour = int(np.argmax(colour[24, :, 0].astype(int) > 100))
    edge_depth = int(np.argmax(depth[24] == 100))
    assert edge_colour == edge_depth == round(32 + shift[0])  # colour and depth moved together


def test_a_sloping_surface_follows_a_fraction_of_a_pixel_of_sway_without_stepping():
    """On a surface the depth moves with the colour frame continuously: a nearest-neighbour warp would step the
    depth of a slope by whole pixels (here 0.9 mm mean error; 0.1 mm interpolated, the rest is whole-mm rounding)."""
    realism = camera_realism("clean", sway_px=0.0, drift_px=3.0)
    k = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    colour_deg = CameraDegrader(realism, k, (48, 64), seed=6)
    xs = np.arange(64, dtype=np.float32)
    z = np.tile(0.1 + 0.003 * xs, (48, 1)).astype(np.float32)  # 3 mm a pixel to the right
    colour = colour_deg.degrade([np.zeros((48, 64, 3), np.uint8)], 1.0)
    shift_x = colour_deg.last_shift_px[0]
    assert 0.2 < abs(shift_x) % 1.0 < 0.8  # a fraction of a pixel that nearest-neighbour would round
    out = DepthDegrader(depth_realism("clean"), warp=colour_deg.warp).degrade(z, colour).astype(np.float64)
    truth_mm = (0.1 + 0.003 * (xs - shift_x)) * 1000.0  # the scene moved by +shift
    assert np.abs(out - truth_mm)[8:40, 8:56].mean() < 0.3


def test_realistic_depth_has_noise_and_holes_and_bad_values_are_refused():
    assert depth_realism("realistic").highlight_holes and depth_realism("realistic").noise_mm > 0
    with pytest.raises(ValueError, match="noise_mm: expected >= 0"):
        DepthRealism(noise_mm=-1)
    with pytest.raises(ValueError, match="expected one of clean, realistic"):
        depth_realism("lidar")
