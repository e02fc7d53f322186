"""Depth beside colour: ``/camera/depth`` (16UC1 mm) and ``/camera/depth/info`` from the simulated L515,
raw or lossless PNG, read back aligned to colour, and decoded by Foxglove's stock ROS 2 decoder in Node."""

from __future__ import annotations

import base64
import hashlib
import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from drivers.base import ImageSample
from rig.record.depth_codec import decode_depth
from rig.record.image_codec import ImageEncoder, ImageStorage
from rig.record.recorder import Recorder, TimeAnchor
from rig.record.sim_session import PokeSessionConfig, run_poke_session
from rig.session.reader import SessionReader
from sim.phantom import PhantomConfig

sys.path.insert(0, str(Path(__file__).parents[1] / "live"))
from foxglove_node import npm_modules  # noqa: E402

K = np.array([[300.0, 0, 31.5], [0, 300.0, 23.5], [0, 0, 1]])


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("depth") / "s.mcap"
    cfg = PokeSessionConfig(seconds=1.5, poke=False, phantom=PhantomConfig(width=320, height=240))
    run_poke_session(out, cfg)
    return out


def test_sim_session_records_depth_at_the_colour_rate_with_the_colour_stamps(session):
    r = SessionReader(session)
    assert r.depth_topic() == "/camera/depth"
    colour_t, colour_seq = r.frame_times("/camera/color")
    depth_t, depth_seq = r.frame_times("/camera/depth")
    assert len(colour_t) == 46 and np.array_equal(depth_t, colour_t) and np.array_equal(depth_seq, colour_seq)
    assert np.array_equal(r.match_frames(colour_t, "/camera/depth"), np.arange(len(colour_t)))
    halfway = r.match_frames(colour_t + 16_000_000, "/camera/depth", max_gap_s=0.01)
    assert np.all(halfway == -1)  # between two depth frames: no partner within 10 ms
    meta = json.loads(r.metadata["depth"]["/camera/depth"])
    assert meta["unit"] == "mm" and meta["scale_m"] == 0.001 and meta["aligned_to_color"] is True
    frames = [d for _, _, d in r.iter_depth()]
    assert len(frames) == 46 and frames[0].shape == (240, 320) and frames[0].dtype == np.uint16
    slab = frames[0][frames[0] > 0]
    assert 0.2 < slab.size / frames[0].size < 0.9 and 120 < np.median(slab) < 180  # the slab, ~15 cm away
    with open(session, "rb") as f:
        infos = {ch.topic: m for _, ch, _, m in _decoded(f, ["/camera/info", "/camera/depth/info"], first=True)}
    assert list(infos["/camera/depth/info"].k) == list(infos["/camera/info"].k)  # aligned: colour intrinsics
    assert (infos["/camera/depth/info"].width, infos["/camera/depth/info"].height) == (320, 240)


def _decoded(f, topics, first=False):
    from mcap_ros2.decoder import DecoderFactory

    seen = set()
    for item in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics):
        if first and item[1].topic in seen:
            continue
        seen.add(item[1].topic)
        yield item


def test_no_depth_flag_leaves_only_colour(tmp_path):
    out = tmp_path / "n.mcap"
    run_poke_session(out, PokeSessionConfig(seconds=0.3, poke=False, camera_depth=False,
                                            phantom=PhantomConfig(width=64, height=48)))  # fmt: skip
    assert SessionReader(out).depth_topic() is None


@pytest.mark.parametrize("depth_format", ["raw", "png"])
def test_depth_in_camera_units_is_stored_in_millimetres_losslessly(tmp_path, depth_format):
    """An L515 counts in 0.25 mm: stored as whole mm, the same array raw or as a 16-bit PNG."""
    rng = np.random.default_rng(0)
    units = rng.integers(0, 4 * 3000, (48, 64)).astype(np.uint16)
    units[:5] = 0  # no return
    path = tmp_path / f"{depth_format}.mcap"
    encoder = ImageEncoder(ImageStorage(depth_format=depth_format))
    live = _LiveDepth()
    with Recorder(path, anchor=TimeAnchor(monotonic_ns=0, utc_ns=10**18), image_encoder=encoder, live=live) as rec:
        for k in range(3):
            rec.write_sample("camera", ImageSample(
                t_device_ns=k * 33_000_000, t_host_ns=k * 33_000_000 + 1000, seq=k,
                image=np.zeros((48, 64, 3), np.uint8),
                meta={"K": K, "depth": units + k, "depth_scale_m": 0.00025, "depth_aligned": True}))  # fmt: skip
    r = SessionReader(path)
    topic = "/camera/depth" if depth_format == "raw" else "/camera/depth/compressed"
    assert r.depth_topic() == topic
    got = [d for _, _, d in r.iter_depth(topic)]
    want = [np.rint((units + k) * 0.25).astype(np.uint16) for k in range(3)]
    assert all(np.array_equal(g, w) for g, w in zip(got, want, strict=True))
    assert json.loads(r.metadata["depth"][topic])["camera_depth_scale_m"] == 0.00025
    # a live sink (the live estimate) is handed the same millimetres as the file, and the focal length
    assert all(np.array_equal(g, w) for g, w in zip(live.depth, want, strict=True)) and live.fx == [K[0][0]] * 3


class _LiveDepth:
    """A live sink that keeps the depth and focal length the recorder offers with each frame."""

    def __init__(self):
        self.depth, self.fx = [], []

    def offer(self, *args, **kw):
        pass

    def offer_image(self, topic, image, *, stamp_ns, log_time, depth=None, fx_px=None, **_):
        self.depth.append(depth)
        self.fx.append(fx_px)

    def flush(self, timeout_s=2.0):
        return True

    def stats(self):
        return {}


@pytest.mark.subprocess
def test_stock_ros2_decoder_reads_the_depth_as_16uc1_with_step_twice_the_width(session, tmp_path):
    with open(session, "rb") as f:
        reader = make_reader(f)
        items = [(s, m) for s, _, m in reader.iter_messages(topics=["/camera/depth"])][:5]
    schema = items[0][0]
    assert schema.name == "sensor_msgs/msg/Image" and schema.encoding == "ros2msg"
    (tmp_path / "in.json").write_text(json.dumps({
        "schema": schema.data.decode(), "messages": [base64.b64encode(m.data).decode() for _, m in items]}))  # fmt: skip
    env = {**os.environ, "NODE_PATH": str(npm_modules())}
    subprocess.run(["node", str(Path(__file__).with_name("ros2_decode.js")), str(tmp_path / "in.json"),
                    str(tmp_path / "out.json")], env=env, check=True, timeout=60, capture_output=True)  # fmt: skip
    decoded = json.loads((tmp_path / "out.json").read_text())
    ours = []
    with open(session, "rb") as f:
        for _, _, _, m in _decoded(f, ["/camera/depth"]):
            ours.append((m, decode_depth("sensor_msgs/msg/Image", m)))
            if len(ours) == 5:
                break
    for node, (m, mm) in zip(decoded, ours, strict=True):
        assert (node["encoding"], node["width"], node["height"], node["step"], node["is_bigendian"]) == (
            "16UC1", 320, 240, 640, 0)
        assert node["n"] == 2 * 320 * 240 and node["md5"] == hashlib.md5(mm.astype("<u2").tobytes()).hexdigest()
        assert node["centre_mm"] == int(mm[120, 160])
        assert int(node["stamp_ns"]) == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec


def test_a_frame_with_malformed_depth_is_counted_not_fatal(tmp_path):
    path = tmp_path / "bad.mcap"
    with Recorder(path, image_encoder=ImageEncoder()) as rec:
        good = ImageSample(t_device_ns=0, t_host_ns=1000, seq=0, image=np.zeros((4, 4, 3), np.uint8),
                           meta={"depth": np.zeros((4, 4), np.uint16)})  # fmt: skip
        rec.write_sample("camera", good)
        rec.write_sample("camera", replace(good, seq=1, meta={"depth": np.zeros((4, 4, 2), np.uint16)}))
        rec.write_sample("camera", replace(good, seq=2))
    assert rec.counts["/camera/depth"] == 2 and rec.counts["/camera/color"] == 3  # the colour frame is kept
    assert rec.dropped["/camera/depth"] == 1 and rec.encode_errors["/camera/depth"] == 1
    assert "frame seq 1: depth must be (H, W)" in rec.last_encode_error
    assert [s for _, _, s in SessionReader(path).iter_depth()] and SessionReader(path).closed


def test_doctor_names_colour_frames_without_depth_and_reports_the_no_return_share(tmp_path):
    from rig.session.doctor import diagnose

    path = tmp_path / "gap.mcap"
    depth = np.full((4, 4), 500, np.uint16)
    depth[0] = 0  # a quarter of the pixels without a return
    with Recorder(path, image_encoder=ImageEncoder()) as rec:
        for k in range(8):
            meta = {"depth": depth if k != 5 else np.zeros((4, 4, 2), np.uint16)}  # frame 5's depth is malformed
            rec.write_sample("camera", ImageSample(t_device_ns=k * 33_333_333, t_host_ns=k * 33_333_333 + 1000, seq=k,
                                                   image=np.zeros((4, 4, 3), np.uint8), meta=meta))  # fmt: skip
    report = diagnose(path)
    d = report.depth
    assert d is not None and (d["frames"], d["colour_frames"], d["missing"]) == (7, 8, 1)
    assert d["hole_fraction_mean"] == pytest.approx(0.25) and d["frames_sampled"] == 7
    assert report.verdict == "fail" and "/camera/depth: 1 of 8 colour frames have no depth" in report.reasons[0]
    assert "no return in 25.0% of the pixels" in report.to_text()
    assert [seq for _, seq, _ in SessionReader(path).iter_depth(every=3)] == [0, 3, 7]  # frame 5 has none
