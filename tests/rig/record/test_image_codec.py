"""Image storage: raw / PNG / JPEG messages, the encoder pool, and a round trip through the recorder."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from drivers.base import ImageSample
from rig.record.image_codec import (
    ImageDroppedError,
    ImageEncoderPool,
    ImageStorage,
    decode_image,
    encode_image,
)
from rig.record.recorder import Recorder, TimeAnchor
from sim.camera_replay import FrameReplayCamera, ReplayFrame

H, W = 48, 64


def speckle(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), (0, 0), 1.5)


def sample(k: int, image: np.ndarray | None = None) -> ImageSample:
    return ImageSample(
        t_device_ns=k, t_host_ns=10_000 + k * 33_000_000, seq=k, image=speckle(k) if image is None else image
    )


def psnr_db(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(float) - b.astype(float)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def test_raw_is_an_rgb8_image_message():
    img = speckle(0)
    enc = encode_image(sample(0, img), 1_500_000_000, ImageStorage())
    assert (enc.topic_suffix, enc.schema) == ("color", "sensor_msgs/msg/Image")
    m = enc.message
    assert (m["height"], m["width"], m["encoding"], m["step"], m["is_bigendian"]) == (H, W, "rgb8", 3 * W, 0)
    assert m["header"] == {"stamp": {"sec": 1, "nanosec": 500_000_000}, "frame_id": "camera"}
    assert m["data"] == img.tobytes()
    np.testing.assert_array_equal(decode_image(enc.schema, m), img)


def test_png_is_lossless_and_colours_are_not_swapped():
    img = speckle(1)
    img[0, 0] = (255, 0, 0)  # pure red stays red in any PNG viewer
    enc = encode_image(sample(1, img), 0, ImageStorage(format="png"))
    assert (enc.topic_suffix, enc.schema, enc.message["format"]) == (
        "color/compressed",
        "sensor_msgs/msg/CompressedImage",
        "png",
    )
    np.testing.assert_array_equal(decode_image(enc.schema, enc.message), img)
    png_rgb = cv2.imdecode(np.frombuffer(enc.message["data"], np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    assert png_rgb[0, 0].tolist() == [255, 0, 0]


def test_jpeg_quality_trades_size_for_error():
    img = speckle(2)
    hi = encode_image(sample(2, img), 0, ImageStorage(format="jpeg", jpeg_quality=95)).message
    lo = encode_image(sample(2, img), 0, ImageStorage(format="jpeg", jpeg_quality=30)).message
    assert hi["format"] == "jpeg" and len(lo["data"]) < len(hi["data"])
    schema = "sensor_msgs/msg/CompressedImage"
    assert psnr_db(decode_image(schema, hi), img) > 35.0
    assert psnr_db(decode_image(schema, hi), img) > psnr_db(decode_image(schema, lo), img)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"format": "tiff"}, r"format must be one of \('raw', 'png', 'jpeg'\), got 'tiff'"),
        ({"format": "jpeg", "jpeg_quality": 0}, r"jpeg_quality must be an int in \[1, 100\], got 0"),
        ({"png_level": 10}, r"png_level must be an int in \[0, 9\], got 10"),
    ],
)
def test_storage_config_is_checked(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ImageStorage(**kwargs)


def test_wrong_image_shape_is_refused():
    bad = ImageSample(t_device_ns=0, t_host_ns=0, seq=4, image=np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match=r"frame seq 4: need an \(H, W, 3\) uint8 RGB image"):
        encode_image(bad, 0, ImageStorage())


def test_pool_bounds_pending_frames_and_counts_drops():
    with ImageEncoderPool(ImageStorage(format="png"), workers=2, max_pending=2) as pool:
        samples = [sample(k) for k in range(5)]
        assert [pool.submit(s) for s in samples] == [True, True, False, False, False]
        assert (pool.submitted, pool.dropped, pool.pending) == (2, 3, 2)
        suffix, msg = pool(samples[0], 7)
        assert suffix == "color/compressed" and msg["header"]["stamp"] == {"sec": 0, "nanosec": 7}
        np.testing.assert_array_equal(decode_image("sensor_msgs/msg/CompressedImage", msg), samples[0].image)
        pool(samples[1], 8)
        with pytest.raises(ImageDroppedError, match="frame seq 2 dropped: 2 frames were already waiting"):
            pool(samples[2], 9)
        assert pool.pending == 0 and pool.encoded == 2
        assert pool.submit(sample(5))  # room again once the writer has collected


def test_frames_the_writer_skipped_are_released():
    with ImageEncoderPool(ImageStorage(), max_pending=3) as pool:
        a, b, c = sample(0), sample(1), sample(2)
        for s in (a, b, c):
            pool.submit(s)
        pool(c, 0)  # the writer never asked for a and b (its own queue dropped them)
        assert (pool.pending, pool.orphaned) == (0, 2)


def test_a_frame_never_submitted_is_encoded_inline():
    with ImageEncoderPool(ImageStorage(format="jpeg")) as pool:
        suffix, msg = pool(sample(3), 0)
        assert suffix == "color/compressed" and msg["format"] == "jpeg" and pool.encoded == 0


def _camera(n: int) -> FrameReplayCamera:
    frames = [
        ReplayFrame(
            image=speckle(k),
            t_device_ns=k * 33_333_333,
            t_host_ns=5_000 + k * 33_333_333,
            seq=100 + k,
            meta={"K": np.diag([500.0, 500.0, 1.0])},
        )
        for k in range(n)
    ]
    return FrameReplayCamera(lambda: iter(frames), width=W, height=H)


@pytest.mark.parametrize("fmt", ["raw", "png", "jpeg"])
def test_recorder_round_trip_through_the_pool(tmp_path, fmt):
    path = tmp_path / f"{fmt}.mcap"
    anchor = TimeAnchor(monotonic_ns=0, utc_ns=1_700_000_000_000_000_000)
    storage = ImageStorage(format=fmt)
    cam = _camera(12)
    with ImageEncoderPool(storage, max_pending=64) as pool:
        with Recorder(path, anchor=anchor, image_encoder=pool, block_when_full=True) as rec:
            pool.attach(cam)  # before the recorder, so each frame is submitted on arrival
            rec.attach(cam)
            with cam:
                cam.start()
                assert cam.wait_end_of_file(10.0)
        assert pool.encoded == 12 and pool.dropped == 0
    topic = "/camera/" + storage.topic_suffix
    with open(path, "rb") as f:
        msgs = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topic))
    assert [m.sequence for _, _, m, _ in msgs] == list(range(100, 112))
    for k, (schema, _, m, ros) in enumerate(msgs):
        assert schema.name == storage.schema
        assert m.log_time == anchor.utc_ns + 5_000 + k * 33_333_333
        assert ros.header.stamp.sec * 10**9 + ros.header.stamp.nanosec == m.publish_time
        img = decode_image(schema.name, ros)
        if fmt == "jpeg":
            assert psnr_db(img, speckle(k)) > 30.0
        else:
            np.testing.assert_array_equal(img, speckle(k))


def test_pool_drops_show_in_the_recorder_stats(tmp_path):
    path = tmp_path / "d.mcap"
    cam = _camera(5)
    with ImageEncoderPool(ImageStorage(format="png"), max_pending=2) as pool:
        rec = Recorder(path, image_encoder=pool)
        pool.attach(cam)
        rec.attach(cam)
        with cam:  # emitted before the writer runs: the pool holds 2, refuses 3
            cam.start()
            assert cam.wait_end_of_file(10.0)
        rec.open()
        rec.close()
    assert pool.dropped == 3
    assert rec.counts["/camera/color/compressed"] == 2
    assert rec.dropped["/camera/color/compressed"] == 3
