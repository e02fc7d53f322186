"""OAK driver on depthai 3.x without a device.

A Camera node needs a connected device, so the capture loop is run on a host-only pipeline whose
``ReplayVideo`` node plays a video file into the same output queue; frame handling is also fed real
``dai.ImgFrame`` objects; and the absence of a device must give a one-line error.
"""

from __future__ import annotations

import datetime
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

dai = pytest.importorskip("depthai")

from drivers.base import DeviceConnectionError, DeviceEvent, DeviceStatus, DriverError, ImageSample, Sample  # noqa: E402
from drivers.camera.oak import OakCamera, OakConfig, build_pipeline, td_ns  # noqa: E402

W, H, FPS = 320, 240, 30


def write_video(path: Path, n: int) -> list[np.ndarray]:
    """Smooth seeded frames (so NV12 chroma subsampling costs little) as a lossless FFV1 file."""
    rng = np.random.default_rng(5)
    frames = [
        cv2.GaussianBlur(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), (0, 0), 4.0) for _ in range(n)
    ]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), FPS, (W, H))
    for rgb in frames:
        writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    writer.release()
    return frames


class Collector:
    def __init__(self) -> None:
        self.images: list[ImageSample] = []
        self.events: list[DeviceEvent] = []
        self.lock = threading.Lock()

    def __call__(self, sample: Sample) -> None:
        with self.lock:
            (self.images if isinstance(sample, ImageSample) else self.events).append(sample)


@pytest.mark.parametrize(("frame_type", "max_err"), [("BGR888i", 0.0), ("NV12", 3.0)])
def test_capture_loop_runs_a_real_depthai_pipeline_from_a_replayed_video(tmp_path, frame_type, max_err):
    video = tmp_path / "oak.avi"
    frames = write_video(video, 8)
    cam = OakCamera(
        OakConfig(width=W, height=H, fps=FPS, frame_type=frame_type, replay_path=video, queue_size=16)
    )
    got = Collector()
    cam.subscribe(got)
    with cam:
        cam.start()
        assert cam.wait_end_of_stream(20.0)

    assert [e.kind for e in got.events] == ["end_of_file"]
    assert [s.seq for s in got.images] == list(range(len(frames)))
    assert cam.frames_dropped == 0
    for sample, rgb in zip(got.images, frames, strict=True):
        assert sample.image.shape == (H, W, 3)
        assert np.abs(sample.image.astype(float) - rgb).mean() <= max_err
        assert sample.meta["frame_type"] == frame_type
        # getTimestamp() is on the host steady clock, the same clock as t_host_ns (not UTC, not device)
        assert abs(sample.meta["t_host_synced_ns"] - sample.t_host_ns) < 5e9
    t_dev = np.array([s.t_device_ns for s in got.images])
    assert np.all(np.diff(t_dev) > 0)


def test_camera_node_needs_a_device_pipeline():
    with pytest.raises(DriverError, match=r"cannot add the CAM_A camera \(Pipeline is host only"):
        build_pipeline(dai.Pipeline(False), OakConfig())


def test_no_device_gives_one_clear_line():
    if dai.Device.getAllAvailableDevices():
        pytest.skip("an OAK is attached")
    with pytest.raises(DeviceConnectionError) as info:
        OakCamera(OakConfig()).connect()
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("OakCamera('camera'): no OAK device found by depthai 3.")


def _img_frame(seq: int, t_dev_us: int) -> object:
    frame = dai.ImgFrame()
    frame.setCvFrame(np.full((H, W, 3), seq % 250, np.uint8), dai.ImgFrame.Type.BGR888i)
    frame.setSequenceNum(seq)
    frame.setTimestampDevice(datetime.timedelta(microseconds=t_dev_us))
    frame.setTimestamp(datetime.timedelta(microseconds=time.monotonic_ns() // 1000))
    return frame


def test_sequence_gaps_are_counted_as_drops():
    cam = OakCamera(OakConfig(width=W, height=H))
    got = Collector()
    cam.subscribe(got)
    for seq in (3, 4, 7, 8, 12):
        cam.handle_frame(_img_frame(seq, 1_000_000 + 33_333 * seq), time.monotonic_ns())
    assert cam.frames_dropped == 2 + 3
    assert [(e.kind, e.seq) for e in got.events] == [("frame_drop", 7), ("frame_drop", 12)]
    assert got.images[2].t_device_ns == (1_000_000 + 33_333 * 7) * 1000
    assert got.images[2].image[0, 0].tolist() == [7, 7, 7]


def test_timedelta_to_ns():
    assert td_ns(datetime.timedelta(days=1, seconds=2, microseconds=3)) == 86_402_000_003_000


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"socket": "CAM_Z"}, r"socket must be one of .* got 'CAM_Z'"),
        ({"frame_type": "YUV420p"}, r"frame_type must be one of .* got 'YUV420p'"),
        ({"width": 641}, r"must be even"),
        ({"queue_size": 0}, r"queue_size must be in \[1, 64\], got 0"),
        ({"fps": 0}, r"fps must be in \(0, 120\]"),
    ],
)
def test_config_is_checked(kwargs, match):
    with pytest.raises(ValueError, match=match):
        OakConfig(**kwargs)


def _depth_frame(seq: int, t_dev_us: int, mm: np.ndarray) -> object:
    frame = dai.ImgFrame()
    frame.setType(dai.ImgFrame.Type.RAW16)
    frame.setFrame(mm.astype(np.uint16))
    frame.setWidth(mm.shape[1])
    frame.setHeight(mm.shape[0])
    frame.setSequenceNum(seq)
    frame.setTimestampDevice(datetime.timedelta(microseconds=t_dev_us))
    return frame


def test_the_sync_nodes_colour_and_depth_group_becomes_one_sample_with_depth_in_mm():
    """What the device's Sync node hands the capture loop with ``depth``: a real ``dai.MessageGroup`` of a
    colour ImgFrame and a RAW16 depth ImgFrame (mm), through a real ``dai.MessageQueue``."""
    cam = OakCamera(OakConfig(width=W, height=H))
    cam._dai, cam._queue = dai, dai.MessageQueue("sync", 8, False)
    got = Collector()
    cam.subscribe(got)
    ramp = (np.arange(H * W) % 3000).reshape(H, W).astype(np.uint16)
    for seq in range(3):
        group = dai.MessageGroup()
        group["color"] = _img_frame(seq, 1_000_000 + 33_333 * seq)
        group["depth"] = _depth_frame(seq, 1_000_000 + 33_333 * seq + 1500, ramp + seq)
        cam._queue.send(group)
    small = dai.MessageGroup()  # depth aligned but at half size: scaled, never blended
    small["color"] = _img_frame(3, 1_100_000)
    small["depth"] = _depth_frame(3, 1_100_000, np.kron(np.array([[100, 200], [300, 400]]), np.ones((H // 4, W // 4))))
    cam._queue.send(small)
    cam.status = DeviceStatus.RUNNING
    runner = threading.Thread(target=cam._run)
    runner.start()
    deadline = time.monotonic() + 10
    while len(got.images) < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    cam._stop.set()
    runner.join(5)
    assert [s.seq for s in got.images] == [0, 1, 2, 3]
    for seq, sample in enumerate(got.images[:3]):
        assert np.array_equal(sample.meta["depth"], ramp + seq) and sample.meta["depth"].dtype == np.uint16
        assert sample.meta["depth_scale_m"] == 0.001 and sample.meta["depth_aligned"] is True
        assert sample.meta["depth_t_device_ns"] == sample.t_device_ns + 1_500_000  # the depth frame's own time
    scaled = got.images[3].meta["depth"]
    assert scaled.shape == (H, W) and set(np.unique(scaled)) == {100, 200, 300, 400}


def test_depth_needs_a_device():
    with pytest.raises(ValueError, match="depth needs a device"):
        OakConfig(depth=True, replay_path=Path("x.avi"))
    with pytest.raises(DriverError, match=r"cannot add the CAM_A camera \(Pipeline is host only"):
        build_pipeline(dai.Pipeline(False), OakConfig(depth=True))
