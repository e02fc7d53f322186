"""Read the camera stream and the phase events of an MCAP session recorded by the bench.

Camera: ``/camera/color`` (sensor_msgs/msg/Image, rgb8; bgr8, rgba8, bgra8 and mono8 are also
accepted) or ``/camera/color/compressed`` (sensor_msgs/msg/CompressedImage, decoded with
cv2.imdecode). A frame's time is its header stamp (capture time); when every stamp is zero the
MCAP publish_time is used instead. Events: ``/session/events`` (surgebench_msgs/msg/Event:
``builtin_interfaces/Time stamp``, ``string kind``, ``string detail``); the reader is tolerant:
a missing stamp falls back to publish_time, and an event whose kind is itself a phase name is read
as a phase event.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from surgemod.errors import InputFileError, NoCameraTopicError

__all__ = ["PhaseEvent", "SessionIndex", "read_session_index", "CAMERA_TOPICS", "EVENTS_TOPIC", "PHASES"]

#: Camera topics tried in order, with the schema each must carry.
CAMERA_TOPICS: tuple[tuple[str, str], ...] = (
    ("/camera/color", "sensor_msgs/msg/Image"),
    ("/camera/color/compressed", "sensor_msgs/msg/CompressedImage"),
)
EVENTS_TOPIC = "/session/events"
#: Phase names the protocols emit (event kind "phase", detail one of these).
PHASES = ("natural", "rest", "push", "lock", "release")

_IMAGE_SCHEMAS = {"sensor_msgs/msg/Image", "sensor_msgs/Image"}
_COMPRESSED_SCHEMAS = {"sensor_msgs/msg/CompressedImage", "sensor_msgs/CompressedImage"}


@dataclass(frozen=True, kw_only=True)
class PhaseEvent:
    """One session event; phase events have kind "phase" and the phase name as detail.

    :param t_ns: event time in ns, same clock as the frame header stamps.
    """

    t_ns: int
    kind: str
    detail: str


def _read_ros2(path: Path, topics: list[str], start_time: int | None = None, end_time: int | None = None):
    """read_ros2_messages, imported here because mcap_ros2.reader warns on import."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from mcap_ros2.reader import read_ros2_messages
    return read_ros2_messages(str(path), topics=topics, start_time=start_time, end_time=end_time)


def _topics(path: Path) -> dict[str, str]:
    """Topic -> schema name, from the summary (or a scan when the file has no summary)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is not None and summary.channels:
                return {
                    ch.topic: (summary.schemas[ch.schema_id].name if ch.schema_id in summary.schemas else "")
                    for ch in summary.channels.values()
                }
            out: dict[str, str] = {}
            for schema, channel, _ in reader.iter_messages():
                out[channel.topic] = schema.name if schema else ""
            return out
    except (McapError, OSError, ValueError) as exc:
        raise InputFileError(path, f"not a readable MCAP file ({exc})") from exc


def _stamp_ns(msg: Any) -> int:
    """Header stamp (or a bare `stamp`) of a decoded message in ns; 0 when absent."""
    stamp = getattr(getattr(msg, "header", None), "stamp", None) or getattr(msg, "stamp", None)
    if stamp is None:
        return 0
    return int(getattr(stamp, "sec", 0)) * 1_000_000_000 + int(getattr(stamp, "nanosec", 0))


def decode_image(msg: Any, schema_name: str) -> np.ndarray:
    """Decode an Image or CompressedImage message to (H, W, 3) uint8 RGB."""
    if schema_name in _COMPRESSED_SCHEMAS:
        bgr = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"cannot decode a {msg.format!r} compressed image")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    h, w, enc = int(msg.height), int(msg.width), str(msg.encoding).lower()
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1, "8uc3": 3}.get(enc)
    if channels is None:
        raise ValueError(f"image encoding {msg.encoding!r} is not one of rgb8, bgr8, rgba8, bgra8, mono8")
    step = int(msg.step) or w * channels
    buf = np.frombuffer(bytes(msg.data), np.uint8)
    if buf.size < h * step:
        raise ValueError(f"image data has {buf.size} bytes, expected {h * step}")
    img = buf[: h * step].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    if channels == 1:
        return np.repeat(img, 3, axis=2)
    if enc.startswith("bgr"):
        img = img[..., 2::-1]
    return np.ascontiguousarray(img[..., :3])


def _phase_event(t_ns: int, kind: str, detail: str) -> PhaseEvent:
    """Normalise an event: lower-case, a kind that is a phase name becomes a phase event."""
    kind, detail = kind.strip().lower(), detail.strip()
    if kind != "phase" and kind in PHASES and not detail:
        return PhaseEvent(t_ns=t_ns, kind="phase", detail=kind)
    if kind == "phase":
        m = re.match(r"[a-z_]+", detail.lower())
        detail = m.group(0) if m else detail.lower()
    return PhaseEvent(t_ns=t_ns, kind=kind, detail=detail)


@dataclass(frozen=True, kw_only=True)
class SessionIndex:
    """Where the frames of one camera topic are and when they were captured (no pixels held).

    :param t_ns: ndarray, shape (T,), int64: capture times in ascending order.
    :param log_ns: ndarray, shape (T,), int64: MCAP log_time of each frame (for ranged reads).
    """

    path: Path
    topic: str
    schema_name: str
    t_ns: np.ndarray
    log_ns: np.ndarray
    use_publish_time: bool
    frame_hw: tuple[int, int]
    events: tuple[PhaseEvent, ...]

    def iter_frames(self, start: int, stop: int) -> Iterator[np.ndarray]:
        """Decode frames start..stop-1 (in capture-time order) as (H, W, 3) uint8 RGB."""
        if stop <= start:
            return
        lo, hi = int(self.log_ns[start:stop].min()), int(self.log_ns[start:stop].max()) + 1
        pending: dict[int, np.ndarray] = {}
        want = start
        for m in _read_ros2(self.path, [self.topic], start_time=lo, end_time=hi):
            t = m.publish_time_ns if self.use_publish_time else _stamp_ns(m.ros_msg)
            i = int(np.searchsorted(self.t_ns, t))
            if not (start <= i < stop) or self.t_ns[i] != t:
                continue
            try:
                pending[i] = decode_image(m.ros_msg, self.schema_name)
            except ValueError as exc:
                raise InputFileError(self.path, f"frame {i} on {self.topic}: {exc}") from exc
            while want in pending:
                yield pending.pop(want)
                want += 1


def read_session_index(path: str | Path, *, topic: str | None = None) -> SessionIndex:
    """Scan a session once: camera topic, frame capture times, frame size and events."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "no such session file")
    topics = _topics(path)
    wanted = [topic] if topic else [t for t, _ in CAMERA_TOPICS]
    found = [t for t in wanted if t in topics]
    if not found:
        raise NoCameraTopicError(path, wanted, topics)
    cam = found[0]
    schema = topics[cam]
    if schema not in _IMAGE_SCHEMAS | _COMPRESSED_SCHEMAS:
        raise InputFileError(path, f"{cam} carries {schema!r}, not sensor_msgs/msg/Image or CompressedImage")

    stamps, pubs, logs = [], [], []
    hw: tuple[int, int] | None = None
    for m in _read_ros2(path, [cam]):
        stamps.append(_stamp_ns(m.ros_msg))
        pubs.append(m.publish_time_ns)
        logs.append(m.log_time_ns)
        if hw is None:
            try:
                hw = decode_image(m.ros_msg, schema).shape[:2]
            except ValueError as exc:
                raise InputFileError(path, f"first frame on {cam}: {exc}") from exc
    if hw is None:
        raise NoCameraTopicError(path, [f"{cam} (present but empty)"], topics)
    use_pub = not any(stamps)
    t = np.asarray(pubs if use_pub else stamps, np.int64)
    order = np.argsort(t, kind="stable")
    t, log = t[order], np.asarray(logs, np.int64)[order]
    if np.any(np.diff(t) == 0):
        n = int(np.sum(np.diff(t) == 0))
        raise InputFileError(path, f"{cam} has {n} frames with a repeated capture time")

    events: list[PhaseEvent] = []
    if EVENTS_TOPIC in topics:
        for m in _read_ros2(path, [EVENTS_TOPIC]):
            msg = m.ros_msg
            te = _stamp_ns(msg) or m.publish_time_ns
            events.append(_phase_event(te, str(getattr(msg, "kind", "")), str(getattr(msg, "detail", ""))))
    events.sort(key=lambda e: e.t_ns)
    return SessionIndex(
        path=path,
        topic=cam,
        schema_name=schema,
        t_ns=t,
        log_ns=log,
        use_publish_time=use_pub,
        frame_hw=(int(hw[0]), int(hw[1])),
        events=tuple(events),
    )
