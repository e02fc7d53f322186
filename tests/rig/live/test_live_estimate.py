"""The live force estimate (``--modes``/``--roi``) equals ``surgemod estimate`` on the recorded file.

A small simulated session (160×120 camera, so the flow is cheap) is recorded with the live estimate
and the live server beside the recorder; then ``surgemod estimate`` runs on the file. Every frame's
``/surgemod/force`` (u, v, capture stamp; with RGB-D modes n in z) must equal the offline estimate's
row for that frame. The modes are a seeded random orthonormal basis on a box mask: equality does not
need physical modes.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

HW = (120, 160)
ROI = "70,50,16,16"


def _synthetic_modes(path, *, k: int = 6, channels: int = 2):
    from surgemod.modes import ModeBasis

    mask = np.zeros(HW, bool)
    mask[30:90, 40:120] = True
    n = int(mask.sum())
    phi, _ = np.linalg.qr(np.random.default_rng(0).standard_normal((channels * n, k)))
    ModeBasis(
        phi=phi.astype(np.float32), mask=mask, bins=np.arange(1, k + 1), freqs_hz=np.arange(1, k + 1) * 0.5,
        spectrum_freqs_hz=np.linspace(0, 15, 61), power=np.ones(61), fps=30.0, n_frames=120, window="hann",
        selection="peaks", components="uv", ref_frame=np.zeros((*HW, 3), np.uint8),
    ).save(path)  # fmt: skip
    return path


@pytest.mark.slow
@pytest.mark.parametrize("channels", [2, 3], ids=["rgb", "rgbd"])
def test_live_estimate_equals_surgemod_estimate_on_the_recorded_file(tmp_path, channels):
    from rig.live import LiveConfig, LiveServer
    from rig.live.estimate import FORCE_TOPIC, OVERLAY_TOPIC, LiveEstimate, LiveTee
    from rig.record.sim_session import PokeSessionConfig, run_poke_session
    from sim.phantom import PhantomConfig
    from surgemod.cli import main as surgemod_main
    from surgemod.pipeline import read_forces_csv

    modes = _synthetic_modes(tmp_path / "modes.npz", channels=channels)
    out = tmp_path / "poke.mcap"
    server = LiveServer(LiveConfig(port=0)).start()
    estimate = LiveEstimate(modes, ROI, block_when_full=True)
    try:
        cfg = PokeSessionConfig(seconds=2.0, phantom=PhantomConfig(width=HW[1], height=HW[0]))
        run_poke_session(out, cfg, live=LiveTee(server, estimate))
    finally:
        server.close()

    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        live = [(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.vector.x, m.vector.y, m.header.frame_id)
                for _, _, _, m in reader.iter_decoded_messages(topics=[FORCE_TOPIC])]  # fmt: skip
        f.seek(0)
        live_z = [m.vector.z for _, _, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=[FORCE_TOPIC])]  # fmt: skip
        f.seek(0)
        overlays = [(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.format, bytes(m.data))
                    for _, _, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                        topics=[OVERLAY_TOPIC])]  # fmt: skip
        f.seek(0)
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    stats = json.loads(meta["recorder_stats"]["live"])
    assert stats["estimate"] == {"estimated": len(live), "dropped": 0, "overlays": 7, "overlays_dropped": 0, "error": ""}
    # no frame or depth is held back once the session is over (the camera sent depth in both cases)
    assert not estimate._colour and not estimate._depth
    assert server.published[FORCE_TOPIC] == len(live)  # recorded and served live
    # the force-texture overlay: every 10th frame (0, 10, ..., 60), stamped like its frame, a JPEG of the frame size
    assert server.published[OVERLAY_TOPIC] == len(overlays) == 7
    assert [t for t, *_ in overlays] == [t for t, *_ in live][::10] and {f for _, f, _ in overlays} == {"jpeg"}
    import cv2

    last = cv2.imdecode(np.frombuffer(overlays[-1][2], np.uint8), cv2.IMREAD_COLOR)
    assert last.shape == (*HW, 3) and last[30:90, 40:120].std() > 5  # the texture's colours inside the mask

    csv = tmp_path / "forces.csv"
    assert (
        surgemod_main(
            ["estimate", str(out), "--modes", str(modes), "--roi", ROI, "--out", str(csv), "--quiet"]
        )
        == 0
    )
    offline = read_forces_csv(csv)
    assert len(live) == len(offline["t_ns"]) == 61  # every frame of 2 s at 30 fps, the rest frame included
    assert [t for t, *_ in live] == offline["t_ns"].tolist()  # stamped with each frame's capture time
    assert {fid for *_, fid in live} == {"camera"}
    scale = max(1e-12, float(np.max(np.abs(offline["u"]))), float(np.max(np.abs(offline["v"]))))
    # equal to float32's resolution (the flow is float32): the CSV keeps 9 significant digits, and the force's
    # low-pass is designed at each clip's frame rate, the modes' live and the session's measured over all its
    # stamps offline, which differ by ~1e-5 and move the estimate by < 1e-7 of its scale
    np.testing.assert_allclose([u for _, u, _, _ in live], offline["u"], rtol=1e-7, atol=2e-7 * scale)
    np.testing.assert_allclose([v for _, _, v, _ in live], offline["v"], rtol=1e-7, atol=2e-7 * scale)
    assert np.abs(offline["u"]).max() + np.abs(offline["v"]).max() > 0  # not all zeros: the phantom moves
    if channels == 3:  # n in z, as `surgemod estimate` writes it from the recorded depth
        n_scale = max(1e-12, float(np.max(np.abs(offline["n"]))))
        np.testing.assert_allclose(live_z, offline["n"], rtol=1e-7, atol=2e-7 * max(scale, n_scale))
        assert n_scale > 0 and np.std(offline["n"]) > 0
    else:
        assert "n" not in offline and set(live_z) == {0.0}


def test_rgbd_modes_on_a_camera_without_depth_stop_the_estimate_with_one_line_and_not_the_recording(tmp_path):
    from rig.live.estimate import LiveEstimate
    from rig.record.sim_session import PokeSessionConfig, run_poke_session
    from rig.session.reader import SessionReader
    from sim.phantom import PhantomConfig

    estimate = LiveEstimate(_synthetic_modes(tmp_path / "rgbd.npz", channels=3), ROI, block_when_full=True,
                            queue_frames=4)  # fmt: skip
    out = tmp_path / "colour_only.mcap"
    cfg = PokeSessionConfig(seconds=1.0, phantom=PhantomConfig(width=HW[1], height=HW[0]), camera_depth=False,
                            poke=False)  # fmt: skip
    run_poke_session(out, cfg, live=estimate)  # a blocked queue would hang here
    stats = estimate.stats()
    assert stats["estimated"] == 0 and "the camera sends no depth" in stats["error"]
    assert "\n" not in stats["error"]
    assert SessionReader(out).frame_times("/camera/color")[0].size >= 29  # every frame recorded all the same


class _Forces:
    """Stands where the recorder stands: keeps what the estimate writes, by topic."""

    def __init__(self) -> None:
        from rig.record.recorder import TimeAnchor

        self.anchor = TimeAnchor(monotonic_ns=0, utc_ns=0)
        self.written: dict[str, list[int]] = {}

    def write_raw(self, topic, suffix, message, *, t_host_ns, t_capture_ns, seq) -> None:
        self.written.setdefault(topic, []).append(seq)


def test_an_overlay_that_takes_long_costs_the_forces_nothing_and_is_dropped_on_a_real_bench(tmp_path):
    """The overlays are drawn on their own thread: one that draws slowly (here 0.2 s an image) loses overlays,
    counted, while every frame's force is still written; in a simulated session (blocking) none is lost."""
    import time

    from rig.live.estimate import FORCE_TOPIC, OVERLAY_TOPIC, LiveEstimate

    modes = _synthetic_modes(tmp_path / "modes.npz")
    rng = np.random.default_rng(1)
    frames = [np.clip(rng.normal(128, 40, (*HW, 3)), 0, 255).astype(np.uint8)] * 20
    for block in (False, True):
        estimate = LiveEstimate(modes, ROI, block_when_full=block, queue_frames=64, overlay_every=1)
        slow_draw = estimate._write_overlay

        def draw(*args, _draw=slow_draw):
            time.sleep(0.2)
            _draw(*args)

        estimate._write_overlay = draw
        sink = _Forces()
        estimate.attach_recorder(sink)
        for i, f in enumerate(frames):
            estimate.offer_image("/camera/color/compressed", f, stamp_ns=i, log_time=i)
        assert estimate.flush(timeout_s=30.0)
        stats = estimate.stats()
        assert stats["error"] == "" and stats["dropped"] == 0
        assert sink.written[FORCE_TOPIC] == list(range(20))  # every force, in order
        drawn = sink.written.get(OVERLAY_TOPIC, [])
        assert len(drawn) + stats["overlays_dropped"] == 20 and stats["overlays"] == len(drawn)
        if block:
            assert drawn == list(range(20))
        else:
            assert stats["overlays_dropped"] > 0  # 20 frames take far less than 20 x 0.2 s to estimate
