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
)

W, H = 960, 540
DW, DH = 320, 240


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


def _stream(kind, uid: int, width: int, height: int, fmt, bpp: int):
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid = kind, 0, uid
    vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = width, height, 30, bpp, fmt
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy = width, height, 1.1 * width, 1.1 * width
    intr.ppx, intr.ppy = width / 2 - 0.5, height / 2 + 0.25
    intr.model, intr.coeffs = rs.distortion.brown_conrady, [0.01, -0.02, 0.0, 0.0, 0.003]
    vs.intrinsics = intr
    return vs


class SoftwareL515:
    """An ``rs.software_device`` shaped like an L515: an RGB sensor (and a depth sensor), both with
    ``global_time_enabled`` (off by default, as on the real camera) and frame metadata."""

    def __init__(self, width: int = W, height: int = H, *, depth: bool = False):
        self.device = rs.software_device()
        self.device.register_info(rs.camera_info.name, "Intel RealSense L515")
        self.device.register_info(rs.camera_info.serial_number, "f0000001")
        self.color_sensor = self.device.add_sensor("RGB Camera")
        self.color = self.color_sensor.add_video_stream(
            _stream(rs.stream.color, 1, width, height, rs.format.rgb8, 3), True
        ).as_video_stream_profile()
        self.sensors = [self.color_sensor]
        self.depth_sensor = None
        if depth:
            self.depth_sensor = self.device.add_sensor("L500 Depth Sensor")
            self.depth = self.depth_sensor.add_video_stream(
                _stream(rs.stream.depth, 2, DW, DH, rs.format.z16, 2), True
            ).as_video_stream_profile()
            self.depth_sensor.add_read_only_option(rs.option.depth_units, 0.00025)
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
    ) -> None:
        """Inject one colour frame (and a depth frame with the same timestamps)."""
        pairs = [(self.color_sensor, self.color, rgb, 3)]
        if depth is not None:
            pairs.append((self.depth_sensor, self.depth, depth, 2))
        for sensor, profile, pixels, bpp in pairs:
            frame = rs.software_video_frame()
            frame.pixels = np.ascontiguousarray(pixels)
            frame.bpp, frame.stride = bpp, bpp * pixels.shape[1]
            if global_ms is None:
                frame.timestamp, frame.domain = hw_us / 1000.0, rs.timestamp_domain.hardware_clock
            else:
                frame.timestamp, frame.domain = global_ms, rs.timestamp_domain.global_time
            frame.frame_number = counter
            frame.profile = profile
            sensor.set_metadata(rs.frame_metadata_value.frame_counter, counter)
            sensor.set_metadata(rs.frame_metadata_value.frame_timestamp, hw_us)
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


def _stream_through(
    cam: RealSenseCamera,
    sw: SoftwareL515,
    frames,
    counters,
    t0_us=5_000_000,
    global_base_ms: float | None = 1.7e12,
    depth=None,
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
            sw.push(img, counter=counter, hw_us=hw_us, global_ms=g, depth=None if depth is None else depth[i])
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


def test_depth_is_streamed_with_its_scale(frames):
    sw = SoftwareL515(depth=True)
    rng = np.random.default_rng(3)
    depth = [rng.integers(200, 4000, (DH, DW), dtype=np.uint16) for _ in range(3)]
    cam = RealSenseCamera(
        RealSenseConfig(width=W, height=H, depth=True, depth_width=DW, depth_height=DH), device=sw.device
    )
    got = _stream_through(cam, sw, frames[:3], range(3), depth=depth)
    assert sorted(cam.global_time_sensors) == ["L500 Depth Sensor", "RGB Camera"]
    for sample, d in zip(got.images, depth, strict=True):
        np.testing.assert_array_equal(sample.meta["depth"], d)
        assert sample.meta["depth_scale_m"] == pytest.approx(0.00025)
        assert sample.meta["depth_frame_counter"] == sample.seq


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
