"""L515 driver through pyrealsense2's own pipeline, fed by an ``rs.software_device``.

No Python mock: frames rendered from the phantom (or a seeded speckle when rendering is not
available) go into a software sensor, through the SDK's pipeline, syncer and ``.bag`` recorder and
player, and come out of the driver as :class:`ImageSample`.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

rs = pytest.importorskip("pyrealsense2")

from drivers.base import DeviceConnectionError, DeviceEvent, ImageSample, Sample  # noqa: E402
from drivers.camera.realsense import (  # noqa: E402
    CameraModeError,
    HardwareClockUnwrapper,
    RealSenseCamera,
    RealSenseConfig,
    _version_tuple,
    depth_to_mm,
)

W, H = 960, 540
DW, DH = 320, 240
# Aligned-depth geometry: undistorted pinholes (f, ppx, ppy) sharing one optical centre (identity
# extrinsics). Colour x maps to depth u = (x - 160.75) / 2 (y: v = (y - 30.75) / 2), so a depth pixel
# covers a 2x2 colour block (plus the shared edge) and the 320x240 depth covers colour columns 160..800
# and rows 30..510; the rest of the colour frame has no depth.
COLOR_PINHOLE, DEPTH_PINHOLE = (1056.0, 479.75, 269.75), (528.0, 159.5, 119.5)


def render_frames(n: int, width: int = W, height: int = H) -> list[np.ndarray]:
    """Phantom renders under rising chamber pressure; a seeded speckle if MuJoCo cannot render."""
    try:
        from sim.phantom import Phantom, PhantomConfig

        phantom = Phantom(PhantomConfig(width=width, height=height))
    except Exception:  # noqa: BLE001 - no GL on this machine: fall back to synthetic speckle
        rng = np.random.default_rng(7)
        return [rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in range(n)]
    frames = []
    try:
        for k in range(n):
            phantom.set_pressure_pa(2000.0 * k)
            phantom.step(5)
            frames.append(phantom.render().copy())
    finally:
        phantom.close()
    return frames


@pytest.fixture(scope="module")
def frames() -> list[np.ndarray]:
    out = render_frames(8)
    assert len({f.tobytes() for f in out}) > 1, "rendered frames should differ"
    return out


def _stream(kind, uid: int, width: int, height: int, fmt, bpp: int, pinhole=None):
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid = kind, 0, uid
    vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = width, height, 30, bpp, fmt
    intr = rs.intrinsics()
    intr.width, intr.height = width, height
    if pinhole is None:
        intr.fx = intr.fy = 1.1 * width
        intr.ppx, intr.ppy = width / 2 - 0.5, height / 2 + 0.25
        intr.model, intr.coeffs = rs.distortion.brown_conrady, [0.01, -0.02, 0.0, 0.0, 0.003]
    else:
        intr.fx = intr.fy = pinhole[0]
        intr.ppx, intr.ppy = pinhole[1], pinhole[2]
        intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
    vs.intrinsics = intr
    return vs


class SoftwareL515:
    """An ``rs.software_device`` shaped like an L515: an RGB sensor (and a depth sensor), both with
    ``global_time_enabled`` (off by default, as on the real camera) and frame metadata. With depth,
    the depth-to-colour extrinsics are registered as identity (what ``rs.align`` needs); ``pinholes``
    gives both streams undistorted (f, ppx, ppy) intrinsics instead of the default distorted ones."""

    def __init__(self, width: int = W, height: int = H, *, depth: bool = False, pinholes=(None, None)):
        self.device = rs.software_device()
        self.device.register_info(rs.camera_info.name, "Intel RealSense L515")
        self.device.register_info(rs.camera_info.serial_number, "f0000001")
        self.color_sensor = self.device.add_sensor("RGB Camera")
        self.color = self.color_sensor.add_video_stream(
            _stream(rs.stream.color, 1, width, height, rs.format.rgb8, 3, pinholes[0]), True
        ).as_video_stream_profile()
        self.sensors = [self.color_sensor]
        self.depth_sensor = None
        if depth:
            self.depth_sensor = self.device.add_sensor("L500 Depth Sensor")
            self.depth = self.depth_sensor.add_video_stream(
                _stream(rs.stream.depth, 2, DW, DH, rs.format.z16, 2, pinholes[1]), True
            ).as_video_stream_profile()
            self.depth_sensor.add_read_only_option(rs.option.depth_units, 0.00025)
            identity = rs.extrinsics()
            identity.rotation, identity.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
            self.depth.register_extrinsics_to(self.color, identity)
            self.sensors.append(self.depth_sensor)
        for sensor in self.sensors:
            rng = rs.option_range()
            rng.min, rng.max, rng.step, rng.default = 0.0, 1.0, 1.0, 0.0
            sensor.add_option(rs.option.global_time_enabled, rng, True)

    def push(
        self,
        rgb: np.ndarray,
        *,
        counter: int,
        hw_us: int,
        global_ms: float | None = None,
        depth: np.ndarray | None = None,
        depth_offset_us: int = 0,
    ) -> None:
        """Inject one colour frame (and a depth frame with the same timestamps + ``depth_offset_us``)."""
        pairs = [(self.color_sensor, self.color, rgb, 3, 0)]
        if depth is not None:
            pairs.append((self.depth_sensor, self.depth, depth, 2, depth_offset_us))
        for sensor, profile, pixels, bpp, offset_us in pairs:
            frame = rs.software_video_frame()
            frame.pixels = np.ascontiguousarray(pixels)
            frame.bpp, frame.stride = bpp, bpp * pixels.shape[1]
            if global_ms is None:
                frame.timestamp = (hw_us + offset_us) / 1000.0
                frame.domain = rs.timestamp_domain.hardware_clock
            else:
                frame.timestamp = global_ms + offset_us / 1000.0
                frame.domain = rs.timestamp_domain.global_time
            frame.frame_number = counter
            frame.profile = profile
            sensor.set_metadata(rs.frame_metadata_value.frame_counter, counter)
            sensor.set_metadata(rs.frame_metadata_value.frame_timestamp, hw_us + offset_us)
            sensor.on_video_frame(frame)


class Collector:
    """Subscriber keeping samples and events; waits for the n-th frame."""

    def __init__(self) -> None:
        self.images: list[ImageSample] = []
        self.events: list[DeviceEvent] = []
        self._cond = threading.Condition()

    def __call__(self, sample: Sample) -> None:
        with self._cond:
            if isinstance(sample, ImageSample):
                self.images.append(sample)
            elif isinstance(sample, DeviceEvent):
                self.events.append(sample)
            self._cond.notify_all()

    def wait_images(self, n: int, timeout_s: float = 10.0) -> None:
        with self._cond:
            assert self._cond.wait_for(lambda: len(self.images) >= n, timeout_s), (
                f"got {len(self.images)} of {n} frames; events {[e.detail for e in self.events]}"
            )

    def wait_event(self, kind: str, timeout_s: float = 10.0) -> DeviceEvent:
        with self._cond:
            assert self._cond.wait_for(lambda: any(e.kind == kind for e in self.events), timeout_s), (
                f"no {kind!r} event; events {[(e.kind, e.detail) for e in self.events]}"
            )
            return next(e for e in self.events if e.kind == kind)


def _stream_through(
    cam: RealSenseCamera,
    sw: SoftwareL515,
    frames,
    counters,
    t0_us=5_000_000,
    global_base_ms: float | None = 1.7e12,
    depth=None,
    depth_offset_us: int = 0,
) -> Collector:
    got = Collector()
    cam.subscribe(got)
    cam.connect()
    cam.configure()
    cam.start()
    try:
        for i, (img, counter) in enumerate(zip(frames, counters, strict=True)):
            hw_us = t0_us + 33_333 * counter
            g = None if global_base_ms is None else global_base_ms + 33.333 * counter
            d = None if depth is None else depth[i]
            sw.push(img, counter=counter, hw_us=hw_us, global_ms=g, depth=d, depth_offset_us=depth_offset_us)
            got.wait_images(i + 1)
    finally:
        cam.close()
    return got


def test_frames_and_timestamps_come_through_the_sdk_pipeline(frames):
    sw = SoftwareL515()
    assert sw.color_sensor.get_option(rs.option.global_time_enabled) == 0
    cam = RealSenseCamera(RealSenseConfig(width=W, height=H), device=sw.device)
    got = _stream_through(cam, sw, frames, range(len(frames)))

    assert sw.color_sensor.get_option(rs.option.global_time_enabled) == 1
    assert cam.global_time_sensors == ["RGB Camera"]
    assert cam.frames_received == len(frames) and cam.frames_dropped == 0
    assert not [e for e in got.events if e.kind == "frame_drop"]
    for k, (sample, img) in enumerate(zip(got.images, frames, strict=True)):
        np.testing.assert_array_equal(sample.image, img)
        assert sample.image.shape == (H, W, 3) and sample.image.dtype == np.uint8
        assert sample.seq == k and sample.meta["frame_counter"] == k
        assert sample.meta["hw_timestamp_us"] == 5_000_000 + 33_333 * k
        assert sample.t_device_ns == (5_000_000 + 33_333 * k) * 1000
        assert sample.meta["timestamp_domain"] == "global_time"
        assert abs(sample.meta["global_timestamp_ns"] - round((1.7e12 + 33.333 * k) * 1e6)) < 1000
    assert np.allclose(cam.intrinsics, [[1.1 * W, 0, W / 2 - 0.5], [0, 1.1 * W, H / 2 + 0.25], [0, 0, 1]])
    assert got.images[0].meta["D"] == pytest.approx([0.01, -0.02, 0.0, 0.0, 0.003], abs=1e-6)


def test_gaps_in_the_frame_counter_are_counted_as_drops(frames):
    sw = SoftwareL515()
    cam = RealSenseCamera(RealSenseConfig(width=W, height=H), device=sw.device)
    counters = [10, 11, 12, 15, 16, 20]
    got = _stream_through(cam, sw, frames[: len(counters)], counters, global_base_ms=None)

    assert [s.seq for s in got.images] == counters
    assert cam.frames_dropped == 2 + 3
    drops = [e for e in got.events if e.kind == "frame_drop"]
    assert [e.seq for e in drops] == [15, 20]
    assert "2 frame(s) missing between counter 12 and 15" in drops[0].detail
    assert got.images[0].meta["timestamp_domain"] == "hardware_clock"
    assert "global_timestamp_ns" not in got.images[0].meta


def test_hardware_timestamp_wrap_is_unwrapped(frames):
    sw = SoftwareL515()
    cam = RealSenseCamera(RealSenseConfig(width=W, height=H), device=sw.device)
    t0 = (1 << 32) - 2 * 33_333 - 1  # the 32-bit µs counter wraps between frames 2 and 3
    got = Collector()
    cam.subscribe(got)
    with cam:
        cam.start()
        for k in range(4):
            sw.push(frames[k], counter=k, hw_us=(t0 + 33_333 * k) % (1 << 32))
            got.wait_images(k + 1)
    t = [s.t_device_ns for s in got.images]
    assert got.images[3].meta["hw_timestamp_us"] < got.images[2].meta["hw_timestamp_us"]
    assert np.diff(t).tolist() == [33_333_000] * 3


def test_unwrapper_ignores_small_backward_jitter():
    unwrap = HardwareClockUnwrapper(wrap=1000)
    assert [unwrap(v) for v in (900, 990, 10, 5, 400)] == [900, 990, 1010, 1005, 1400]


def test_bag_is_written_and_read_back_with_the_same_frames_and_timestamps(frames, tmp_path: Path):
    bag = tmp_path / "l515.bag"
    sw = SoftwareL515()
    live = _stream_through(
        RealSenseCamera(RealSenseConfig(width=W, height=H, record_path=bag), device=sw.device),
        sw,
        frames,
        range(len(frames)),
    )
    assert bag.stat().st_size > 0

    cam = RealSenseCamera(RealSenseConfig(playback_path=bag, timeout_s=0.5))
    back = Collector()
    cam.subscribe(back)
    with cam:
        # real time is off before the pipeline starts: set after start(), the file played in real
        # time until then and a start delayed by a loaded machine lost the first frames
        assert cam.playback_device is not None and not cam.playback_device.is_real_time()
        cam.start()
        assert cam.wait_end_of_file(20.0)
    assert (cam.width, cam.height) == (W, H)
    assert [e.kind for e in back.events] == ["end_of_file"]
    assert len(back.images) == len(live.images)
    for a, b in zip(live.images, back.images, strict=True):
        np.testing.assert_array_equal(a.image, b.image)
        assert (a.seq, a.t_device_ns) == (b.seq, b.t_device_ns)
        assert a.meta["timestamp_domain"] == b.meta["timestamp_domain"] == "global_time"
        assert abs(a.meta["global_timestamp_ns"] - b.meta["global_timestamp_ns"]) < 1000
    np.testing.assert_allclose(cam.intrinsics, live.images[0].meta["K"])


def _depth_config(**kwargs) -> RealSenseConfig:
    return RealSenseConfig(width=W, height=H, depth=True, depth_width=DW, depth_height=DH, **kwargs)


def test_unaligned_depth_is_the_raw_frame_in_sensor_units_and_says_so(frames):
    sw = SoftwareL515(depth=True)
    rng = np.random.default_rng(3)
    depth = [rng.integers(200, 4000, (DH, DW), dtype=np.uint16) for _ in range(3)]
    cam = RealSenseCamera(_depth_config(align_depth=False), device=sw.device)
    got = _stream_through(cam, sw, frames[:3], range(3), global_base_ms=None, depth=depth)
    assert sorted(cam.global_time_sensors) == ["L500 Depth Sensor", "RGB Camera"]
    for k, (sample, d) in enumerate(zip(got.images, depth, strict=True)):
        np.testing.assert_array_equal(sample.meta["depth"], d)
        assert sample.meta["depth"].dtype == np.uint16
        assert sample.meta["depth_scale_m"] == sample.meta["depth_units_m"] == pytest.approx(0.00025)
        assert sample.meta["depth_aligned"] is False
        assert sample.meta["depth_frame_counter"] == sample.seq == k
        # colour and depth were captured together: both carry the injected hardware time
        assert sample.t_device_ns == sample.meta["depth_t_device_ns"] == (5_000_000 + 33_333 * k) * 1000


def test_live_software_device_depth_is_not_aligned_and_the_driver_says_why(frames):
    # pyrealsense2 2.54's software_video_frame has no depth_units, so its depth frames carry none and
    # rs.align would put every pixel at z = 0 (all "no depth"): the driver refuses instead
    sw = SoftwareL515(depth=True)
    cam = RealSenseCamera(_depth_config(), device=sw.device)
    got = Collector()
    cam.subscribe(got)
    with cam:
        cam.start()
        sw.push(frames[0], counter=0, hw_us=5_000_000, depth=np.full((DH, DW), 4000, np.uint16))
        error = got.wait_event("error")
    assert "with depth units" in error.detail and "align_depth=False" in error.detail
    assert not got.images


def _aligned_through_bag(tmp_path: Path, frames, depth, offset_us: int) -> tuple[Collector, Collector]:
    """Record a software L515 (raw depth) to a .bag, then play it back with depth aligned to colour."""
    bag = tmp_path / "l515-depth.bag"
    sw = SoftwareL515(depth=True, pinholes=(COLOR_PINHOLE, DEPTH_PINHOLE))
    cam = RealSenseCamera(_depth_config(align_depth=False, record_path=bag), device=sw.device)
    counters = range(len(depth))
    live = _stream_through(cam, sw, frames[: len(depth)], counters, depth=depth, depth_offset_us=offset_us)
    cam = RealSenseCamera(RealSenseConfig(playback_path=bag, timeout_s=0.5))
    back = Collector()
    cam.subscribe(back)
    with cam:
        cam.start()
        assert cam.wait_end_of_file(20.0)
    assert (cam.width, cam.height) == (W, H) and len(back.images) == len(depth)
    return live, back


def test_depth_is_aligned_to_colour_in_mm_with_its_own_timestamps(frames, tmp_path: Path):
    u = np.arange(DW, dtype=np.uint16)[None, :].repeat(DH, axis=0)
    plane = np.full((DH, DW), 4000, np.uint16)  # 1000 mm in the sensor's 0.25 mm units
    plane[50:70, 100:120] = 0  # a hole: no depth there
    ramp = (4000 + 4 * u).astype(np.uint16)  # 1000 mm + 1 mm per depth column
    live, back = _aligned_through_bag(tmp_path, frames, [plane, ramp], offset_us=150)

    for k, (a, b) in enumerate(zip(live.images, back.images, strict=True)):
        hw_us = 5_000_000 + 33_333 * k
        assert b.seq == a.seq == k and b.t_device_ns == a.t_device_ns == hw_us * 1000
        assert b.meta["depth_t_device_ns"] == a.meta["depth_t_device_ns"] == (hw_us + 150) * 1000
        assert b.meta["depth_frame_counter"] == k
        assert b.meta["depth_aligned"] is True and a.meta["depth_aligned"] is False
        assert b.meta["depth_scale_m"] == 0.001
        assert b.meta["depth_units_m"] == pytest.approx(0.00025)
        assert b.meta["depth"].shape == (H, W) and b.meta["depth"].dtype == np.uint16
        assert a.meta["depth"].shape == (DH, DW)
        np.testing.assert_allclose(b.meta["K"], [[1056, 0, 479.75], [0, 1056, 269.75], [0, 0, 1]])
        d = b.meta["depth"]
        # no depth maps outside colour columns 160..800 / rows 30..510
        for outside in (d[:29], d[512:], d[:, :159], d[:, 802:]):
            assert not outside.any()

    d = back.images[0].meta["depth"].astype(int)
    hole = np.zeros((H, W), bool)
    hole[130:171, 360:401] = True  # depth rows 50..69 / columns 100..119, with a 1-pixel margin
    inside = d[31:510, 161:800]
    assert (inside[~hole[31:510, 161:800]] == 1000).all()
    assert not d[132:169, 362:399].any()  # the hole's interior: still no depth
    assert (d > 0).sum() == pytest.approx(481 * 641 - 39 * 39, abs=2 * (481 + 641))

    d = back.images[1].meta["depth"].astype(int)[31:510, 161:800]
    x = np.arange(161, 800)
    expected = 1000 + (x - 160.75) / 2  # the ramp at each colour column's depth position
    assert np.abs(d - expected[None, :]).max() <= 1.0
    assert (d == d[:1]).all()  # constant down each column
    assert d[0, 0] == 1000 and d[0, -1] == 1000 + 319


def test_depth_to_mm_rounds_keeps_no_depth_and_clips():
    raw = np.array([[0, 1, 2, 3, 4001, 4002, 4003, 65535]], np.uint16)
    l515_units = float(np.float32(0.00025))  # the sensor reports it as a float32
    mm = depth_to_mm(raw, l515_units)
    assert mm.dtype == np.uint16 and mm.shape == raw.shape
    assert mm.tolist() == [[0, 0, 1, 1, 1000, 1001, 1001, 16384]]
    assert depth_to_mm(raw, 0.001).tolist() == raw.tolist()
    assert depth_to_mm(np.array([0, 20_000, 40_000], np.uint16), 0.002).tolist() == [0, 40_000, 65_535]


def test_mode_the_camera_does_not_offer_is_refused_with_the_offers():
    sw = SoftwareL515()
    cam = RealSenseCamera(RealSenseConfig(width=1920, height=1080), device=sw.device)
    cam.connect()
    with pytest.raises(
        CameraModeError, match=r"1920x1080 RGB8@30 not offered \(offers: color 960x540 RGB8@30\)"
    ):
        cam.configure()
    cam.close()


def test_no_l515_attached_gives_one_clear_line():
    if len(rs.context().query_devices()) and any(
        "L515" in d.get_info(rs.camera_info.name) for d in rs.context().query_devices()
    ):
        pytest.skip("an L515 is attached")
    cam = RealSenseCamera(RealSenseConfig())
    with pytest.raises(DeviceConnectionError) as info:
        cam.connect()
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("RealSenseCamera('camera'): no RealSense L515 attached (pyrealsense2 2.54.2")
    assert "2.55" in msg and "USB3" in msg


def test_missing_bag_file_is_a_connection_error(tmp_path: Path):
    with pytest.raises(DeviceConnectionError, match="no such .bag file"):
        RealSenseCamera(RealSenseConfig(playback_path=tmp_path / "nope.bag")).connect()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"width": 640, "height": 480}, r"width/height must be one of .*got \(640, 480\)"),
        ({"fps": 60}, r"fps must be one of \(30,\), got 60"),
        ({"depth_width": 100}, r"depth_width/depth_height must be one of"),
        ({"record_path": "x.mcap"}, r"record_path must end in .bag, got 'x.mcap'"),
        ({"record_path": "a.bag", "playback_path": "b.bag"}, "exclusive"),
        ({"timeout_s": 0}, r"timeout_s must be > 0"),
    ],
)
def test_config_is_checked(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RealSenseConfig(**kwargs)


def test_sdk_version_parsing():
    assert _version_tuple("2.54.2.5684") == (2, 54) < (2, 55)
    assert _version_tuple("2.55.1") >= (2, 55)
    assert _version_tuple("unknown") == (0,)
