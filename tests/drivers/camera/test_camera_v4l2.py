"""V4L2 driver: the capture loop runs on a video file through the same OpenCV VideoCapture path."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.base import DeviceConnectionError, DeviceEvent, ImageSample, Sample
from drivers.camera.v4l2 import SELECT_TIMEOUT_ENV, V4L2Camera, V4L2Config, frames_missing

W, H, FPS = 320, 240, 30


def write_video(path: Path, n: int, *, seed: int = 0) -> list[np.ndarray]:
    """A lossless (FFV1) video of seeded speckle frames; returns the RGB frames written."""
    rng = np.random.default_rng(seed)
    frames = [
        cv2.GaussianBlur(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), (5, 5), 1.0) for _ in range(n)
    ]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), FPS, (W, H))
    assert writer.isOpened(), "OpenCV cannot write FFV1 here"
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


def _read_all(config: V4L2Config) -> tuple[V4L2Camera, Collector]:
    cam = V4L2Camera(config)
    got = Collector()
    cam.subscribe(got)
    with cam:
        cam.start()
        assert cam.wait_end_of_file(20.0)
    return cam, got


def test_capture_loop_reads_every_frame_with_its_timestamp(tmp_path: Path):
    video = tmp_path / "cam.avi"
    frames = write_video(video, 12)
    cam, got = _read_all(V4L2Config(device=str(video)))

    assert (cam.width, cam.height, cam.fps) == (W, H, FPS)
    assert cam.backend == "FFMPEG"
    assert [e.kind for e in got.events] == ["end_of_file"]
    assert len(got.images) == len(frames) and cam.frames_dropped == 0
    for k, (sample, rgb) in enumerate(zip(got.images, frames, strict=True)):
        np.testing.assert_array_equal(sample.image, rgb)  # FFV1 is lossless; BGR→RGB done by the driver
        assert sample.seq == k
        assert abs(sample.t_device_ns - k * 1e9 / FPS) < 1e3  # POS_MSEC of the frame just read
        assert sample.meta["pos_msec"] == pytest.approx(k * 1000 / FPS)
    t_host = [s.t_host_ns for s in got.images]
    assert t_host == sorted(t_host)


def test_realtime_file_playback_delivers_all_frames(tmp_path: Path):
    video = tmp_path / "cam.avi"
    frames = write_video(video, 4, seed=1)
    _, got = _read_all(V4L2Config(device=str(video), realtime=True))
    assert [s.seq for s in got.images] == list(range(len(frames)))


def test_missing_device_fails_in_one_line_after_fixing_the_read_timeout():
    cam = V4L2Camera(V4L2Config(device="/dev/video97", read_timeout_s=3))
    with pytest.raises(DeviceConnectionError) as info:
        cam.connect()
    assert str(info.value) == (
        "V4L2Camera('camera', '/dev/video97'): cannot open (no such file or device); run `rig camera list`"
    )
    # OpenCV reads the variable once per process; the driver set it before its first V4L2 open
    assert os.environ[SELECT_TIMEOUT_ENV] == str(cam.read_timeout_s)


def test_drop_estimate_from_timestamp_gaps():
    period = 1e9 / 30
    assert frames_missing(round(period), period) == 0
    assert frames_missing(round(1.4 * period), period) == 0  # jitter is not a drop
    assert frames_missing(round(2 * period), period) == 1
    assert frames_missing(round(5.1 * period), period) == 4


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"buffer_size": 0}, r"buffer_size must be in \[1, 10\], got 0"),
        ({"buffer_size": 11}, r"buffer_size must be in \[1, 10\], got 11"),
        ({"fourcc": "MJPEG"}, r"fourcc must be 4 ASCII characters .* got 'MJPEG'"),
        ({"read_timeout_s": 0.5}, r"read_timeout_s must be an int in \[1, 60\] s, got 0.5"),
        ({"width": 640, "height": None}, r"give both or neither"),
        ({"fps": 0}, r"fps must be > 0"),
    ],
)
def test_config_is_checked(kwargs, match):
    with pytest.raises(ValueError, match=match):
        V4L2Config(**kwargs)
