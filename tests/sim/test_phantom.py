"""Physics of the MuJoCo phantom: contact force, pumping, stability and determinism."""

import hashlib

import numpy as np
import pytest

from sim.phantom import HOME_POSE, SLAB_TOP_M, TOOL_LENGTH_M, Phantom, PhantomConfig

CONTACT_Z_MM = (SLAB_TOP_M + TOOL_LENGTH_M) * 1000.0


def _settle(p: Phantom, pose, steps: int = 90) -> float:
    p.set_flange_pose(pose)
    p.step(steps)
    force, _ = p.ft_wrench(include_gravity=False)
    return float(force[2])


@pytest.fixture(scope="module")
def phantom():
    p = Phantom(render=False)
    yield p
    p.close()


def test_contact_force_rises_monotonically_with_depth_and_falls_on_release(phantom):
    x, y, _, rx, ry, rz = HOME_POSE
    depths = [0.5, 1.0, 2.0, 3.0, 4.0, 5.0]
    loading = [_settle(phantom, (x, y, CONTACT_Z_MM - d, rx, ry, rz)) for d in depths]
    assert all(b > a for a, b in zip(loading, loading[1:], strict=False)), loading
    # spec §2.5 (8×8×2): 13.0 N at 4 mm; allow a wide band, the shape matters
    assert 8.0 < loading[4] < 18.0
    unloading = [_settle(phantom, (x, y, CONTACT_Z_MM - d, rx, ry, rz)) for d in reversed(depths)]
    assert all(b < a for a, b in zip(unloading, unloading[1:], strict=False)), unloading
    # loading and unloading agree within a few per cent at the same depth (Rayleigh damping only)
    assert abs(unloading[1] - loading[4]) / loading[4] < 0.05
    released = _settle(phantom, HOME_POSE, steps=150)
    assert abs(released) < 0.05
    assert phantom.warning_count() == 0
    assert not phantom.has_nan()


def test_tool_pushes_up_in_sensor_frame_and_weight_is_included():
    p = Phantom(render=False)
    p.step(30)
    force, _ = p.ft_wrench(include_gravity=True)
    # tool weight 0.05 kg → −0.49 N along sensor z (tool vertical)
    assert force[2] == pytest.approx(-0.05 * 9.81, abs=0.01)


def test_pumping_moves_the_surface_with_a_2hz_peak():
    p = Phantom(render=False)
    fs = 1.0 / p.config.timestep_s
    heights = []
    n = int(4.0 * fs)
    for k in range(n):
        t = k / fs
        p.set_pressure_pa(15000.0 if (t * 2.0) % 1.0 < 0.5 else 0.0)
        p.step()
        heights.append(p.centre_height_m())
    h = np.asarray(heights) - np.mean(heights)
    spectrum = np.abs(np.fft.rfft(h * np.hanning(n)))
    freqs = np.fft.rfftfreq(n, 1.0 / fs)
    peak = freqs[1:][np.argmax(spectrum[1:])]
    assert peak == pytest.approx(2.0, abs=0.26)  # resolution 0.25 Hz over 4 s
    # spec §2.6: about 3.2 mm centre rise at 0.15 bar
    assert 2.0e-3 < np.ptp(heights) < 4.5e-3
    assert p.warning_count() == 0
    assert not p.has_nan()


def _run_log(seed_texture: int = 0) -> str:
    p = Phantom(PhantomConfig(texture_seed=seed_texture), render=False)
    digest = hashlib.sha256()
    x, y, _, rx, ry, rz = HOME_POSE
    for k in range(300):
        p.set_pressure_pa(15000.0 if (k // 75) % 2 else 0.0)
        p.set_flange_pose((x, y, HOME_POSE[2] - 0.03 * k, rx, ry, rz))
        p.step()
        force, torque = p.ft_wrench()
        digest.update(np.concatenate([force, torque, p.data.qpos]).tobytes())
    p.close()
    return digest.hexdigest()


def test_two_runs_give_identical_logs():
    assert _run_log() == _run_log()


def test_bad_config_is_refused_with_the_field_named():
    with pytest.raises(ValueError, match="poisson"):
        PhantomConfig(poisson=0.6)
    with pytest.raises(ValueError, match="chamber_half_mm"):
        PhantomConfig(chamber_half_mm=0.0)


def test_rendered_frame_shows_the_textured_slab():
    p = Phantom(PhantomConfig(width=320, height=240))
    p.step()
    img = p.render()
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    # the slab centre projects near the image centre and is textured (not a flat colour)
    u, v = p.project_world(np.array([[0.0, 0.0, SLAB_TOP_M]]))[0]
    assert abs(u - 160) < 5 and abs(v - 120) < 20
    patch = img[int(v) + 10:int(v) + 50, int(u) - 40:int(u) + 40].astype(float)
    assert patch.std() > 10
    p.close()


def _depth_force(config: PhantomConfig, point_mm, depth_mm: float) -> float:
    p = Phantom(config, render=False)
    x, y = point_mm
    _settle(p, (x, y, CONTACT_Z_MM + 2.0, 0.0, 0.0, 0.0))
    force = _settle(p, (x, y, CONTACT_Z_MM - depth_mm, 0.0, 0.0, 0.0), steps=300)
    p.close()
    return force


def test_a_stiff_inclusion_stiffens_the_slab_above_it_and_little_elsewhere():
    nodule = PhantomConfig(inclusion_mm=(10.0, 10.0, 12.0))
    over, uniform_over = _depth_force(nodule, (10, 10), 2.0), _depth_force(PhantomConfig(), (10, 10), 2.0)
    far, uniform_far = _depth_force(nodule, (-20, -20), 2.0), _depth_force(PhantomConfig(), (-20, -20), 2.0)
    assert over > 1.3 * uniform_over > 0.5  # the nodule holds the tissue above it
    assert abs(far - uniform_far) < 0.15 * uniform_far  # 40 mm away the slab is the uniform one
    with pytest.raises(ValueError, match="inclusion_mm"):
        PhantomConfig(inclusion_mm=(50.0, 0.0, 5.0))
    with pytest.raises(ValueError, match="holds no free grid node"):
        Phantom(PhantomConfig(inclusion_mm=(5.0, 5.0, 1.0)), render=False)


def test_the_oblique_view_fills_the_frame_with_tissue_and_the_shaft_crosses_it():
    from sim.views import camera_view

    with pytest.raises(ValueError, match="oblique, overhead"):
        camera_view("sideways")
    fractions = {}
    for view in ("overhead", "oblique"):
        p = Phantom(PhantomConfig(view=view, width=160, height=120))
        p.step()
        fractions[view] = float((p.render().max(axis=2) > 20).mean())  # lit pixels: the slab (the floor is black)
        contact = p.project_world(np.array([[0.0, 0.0, SLAB_TOP_M]]))[0]
        shaft = p.project_world(np.array([[0.0, 0.0, SLAB_TOP_M + 0.02]]))[0]
        far_edge = p.project_world(np.array([[0.0, 0.040, SLAB_TOP_M]]))[0]
        p.close()
        if view == "oblique":
            # 20 mm up the shaft projects onto the tissue between the contact and the slab's far edge
            assert far_edge[1] < shaft[1] < contact[1] - 15
    assert fractions["oblique"] > 0.6 > 0.3 > fractions["overhead"]
    assert PhantomConfig(view="oblique", fovy_deg=30.0).fovy_deg == 30.0  # an explicit field wins
