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

from rig.record.damage import FileScan
from surgemod.errors import DamagedSessionError, InputFileError, NoCameraTopicError

__all__ = [
    "DamagedSpan",
    "PhaseEvent",
    "SessionIndex",
    "read_session_index",
    "read_topics",
    "CAMERA_TOPICS",
    "EVENTS_TOPIC",
    "PHASES",
]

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


def _scan(path: Path) -> FileScan:
    """The tolerant scan of a session (CRC-checked), with a non-MCAP file as an InputFileError."""
    from rig.errors import UserError
    from rig.record.tolerant import scan

    try:
        found = scan(path)
    except UserError as exc:
        raise InputFileError(path, f"not a readable MCAP file ({getattr(exc, 'why', exc)})") from None
    if found.header is None and not found.channels:
        why = found.damaged[0].describe() if found.damaged else "no records after the magic"
        raise InputFileError(path, f"not a readable MCAP file (nothing intact: {why})")
    return found


def _decoded(
    path: Path,
    found: FileScan,
    topic: str,
    *,
    starting_at: int | None = None,
    ending_before: int | None = None,
) -> Iterator[tuple[Any, Any]]:
    """(mcap message, decoded ROS 2 message) of the intact messages on ``topic``, in file order."""
    from mcap_ros2.decoder import DecoderFactory

    from rig.record.tolerant import iter_messages

    decoder = None
    for schema, channel, message in iter_messages(
        path, found, topics=[topic], starting_at=starting_at, ending_before=ending_before
    ):
        if decoder is None:
            decoder = DecoderFactory().decoder_for(channel.message_encoding, schema)
            if decoder is None:
                raise InputFileError(
                    path, f"{topic}: no ROS 2 decoder for encoding {channel.message_encoding!r}"
                )
        yield message, decoder(message.data)


#: log time (host receive) of a frame is at most this after its capture stamp, when matching spans
RECEIVE_MARGIN_NS = 250_000_000


@dataclass(frozen=True, kw_only=True)
class DamagedSpan:
    """A damaged or torn record of a session that held (or may have held) frames or events.

    :param start_ns: log time of its first message (UTC ns), None when the file does not say;
        likewise ``end_ns``. :param topics: its topics, empty when unknown. :param text: one line
        naming it (byte range, span, topics, cause).
    """

    start_ns: int | None
    end_ns: int | None
    topics: tuple[str, ...]
    text: str

    @property
    def frames_only(self) -> bool:
        """It held no events (so phase boundaries are intact) and its topics are known."""
        return bool(self.topics) and EVENTS_TOPIC not in self.topics

    def overlaps(self, t0_ns: int, t1_ns: int) -> bool:
        """Whether frames captured in [t0_ns, t1_ns] could have been in it (unknown span: yes)."""
        if self.start_ns is None or self.end_ns is None:
            return True
        return self.start_ns <= t1_ns + RECEIVE_MARGIN_NS and self.end_ns >= t0_ns


def _damage_check(
    path: Path, found: FileScan, topics: list[str], *, allow_damaged: bool
) -> tuple[DamagedSpan, ...]:
    """Refuse a file whose damaged or torn records held messages on ``topics`` (or on unknown topics).

    Returns that damage when ``allow_damaged`` (the intact part is read).
    """
    hit = [d for d in found.damaged if d.loses_messages and (not d.topics or set(d.topics) & set(topics))]
    if hit and not allow_damaged:
        raise DamagedSessionError(path, [d.describe() for d in hit])
    return tuple(
        DamagedSpan(start_ns=d.start_ns, end_ns=d.end_ns, topics=d.topics, text=d.describe()) for d in hit
    )


def read_topics(
    path: str | Path, topics: list[str], *, allow_damaged: bool = False
) -> Iterator[tuple[str, Any]]:
    """(topic, decoded ROS 2 message) of every intact message on ``topics``, in file order.

    The same tolerant read and the same refusal as :func:`read_session_index`: a damaged or torn
    record that held messages on ``topics`` raises :class:`DamagedSessionError` unless ``allow_damaged``.
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "no such session file")
    found = _scan(path)
    _damage_check(path, found, topics, allow_damaged=allow_damaged)
    for topic in topics:
        if topic in _topics(found):
            for _, msg in _decoded(path, found, topic):
                yield topic, msg


def _topics(found: FileScan) -> dict[str, str]:
    """Topic -> schema name of every channel the file defines."""
    out: dict[str, str] = {}
    for cid, ch in found.channels.items():
        schema = found.schema_of(cid)
        out[ch.topic] = schema.name if schema is not None else ""
    return out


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


def decode_depth(schema_name: str, msg: Any) -> np.ndarray:
    """The (H, W) uint16 depth (mm, 0 = no return) of a 16UC1 ``Image`` or a 16-bit PNG ``CompressedImage``."""
    get = msg.get if isinstance(msg, dict) else lambda k: getattr(msg, k)
    if schema_name in _IMAGE_SCHEMAS:
        h, w, enc, step = int(get("height")), int(get("width")), str(get("encoding")), int(get("step"))
        if enc.upper() not in ("16UC1", "MONO16"):
            raise ValueError(f"depth Image encoding {enc!r} is not supported (16UC1, mono16)")
        rows = np.frombuffer(bytes(get("data")), np.uint8)
        if rows.size < h * step or step < 2 * w:
            raise ValueError(f"depth image data has {rows.size} bytes and step {step}, expected {h}×{2 * w}")
        dtype = ">u2" if int(get("is_bigendian")) else "<u2"
        return np.ascontiguousarray(rows[: h * step].reshape(h, step)[:, : 2 * w]).view(dtype).astype(np.uint16)
    if schema_name in _COMPRESSED_SCHEMAS:
        d = cv2.imdecode(np.frombuffer(bytes(get("data")), np.uint8), cv2.IMREAD_UNCHANGED)
        if d is None or d.dtype != np.uint16 or d.ndim != 2:
            raise ValueError(f"CompressedImage ({get('format')!r}) is not a 16-bit single-channel depth PNG")
        return d
    raise ValueError(f"{schema_name} is not a depth image type (sensor_msgs/msg/Image or CompressedImage)")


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
    :param layout: the tolerant reader's scan of the file: the intact chunks frames are read from.
    :param damaged: each damaged or torn record that held frames or events (read with
        ``allow_damaged``; empty for an intact file).
    """

    path: Path
    topic: str
    schema_name: str
    t_ns: np.ndarray
    log_ns: np.ndarray
    use_publish_time: bool
    frame_hw: tuple[int, int]
    events: tuple[PhaseEvent, ...]
    layout: FileScan
    damaged: tuple[DamagedSpan, ...] = ()
    depth_topic: str | None = None
    depth_schema: str = ""
    fx_px: float | None = None

    def iter_depth(self, start: int, stop: int) -> Iterator[np.ndarray]:
        """The depth of frames start..stop-1, (H, W) float32 m (0 where none), matched by capture stamp.

        Streamed: the depth messages are read in file order beside the frames' stamps, one at a time. A
        colour frame whose depth frame is missing (or out of order) gets an all-zero (no depth) frame, so
        a dropped depth frame costs that frame's w, not the clip.
        """
        if stop <= start or self.depth_topic is None:
            return
        lo, hi = int(self.log_ns[start:stop].min()), int(self.log_ns[start:stop].max()) + 1
        empty = np.zeros(self.frame_hw, np.float32)
        i = start
        for _, msg in _decoded(self.path, self.layout, self.depth_topic, starting_at=lo, ending_before=hi):
            stamp = _stamp_ns(msg)
            while i < stop and int(self.t_ns[i]) < stamp:  # frames with no depth frame of their own
                yield empty
                i += 1
            if i == stop:
                return
            if int(self.t_ns[i]) != stamp:
                continue  # a depth frame of no colour frame here
            try:
                mm = decode_depth(self.depth_schema, msg)
            except ValueError as exc:
                raise InputFileError(self.path, f"depth of frame {i} on {self.depth_topic}: {exc}") from exc
            if mm.shape != self.frame_hw:
                raise InputFileError(self.path, f"{self.depth_topic} is {mm.shape}, the frames {self.frame_hw}: "
                                                "depth must be aligned to colour")  # fmt: skip
            yield mm.astype(np.float32) * np.float32(0.001)
            i += 1
        for _ in range(i, stop):
            yield empty

    def iter_frames(self, start: int, stop: int) -> Iterator[np.ndarray]:
        """Decode frames start..stop-1 (in capture-time order) as (H, W, 3) uint8 RGB."""
        if stop <= start:
            return
        lo, hi = int(self.log_ns[start:stop].min()), int(self.log_ns[start:stop].max()) + 1
        pending: dict[int, np.ndarray] = {}
        want = start
        for message, msg in _decoded(self.path, self.layout, self.topic, starting_at=lo, ending_before=hi):
            t = message.publish_time if self.use_publish_time else _stamp_ns(msg)
            i = int(np.searchsorted(self.t_ns, t))
            if not (start <= i < stop) or i >= len(self.t_ns) or self.t_ns[i] != t:
                continue
            try:
                pending[i] = decode_image(msg, self.schema_name)
            except ValueError as exc:
                raise InputFileError(self.path, f"frame {i} on {self.topic}: {exc}") from exc
            while want in pending:
                yield pending.pop(want)
                want += 1


def read_session_index(
    path: str | Path, *, topic: str | None = None, allow_damaged: bool = False
) -> SessionIndex:
    """Scan a session once: camera topic, frame capture times, frame size and events.

    Reads through the bench's tolerant reader (:mod:`rig.record.tolerant`): a session whose damaged
    or torn records held frames or events raises :class:`DamagedSessionError` naming them, unless
    ``allow_damaged``, which reads the intact part.
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "no such session file")
    found = _scan(path)
    topics = _topics(found)
    wanted = [topic] if topic else [t for t, _ in CAMERA_TOPICS]
    found_topics = [t for t in wanted if t in topics]
    if not found_topics:
        raise NoCameraTopicError(path, wanted, topics)
    cam = found_topics[0]
    schema = topics[cam]
    if schema not in _IMAGE_SCHEMAS | _COMPRESSED_SCHEMAS:
        raise InputFileError(path, f"{cam} carries {schema!r}, not sensor_msgs/msg/Image or CompressedImage")
    damaged = _damage_check(path, found, [cam, EVENTS_TOPIC], allow_damaged=allow_damaged)

    stamps, pubs, logs = [], [], []
    hw: tuple[int, int] | None = None
    for message, msg in _decoded(path, found, cam):
        stamps.append(_stamp_ns(msg))
        pubs.append(message.publish_time)
        logs.append(message.log_time)
        if hw is None:
            try:
                hw = decode_image(msg, schema).shape[:2]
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
        for message, msg in _decoded(path, found, EVENTS_TOPIC):
            te = _stamp_ns(msg) or message.publish_time
            events.append(_phase_event(te, str(getattr(msg, "kind", "")), str(getattr(msg, "detail", ""))))
    events.sort(key=lambda e: e.t_ns)
    device = cam.strip("/").split("/")[0]
    depth = next((t for t in (f"/{device}/depth", f"/{device}/depth/compressed") if t in topics), None)
    fx = None
    for info in (f"/{device}/depth/info", f"/{device}/info"):  # the first CameraInfo's K[0]
        if info in topics and fx is None:
            fx = next((float(msg.k[0]) for _, msg in _decoded(path, found, info) if float(msg.k[0]) > 0), None)
    return SessionIndex(
        fx_px=fx,
        depth_topic=depth,
        depth_schema=topics.get(depth, "") if depth else "",
        path=path,
        topic=cam,
        schema_name=schema,
        t_ns=t,
        log_ns=log,
        use_publish_time=use_pub,
        frame_hw=(int(hw[0]), int(hw[1])),
        events=tuple(events),
        layout=found,
        damaged=damaged,
    )
