"""Camera twins that replay frames: a recorded session's ``/camera/color`` from MCAP, or any frame list.

:class:`McapCameraReplay` reads ``sensor_msgs/msg/Image`` (``/camera/color``) or ``CompressedImage``
(``/camera/color/compressed``) with ``mcap_ros2.reader.read_ros2_messages`` and emits them as
:class:`ImageSample` with the session's timestamps mapped back to the host monotonic clock through
the file's ``time_anchor`` metadata: ``t_host_ns`` from ``log_time`` (receive time) and
``t_device_ns`` from ``publish_time`` (capture time; the original device clock is not in the image
messages). ``seq`` is the MCAP sequence (the device frame counter). ``realtime`` paces emission by
the recorded capture times; otherwise frames go out as fast as subscribers take them.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, Literal, NamedTuple

import cv2
import numpy as np
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages

from drivers.base import Camera, DeviceConnectionError, DeviceEvent, DeviceStatus, ImageSample
from drivers.threads import join_started

COLOR_TOPICS = ("/camera/color", "/camera/color/compressed")
Stamp = Literal["recorded", "now"]


def decode_image(schema: str, message: Any) -> np.ndarray:
    """The (H, W, 3) uint8 RGB array of an Image (rgb8/bgr8/mono8) or CompressedImage message."""
    get = message.get if isinstance(message, dict) else lambda k: getattr(message, k)
    name = schema.replace("/msg/", "/")
    if name == "sensor_msgs/Image":
        h, w, enc, step = int(get("height")), int(get("width")), str(get("encoding")), int(get("step"))
        channels = {"rgb8": 3, "bgr8": 3, "mono8": 1}.get(enc)
        if channels is None:
            raise ValueError(f"Image encoding {enc!r} is not supported (rgb8, bgr8, mono8)")
        rows = np.frombuffer(bytes(get("data")), np.uint8).reshape(h, step)[:, : w * channels]
        pixels = rows.reshape(h, w, channels)
        if enc == "bgr8":
            return np.ascontiguousarray(pixels[..., ::-1])
        return np.repeat(pixels, 3, axis=2) if channels == 1 else pixels.copy()
    if name == "sensor_msgs/CompressedImage":
        bgr = cv2.imdecode(np.frombuffer(bytes(get("data")), np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"CompressedImage ({get('format')!r}) could not be decoded")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    raise ValueError(f"{schema} is not an image type (sensor_msgs/msg/Image or CompressedImage)")


class ReplayFrame(NamedTuple):
    """One frame to replay: RGB image and its recorded times (host monotonic ns) and sequence."""

    image: np.ndarray
    t_device_ns: int
    t_host_ns: int
    seq: int
    meta: dict[str, Any]


class FrameReplayCamera(Camera):
    """A Camera twin emitting frames from ``source()`` on its own thread, like a real driver.

    :param source: returns a fresh iterator of :class:`ReplayFrame` each time the camera starts.
    :param width, height, fps: what the twin announces (the frames are not resized).
    :param intrinsics: 3×3 K put in each sample's ``meta["K"]`` (the recorder writes /camera/info).
    :param realtime: pace frames by their recorded ``t_device_ns`` spacing from the start time.
    :param stamp: ``"recorded"`` keeps the recorded times; ``"now"`` stamps ``t_host_ns`` with the
        emission time (re-recording a replay as a live session).
    """

    def __init__(
        self,
        source: Callable[[], Iterable[ReplayFrame]],
        *,
        name: str = "camera",
        width: int = 0,
        height: int = 0,
        fps: float = 30.0,
        intrinsics: np.ndarray | None = None,
        realtime: bool = False,
        stamp: Stamp = "recorded",
    ):
        super().__init__(name)
        if stamp not in ("recorded", "now"):
            raise ValueError(f"stamp must be one of ('recorded', 'now'), got {stamp!r}")
        self._source = source
        self.width, self.height, self.fps = width, height, fps
        self.intrinsics = intrinsics
        self.realtime = realtime
        self.stamp = stamp
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.end_of_file = threading.Event()
        self.frames_emitted = 0
        self.frames_late = 0  # realtime frames emitted more than one period after their due time

    def connect(self) -> None:
        """Nothing to open for a frame source (subclasses check their file here)."""
        self._require(DeviceStatus.CLOSED)
        self.status = DeviceStatus.CONNECTED

    def start(self) -> None:
        """Start emitting frames on the replay thread."""
        super().start()
        self._stop.clear()
        self.end_of_file.clear()
        self._thread = threading.Thread(target=self._run, name=f"replay:{self.name}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop emitting (the thread finishes the frame in hand)."""
        if self.status is not DeviceStatus.RUNNING:
            return
        self._stop.set()
        join_started(self._thread)
        self._thread = None
        super().stop()

    def close(self) -> None:
        """Stop; safe to call more than once."""
        self.stop()
        self.status = DeviceStatus.CLOSED

    def wait_end_of_file(self, timeout_s: float | None = None) -> bool:
        """Block until every frame has been emitted; True if so."""
        return self.end_of_file.wait(timeout_s)

    def _run(self) -> None:
        period_ns = 1e9 / self.fps if self.fps > 0 else 0.0
        t0_host: int | None = None
        t0_dev = 0
        for frame in self._source():
            if self._stop.is_set():
                return
            if self.realtime:
                if t0_host is None:
                    t0_host, t0_dev = time.monotonic_ns(), frame.t_device_ns
                due = t0_host + (frame.t_device_ns - t0_dev)
                delay_ns = due - time.monotonic_ns()
                if delay_ns > 0 and self._stop.wait(delay_ns / 1e9):
                    return
                if -delay_ns > period_ns:
                    self.frames_late += 1
            t_host = time.monotonic_ns() if self.stamp == "now" else frame.t_host_ns
            meta = dict(frame.meta)
            if self.intrinsics is not None:
                meta.setdefault("K", self.intrinsics)
            self._emit(
                ImageSample(
                    t_device_ns=frame.t_device_ns,
                    t_host_ns=t_host,
                    seq=frame.seq,
                    image=frame.image,
                    meta=meta,
                )
            )
            self.frames_emitted += 1
        now = time.monotonic_ns()
        self._emit(
            DeviceEvent(
                t_device_ns=now,
                t_host_ns=now,
                seq=self.frames_emitted,
                kind="end_of_file",
                detail=f"{self.frames_emitted} frame(s) replayed",
            )
        )
        self.end_of_file.set()


class McapCameraReplay(FrameReplayCamera):
    """Replays a session's colour frames (raw or compressed) from an MCAP file.

    :param path: the session file.
    :param topic: image topic; default the first of ``/camera/color``, ``/camera/color/compressed``
        present in the file.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        topic: str | None = None,
        name: str = "camera",
        realtime: bool = False,
        stamp: Stamp = "recorded",
    ):
        super().__init__(self._frames, name=name, realtime=realtime, stamp=stamp)
        self.path = Path(path)
        self.topic = topic
        self._offset_ns = 0  # utc - monotonic from the file's time anchor
        self.frame_count = 0

    def __repr__(self) -> str:
        return f"McapCameraReplay({self.name!r}, {str(self.path)!r})"

    __str__ = __repr__

    def connect(self) -> None:
        """Check the file, find the image topic, read the time anchor, size, rate and K."""
        if not self.path.is_file():
            raise DeviceConnectionError(f"{self}: no such session file")
        try:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                summary = reader.get_summary()
                anchor = {m.name: m.metadata for m in reader.iter_metadata()}.get("time_anchor")
        except Exception as exc:  # noqa: BLE001 - any reader failure means "not a readable MCAP"
            raise DeviceConnectionError(f"{self}: not a readable MCAP file ({exc})") from None
        channels = {c.topic: c.id for c in summary.channels.values()} if summary else {}
        counts = summary.statistics.channel_message_counts if summary and summary.statistics else {}
        topic = self.topic or next((t for t in COLOR_TOPICS if t in channels), None)
        if topic is None or topic not in channels:
            raise DeviceConnectionError(
                f"{self}: no image topic {self.topic or COLOR_TOPICS} in the file "
                f"(topics: {sorted(channels)})"
            )
        self.topic = topic
        self.frame_count = int(counts.get(channels[topic], 0))
        if anchor:
            self._offset_ns = int(anchor["utc_ns"]) - int(anchor["monotonic_ns"])
        self._probe(topic)
        super().connect()

    def _probe(self, topic: str) -> None:
        first_t: int | None = None
        for n, msg in enumerate(read_ros2_messages(str(self.path), topics=[topic])):
            if n == 0:
                self.height, self.width = self._decode(msg).shape[:2]
                first_t = msg.publish_time_ns
            else:
                span = msg.publish_time_ns - (first_t or 0)
                self.fps = round(n * 1e9 / span, 3) if span > 0 else self.fps
            if n >= 10:
                break
        info = next(
            iter(read_ros2_messages(str(self.path), topics=[topic.split("/color")[0] + "/info"])), None
        )
        if info is not None:
            self.intrinsics = np.array(info.ros_msg.k, float).reshape(3, 3)

    @staticmethod
    def _decode(msg: Any) -> np.ndarray:
        return decode_image(msg.schema.name, msg.ros_msg)

    def _frames(self) -> Iterator[ReplayFrame]:
        for msg in read_ros2_messages(str(self.path), topics=[self.topic]):
            meta = {
                "replay_of": str(self.path),
                "log_time_ns": msg.log_time_ns,
                "publish_time_ns": msg.publish_time_ns,
            }
            yield ReplayFrame(
                image=self._decode(msg),
                t_device_ns=msg.publish_time_ns - self._offset_ns,
                t_host_ns=msg.log_time_ns - self._offset_ns,
                seq=msg.sequence_count,
                meta=meta,
            )
