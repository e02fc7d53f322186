"""How camera frames are stored: raw ``sensor_msgs/msg/Image`` or PNG / JPEG ``CompressedImage``.

Raw rgb8 is the default (lossless, cheapest on the CPU, largest on disk); PNG is lossless and
slow; JPEG is lossy with a quality knob. Compression runs on an :class:`ImageEncoderPool` of worker
threads that starts on each frame as it arrives, so the acquisition thread never waits for it and
the recorder's writer thread only collects finished messages, in arrival order.

>>> import numpy as np
>>> from drivers.base import ImageSample
>>> s = ImageSample(t_device_ns=0, t_host_ns=5, seq=0, image=np.zeros((2, 3, 3), np.uint8))
>>> enc = encode_image(s, 1_000_000_005, ImageStorage(format="png"))
>>> enc.topic_suffix, enc.message["format"], enc.message["header"]["stamp"]
('color/compressed', 'png', {'sec': 1, 'nanosec': 5})
>>> decode_image(enc.schema, enc.message).shape
(2, 3, 3)
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple, get_args

import cv2
import numpy as np

from drivers.base import Device, ImageSample, Sample
from rig.record import messages as msgs
from sim.camera_replay import decode_image

__all__ = [
    "COMPRESSED_SCHEMA",
    "IMAGE_SCHEMA",
    "EncodedImage",
    "ImageDroppedError",
    "ImageEncoder",
    "ImageEncoderPool",
    "ImageStorage",
    "decode_image",
    "encode_image",
]

ImageFormat = Literal["raw", "png", "jpeg"]
IMAGE_FORMATS: tuple[str, ...] = get_args(ImageFormat)
IMAGE_SCHEMA = "sensor_msgs/msg/Image"
COMPRESSED_SCHEMA = "sensor_msgs/msg/CompressedImage"


@dataclass(frozen=True, kw_only=True)
class ImageStorage:
    """How frames are written.

    :param format: ``"raw"`` (Image rgb8, default), ``"png"`` (lossless) or ``"jpeg"`` (lossy).
    :param jpeg_quality: JPEG quality 1–100 (only for ``"jpeg"``).
    :param png_level: zlib level 0–9 for PNG; 1 is fastest, higher levels save little on photos.
    :param depth_format: aligned depth (when the camera gives it): ``"raw"`` (Image 16UC1 mm, default) or
        ``"png"`` (lossless 16-bit PNG ``CompressedImage`` on ``depth/compressed``).
    """

    format: ImageFormat = "raw"
    jpeg_quality: int = 90
    png_level: int = 1
    depth_format: Literal["raw", "png"] = "raw"

    def __post_init__(self) -> None:
        if self.format not in IMAGE_FORMATS:
            raise ValueError(f"ImageStorage.format must be one of {IMAGE_FORMATS}, got {self.format!r}")
        if not (isinstance(self.jpeg_quality, int) and 1 <= self.jpeg_quality <= 100):
            raise ValueError(
                f"ImageStorage.jpeg_quality must be an int in [1, 100], got {self.jpeg_quality!r}"
            )
        if self.depth_format not in ("raw", "png"):
            raise ValueError(f"ImageStorage.depth_format must be 'raw' or 'png', got {self.depth_format!r}")
        if not (isinstance(self.png_level, int) and 0 <= self.png_level <= 9):
            raise ValueError(f"ImageStorage.png_level must be an int in [0, 9], got {self.png_level!r}")

    @property
    def schema(self) -> str:
        """The ROS 2 message type of the stored frames."""
        return IMAGE_SCHEMA if self.format == "raw" else COMPRESSED_SCHEMA

    @property
    def topic_suffix(self) -> str:
        """Topic under the camera's name: ``color`` (raw) or ``color/compressed`` (ROS convention)."""
        return "color" if self.format == "raw" else "color/compressed"


class EncodedImage(NamedTuple):
    """One frame ready for the writer: topic suffix, ROS 2 type and message dict."""

    topic_suffix: str
    schema: str
    message: dict[str, Any]


class ImageDroppedError(Exception):
    """The encoder pool was full when this frame arrived, so it was not encoded (counted as a drop)."""

    def __init__(self, seq: int, max_pending: int):
        self.seq = seq
        super().__init__(f"frame seq {seq} dropped: {max_pending} frames were already waiting to be encoded")


def encode_image(
    sample: ImageSample, t_ns: int, storage: ImageStorage, *, frame_id: str = "camera"
) -> EncodedImage:
    """Turn a frame into the message dict for ``storage``, header stamped ``t_ns`` (session timeline)."""
    image = np.ascontiguousarray(sample.image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(
            f"frame seq {sample.seq}: need an (H, W, 3) uint8 RGB image, got {image.shape} {image.dtype}"
        )
    if storage.format == "raw":
        return EncodedImage("color", IMAGE_SCHEMA, msgs.image_msg(image, t_ns, frame_id))
    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)  # OpenCV encoders take BGR; decoders give it back
    if storage.format == "png":
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, storage.png_level])
    else:
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, storage.jpeg_quality])
    if not ok:
        raise ValueError(f"frame seq {sample.seq}: OpenCV could not encode it as {storage.format}")
    message = {"header": msgs.header(t_ns, frame_id), "format": storage.format, "data": buf.tobytes()}
    return EncodedImage("color/compressed", COMPRESSED_SCHEMA, message)


class ImageEncoder:
    """Encode inline; callable as the recorder's ``image_encoder`` (runs on its writer thread)."""

    def __init__(self, storage: ImageStorage | None = None, *, frame_id: str = "camera"):
        self.storage = storage or ImageStorage()
        self.topic_suffix = self.storage.topic_suffix
        self.frame_id = frame_id

    def __call__(self, sample: ImageSample, t_ns: int) -> tuple[str, dict[str, Any]]:
        enc = encode_image(sample, t_ns, self.storage, frame_id=self.frame_id)
        return enc.topic_suffix, enc.message


@dataclass
class _Entry:
    index: int
    sample: ImageSample
    future: Future[EncodedImage] | None  # None: refused because the pool was full


class ImageEncoderPool(ImageEncoder):
    """Encode frames on ``workers`` threads as they arrive; hand them to the writer in order.

    Use it as the recorder's ``image_encoder`` and :meth:`attach` it to the camera *before*
    ``Recorder.attach(camera)``, so each frame is submitted on arrival. The writer thread then calls
    the pool with the same sample and gets the finished message (waiting only if it is still being
    encoded). At most ``max_pending`` frames are held between arrival and collection; a frame
    arriving when the pool is full is dropped and counted (the call for it raises
    :class:`ImageDroppedError`) rather than blocking acquisition or growing memory without bound.

    :param storage: format and quality.
    :param workers: encoder threads; default 1 for raw and JPEG, all cores for PNG.
    :param max_pending: frames accepted but not yet collected by the writer.
    """

    def __init__(
        self,
        storage: ImageStorage | None = None,
        *,
        workers: int | None = None,
        max_pending: int = 30,
        frame_id: str = "camera",
    ):
        super().__init__(storage, frame_id=frame_id)
        if workers is None:
            workers = (os.cpu_count() or 1) if self.storage.format == "png" else 1
        if workers < 1 or max_pending < 1:
            raise ValueError(
                f"ImageEncoderPool: workers and max_pending must be >= 1, got {workers}, {max_pending}"
            )
        self.workers = workers
        self.max_pending = max_pending
        self._executor = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="image-encoder")
        self._entries: OrderedDict[int, _Entry] = OrderedDict()
        self._lock = threading.Lock()
        self._pending = 0
        self._index = 0
        self.submitted = 0
        self.dropped = 0
        self.encoded = 0
        self.orphaned = 0  # encoded but never collected (the recorder dropped the frame itself)
        self._closed = False

    def attach(self, device: Device) -> None:
        """Submit every ImageSample ``device`` emits (call before ``Recorder.attach(device)``)."""
        device.subscribe(self._on_sample)

    def _on_sample(self, sample: Sample) -> None:
        if isinstance(sample, ImageSample):
            self.submit(sample)

    def submit(self, sample: ImageSample) -> bool:
        """Start encoding ``sample`` now; False (and a counted drop) when ``max_pending`` are waiting."""
        with self._lock:
            self._index += 1
            if self._closed or self._pending >= self.max_pending:
                self.dropped += 1
                self._entries[id(sample)] = _Entry(self._index, sample, None)
                return False
            self._pending += 1
            self.submitted += 1
            # header stamp is set at collection time; encoding does not depend on it
            future = self._executor.submit(encode_image, sample, 0, self.storage, frame_id=self.frame_id)
            self._entries[id(sample)] = _Entry(self._index, sample, future)
            return True

    def __call__(self, sample: ImageSample, t_ns: int) -> tuple[str, dict[str, Any]]:
        """The encoded message for ``sample`` stamped ``t_ns``; encodes inline if never submitted."""
        with self._lock:
            entry = self._entries.pop(id(sample), None)
            if entry is not None and entry.sample is not sample:
                entry = None
            # entries older than this one were skipped by the writer: release them
            while entry is not None and self._entries:
                key, old = next(iter(self._entries.items()))
                if old.index > entry.index:
                    break
                del self._entries[key]
                if old.future is not None:
                    self._pending -= 1
                    self.orphaned += 1
        if entry is None:
            return super().__call__(sample, t_ns)
        if entry.future is None:
            raise ImageDroppedError(sample.seq, self.max_pending)
        try:
            enc = entry.future.result()
        finally:
            with self._lock:
                self._pending -= 1
        self.encoded += 1
        message = dict(enc.message)
        message["header"] = msgs.header(t_ns, self.frame_id)
        return enc.topic_suffix, message

    @property
    def pending(self) -> int:
        """Frames accepted and not yet collected."""
        return self._pending

    def close(self) -> None:
        """Stop the worker threads (after the recorder has closed); idempotent."""
        with self._lock:
            self._closed = True
            self._entries.clear()
        self._executor.shutdown(wait=True)

    def __enter__(self) -> ImageEncoderPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
