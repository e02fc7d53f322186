"""Replay twin: a session written by the recorder comes back frame for frame with its timestamps."""

from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest

from drivers.base import DeviceConnectionError, DeviceEvent, ImageSample, Sample, WrenchSample
from rig.record.image_codec import ImageEncoderPool, ImageStorage
from rig.record.recorder import Recorder, TimeAnchor
from sim.camera_replay import FrameReplayCamera, McapCameraReplay, ReplayFrame

H, W = 36, 52
K = np.array([[400.0, 0, 26], [0, 400.0, 18], [0, 0, 1]])


def speckle(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), (0, 0), 1.2)


class Collector:
    def __init__(self) -> None:
        self.images: list[ImageSample] = []
        self.events: list[DeviceEvent] = []
        self.lock = threading.Lock()

    def __call__(self, s: Sample) -> None:
        with self.lock:
            (self.images if isinstance(s, ImageSample) else self.events).append(s)


def _frames(n: int) -> list[ReplayFrame]:
    # host times with jitter and one 2-frame gap, as a live camera would give
    t = [1_000_000 + k * 33_333_333 + (k % 3) * 400_000 + (66_666_666 if k >= 6 else 0) for k in range(n)]
    return [
        ReplayFrame(
            image=speckle(k), t_device_ns=k, t_host_ns=t[k], seq=50 + k + (2 if k >= 6 else 0), meta={"K": K}
        )
        for k in range(n)
    ]


def _record(path, storage: ImageStorage, frames: list[ReplayFrame]) -> None:
    anchor = TimeAnchor(monotonic_ns=123, utc_ns=1_700_000_000_000_000_000)
    cam = FrameReplayCamera(lambda: iter(frames), width=W, height=H)
    # capture time = receive time, so the expected replay times are exact
    with (
        ImageEncoderPool(storage) as pool,
        Recorder(
            path,
            anchor=anchor,
            image_encoder=pool,
            block_when_full=True,
            capture_time=lambda _name, s: s.t_host_ns,
        ) as rec,
    ):
        pool.attach(cam)
        rec.attach(cam)
        rec.write_sample(
            "ft", WrenchSample(t_device_ns=0, t_host_ns=5, seq=0, force_n=(0, 0, 1), torque_nm=(0, 0, 0))
        )
        with cam:
            cam.start()
            assert cam.wait_end_of_file(10.0)


def _replay(path, **kwargs) -> tuple[McapCameraReplay, Collector]:
    cam = McapCameraReplay(path, **kwargs)
    got = Collector()
    cam.subscribe(got)
    with cam:
        cam.start()
        assert cam.wait_end_of_file(10.0)
    return cam, got


@pytest.mark.parametrize("fmt", ["raw", "png"])
def test_replay_gives_back_the_recorded_frames_and_times(tmp_path, fmt):
    path = tmp_path / "s.mcap"
    frames = _frames(10)
    _record(path, ImageStorage(format=fmt), frames)
    cam, got = _replay(path)

    assert cam.topic == ("/camera/color" if fmt == "raw" else "/camera/color/compressed")
    assert (cam.width, cam.height, cam.frame_count) == (W, H, 10)
    np.testing.assert_allclose(cam.intrinsics, K)
    assert [e.kind for e in got.events] == ["end_of_file"]
    assert [s.seq for s in got.images] == [f.seq for f in frames]
    for s, f in zip(got.images, frames, strict=True):
        np.testing.assert_array_equal(s.image, f.image)
        assert s.t_host_ns == f.t_host_ns  # log_time mapped back through the time anchor
        assert s.t_device_ns == f.t_host_ns  # publish_time: the capture time the recorder was given
        np.testing.assert_allclose(s.meta["K"], K)


def test_realtime_replay_with_fresh_stamps(tmp_path):
    path = tmp_path / "s.mcap"
    frames = _frames(4)
    _record(path, ImageStorage(format="jpeg", jpeg_quality=95), frames)
    cam, got = _replay(path, realtime=True, stamp="now")
    assert [s.seq for s in got.images] == [f.seq for f in frames]
    assert all(s.t_host_ns != f.t_host_ns for s, f in zip(got.images, frames, strict=True))
    t = [s.t_host_ns for s in got.images]
    assert t == sorted(t)


def test_missing_file_and_missing_topic_are_clear(tmp_path):
    with pytest.raises(DeviceConnectionError, match="no such session file"):
        McapCameraReplay(tmp_path / "none.mcap").connect()
    path = tmp_path / "ft_only.mcap"
    with Recorder(path) as rec:
        rec.write_sample(
            "ft", WrenchSample(t_device_ns=0, t_host_ns=5, seq=0, force_n=(0, 0, 1), torque_nm=(0, 0, 0))
        )
    with pytest.raises(DeviceConnectionError, match=r"no image topic .* \(topics: \[.*'/ft/wrench'.*\]\)"):
        McapCameraReplay(path).connect()


def test_stamp_choice_is_checked():
    with pytest.raises(ValueError, match=r"stamp must be one of \('recorded', 'now'\), got 'utc'"):
        FrameReplayCamera(lambda: iter(()), stamp="utc")  # type: ignore[arg-type]
