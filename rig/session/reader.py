"""Read sessions back: streams as arrays, events and phases, and the alignment API for the estimator.

Capture times are recomputed **offline** from the raw (device, host) pairs on ``/clock/<device>``
(lower-envelope fit per clock segment, piecewise where the rate wanders, see
:mod:`rig.record.clockmodel`), so every result is reproducible from the file alone. Every file is
read through the tolerant path (:mod:`rig.record.tolerant`): a torn or damaged record is skipped,
and :attr:`SessionReader.damaged` names it.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from mcap_ros2.decoder import DecoderFactory

from rig.errors import UserError
from rig.record.clockmodel import ClockFit, map_offline
from rig.record.damage import DamagedRecord, FileScan
from rig.record.tolerant import iter_messages, scan

#: columns extracted from each message type
COLUMNS: dict[str, tuple[str, ...]] = {
    "geometry_msgs/msg/WrenchStamped": ("fx", "fy", "fz", "tx", "ty", "tz"),
    "sensor_msgs/msg/FluidPressure": ("pressure_bar",),
    "surgebench_msgs/msg/ArmState": ("x", "y", "z", "rx", "ry", "rz", "fsm", "moving", "error", "estop"),
}


#: topics whose pixels stay on disk until asked for (colour, compressed images, depth)
IMAGE_TOPIC_ENDINGS = ("/color", "/compressed", "/depth")


def _values(schema: str, m: Any) -> list[float]:
    if schema == "geometry_msgs/msg/WrenchStamped":
        f, t = m.wrench.force, m.wrench.torque
        return [f.x, f.y, f.z, t.x, t.y, t.z]
    if schema == "sensor_msgs/msg/FluidPressure":
        return [m.fluid_pressure / 1e5]
    if schema == "surgebench_msgs/msg/ArmState":
        return [*list(m.pose), m.fsm, float(m.moving), float(m.error), float(m.estop)]
    raise KeyError(schema)


def _stamp_ns(m: Any) -> int:
    return int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec)


@dataclass(frozen=True)
class Stream:
    """One recorded stream as arrays (all times UTC-timeline ns).

    :param t_capture_ns: capture time, re-derived offline from the clock pairs (header stamp if none).
    :param t_log_ns: host receive time.
    :param seq: device sequence numbers.
    :param values: shape (N, len(columns)).
    """

    topic: str
    schema: str
    columns: tuple[str, ...]
    t_capture_ns: np.ndarray
    t_log_ns: np.ndarray
    t_stamp_ns: np.ndarray
    seq: np.ndarray
    values: np.ndarray
    fits: list[ClockFit] = field(default_factory=list)

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.columns.index(name)]


@dataclass(frozen=True)
class Event:
    t_ns: int
    source: str
    kind: str
    detail: str


@dataclass(frozen=True)
class Aligned:
    """Streams resampled at target times, with where each value came from.

    :param t_ns: the target times (e.g. camera capture times).
    :param values: name → (T, k) array, NaN where the nearest samples are more than max_gap apart.
    :param provenance: name → topic, clock fits, max gap, and the bracketing sample indices.
    """

    t_ns: np.ndarray
    values: dict[str, np.ndarray]
    columns: dict[str, tuple[str, ...]]
    provenance: dict[str, dict[str, Any]]


class SessionReader:
    """A recorded session, read once into memory (images excepted: see :meth:`iter_images`).

    :param path: the .mcap file.
    """

    def __init__(self, path: str | Path, *, check_crcs: bool = True):
        self.path = Path(path)
        if not self.path.exists():
            raise UserError(f"{self.path}: no such file")
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self._raw: dict[str, list[tuple[int, int, Any, str]]] = {}
        self._decoders: dict[int, Any] = {}
        self._scan = self._load(check_crcs)
        #: what the tolerant reader skipped: torn or damaged records, with spans and topics
        self.damaged: tuple[DamagedRecord, ...] = self._scan.damaged
        #: False when the file was never closed (no intact footer)
        self.closed = self._scan.closed
        #: True when the file was never closed or some of its messages could not be read
        self.partial = not self._scan.closed or self._scan.loses_messages

    # ------------------------------------------------------------------ loading
    def _decode(self, schema: Any, channel: Any, message: Any) -> Any:
        """The decoded ROS 2 message, or None when there is no decoder or the bytes do not decode."""
        decoder = self._decoders.get(channel.id)
        if decoder is None:
            decoder = self._decoders[channel.id] = DecoderFactory().decoder_for(channel.message_encoding, schema)
        if decoder is None:
            return None
        try:
            return decoder(message.data)
        except Exception:  # noqa: BLE001 - a CRC-checked chunk whose message still does not decode
            return None

    def _messages(self, topics: list[str] | None = None) -> Iterator[tuple[Any, Any, Any, Any]]:
        """(schema, channel, message, decoded) of the intact messages on ``topics``, in file order."""
        for schema, channel, message in iter_messages(self.path, self._scan, topics=topics):
            if channel is None:
                continue
            decoded = self._decode(schema, channel, message)
            if decoded is not None:
                yield schema, channel, message, decoded

    def _load(self, check_crcs: bool) -> FileScan:
        kept: list[tuple[Any, bool]] = []

        def keep(message: Any, channel: Any) -> None:  # images: times only, their pixels stay on disk
            image = channel is not None and channel.topic.endswith(IMAGE_TOPIC_ENDINGS)
            kept.append((replace(message, data=b"") if image else message, image))

        found = scan(self.path, check_crcs=check_crcs, on_message=keep)
        if not found.channels and not found.metadata:
            why = found.damaged[0].describe() if found.damaged else "no records after the magic"
            raise UserError(f"{self.path}: not a readable MCAP file (nothing intact: {why})")
        for message, image in kept:
            channel = found.channels.get(message.channel_id)
            if channel is None:
                continue
            schema = found.schema_of(message.channel_id)
            name = schema.name if schema is not None else ""
            rows = self._raw.setdefault(channel.topic, [])
            if image or channel.topic.endswith(IMAGE_TOPIC_ENDINGS):
                rows.append((message.log_time, message.sequence, None, name))
                continue
            decoded = self._decode(schema, channel, message)
            if decoded is not None:
                rows.append((message.log_time, message.sequence, decoded, name))
        self.metadata = {m.name: dict(m.metadata) for m in found.metadata}
        self.attachments = {a.name: a.data for a in found.attachments}
        return found

    # ------------------------------------------------------------------ queries
    @property
    def topics(self) -> list[str]:
        return sorted(self._raw)

    def events(self) -> list[Event]:
        return [Event(_stamp_ns(d), d.source, d.kind, d.detail) for _, _, d, _ in self._raw.get("/session/events", [])]

    def phases(self) -> list[tuple[int, str]]:
        """(start time ns, phase name) in order."""
        return sorted((e.t_ns, e.detail) for e in self.events() if e.kind == "phase")

    def latency_ns(self, device: str) -> int:
        return int(self.metadata.get("clock_latency_ns", {}).get(device, 0))

    def clock_pairs(self, device: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t_device_ns, t_host_ns, seq, log_time) of every raw pair recorded for ``device``."""
        rows = self._raw.get(f"/clock/{device}", [])
        dev = np.array([d.t_device_ns for _, _, d, _ in rows], dtype=np.int64)
        host = np.array([d.t_host_ns for _, _, d, _ in rows], dtype=np.int64)
        seq = np.array([d.seq for _, _, d, _ in rows], dtype=np.int64)
        log = np.array([t for t, _, _, _ in rows], dtype=np.int64)
        return dev, host, seq, log

    def capture_map(self, device: str) -> tuple[dict[tuple[int, int], int], list[ClockFit]]:
        """(log_time, seq) → offline capture time (UTC timeline ns), and the fits used."""
        dev, host, seq, log = self.clock_pairs(device)
        if dev.size == 0:
            return {}, []
        mapped, fits, _ = map_offline(dev, host, latency_ns=self.latency_ns(device))
        shift = log - host  # host monotonic → UTC timeline (the anchor)
        return {(int(lt), int(s)): int(c + sh) for lt, s, c, sh in zip(log, seq, mapped, shift, strict=True)}, fits

    def stream(self, topic: str) -> Stream:
        """A numeric stream (wrench, pressure, arm state) as arrays."""
        rows = self._raw.get(topic)
        if not rows:
            raise UserError(f"{self.path}: no messages on {topic} (topics: {', '.join(self.topics)})")
        schema = rows[0][3]
        if schema not in COLUMNS:
            raise UserError(f"{topic}: {schema} is not a numeric stream")
        device = topic.strip("/").split("/")[0]
        cmap, fits = self.capture_map(device)
        log = np.array([r[0] for r in rows], dtype=np.int64)
        seq = np.array([r[1] for r in rows], dtype=np.int64)
        stamp = np.array([_stamp_ns(r[2]) for r in rows], dtype=np.int64)
        cap = np.array([cmap.get((int(lt), int(s)), st) for lt, s, st in zip(log, seq, stamp, strict=True)],
                       dtype=np.int64)
        values = np.array([_values(schema, r[2]) for r in rows], dtype=np.float64)
        order = np.argsort(cap, kind="stable")
        return Stream(topic, schema, COLUMNS[schema], cap[order], log[order], stamp[order], seq[order],
                      values[order], fits)

    def frame_times(self, topic: str = "/camera/color") -> tuple[np.ndarray, np.ndarray]:
        """(capture times ns, sequence numbers) of the camera frames, offline clock model applied."""
        rows = self._raw.get(topic)
        if not rows:
            raise UserError(f"{self.path}: no camera topic {topic} (topics: {', '.join(self.topics)})")
        device = topic.strip("/").split("/")[0]
        cmap, _ = self.capture_map(device)
        log = np.array([r[0] for r in rows], dtype=np.int64)
        seq = np.array([r[1] for r in rows], dtype=np.int64)
        cap = np.array([cmap.get((int(lt), int(s)), -1) for lt, s in zip(log, seq, strict=True)], dtype=np.int64)
        if np.any(cap < 0):  # no clock pairs: fall back to the header stamps
            stamps = {(m.log_time, m.sequence): _stamp_ns(d) for _, _, m, d in self._messages([topic])}
            cap = np.array([stamps[(int(lt), int(s))] for lt, s in zip(log, seq, strict=True)], dtype=np.int64)
        return cap, seq

    def iter_images(self, topic: str = "/camera/color") -> Iterator[tuple[int, int, np.ndarray]]:
        """(log_time, seq, RGB image) for each frame, decoded one at a time."""
        import cv2

        for _, _, message, d in self._messages([topic]):
            if hasattr(d, "encoding"):
                img = np.frombuffer(bytes(d.data), np.uint8).reshape(d.height, d.width, -1)
                if d.encoding == "bgr8":
                    img = img[..., ::-1]
            else:
                img = cv2.imdecode(np.frombuffer(bytes(d.data), np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
            yield message.log_time, message.sequence, img

    def iter_depth(self, topic: str = "/camera/depth", *, every: int = 1) -> Iterator[tuple[int, int, np.ndarray]]:
        """(log_time, seq, (H, W) uint16 depth in mm, 0 = no return) for each depth frame, decoded one at a time.

        ``topic`` may be the raw 16UC1 ``/camera/depth`` or the PNG ``/camera/depth/compressed``; ``every``: only
        every n-th frame (0, n, 2n, ...), the others not decoded.
        """
        from rig.record.depth_codec import decode_depth

        if topic not in self._raw:
            raise UserError(f"{self.path}: no depth topic {topic} (topics: {', '.join(self.topics)})")
        for i, (schema, _, message, d) in enumerate(self._messages([topic])):
            if i % every == 0:
                yield message.log_time, message.sequence, decode_depth(schema.name, d)

    def depth_topic(self, camera: str = "camera") -> str | None:
        """The camera's depth topic (raw or PNG) when the session has one, else None."""
        for topic in (f"/{camera}/depth", f"/{camera}/depth/compressed"):
            if topic in self._raw:
                return topic
        return None

    def match_frames(self, t_ns: np.ndarray, topic: str, *, max_gap_s: float = 0.02) -> np.ndarray:
        """For each time in ``t_ns`` the index of the nearest frame on ``topic`` (e.g. the depth frame of
        each colour frame), by offline capture time; -1 where none lies within ``max_gap_s``."""
        cap, _ = self.frame_times(topic)
        t = np.asarray(t_ns, np.int64)
        if cap.size == 0:
            return np.full(t.shape, -1, np.int64)
        right = np.clip(np.searchsorted(cap, t), 0, cap.size - 1)
        left = np.clip(right - 1, 0, cap.size - 1)
        best = np.where(np.abs(cap[left] - t) <= np.abs(cap[right] - t), left, right)
        return np.where(np.abs(cap[best] - t) <= max_gap_s * 1e9, best, -1).astype(np.int64)

    def align(self, t_ns: np.ndarray, streams: dict[str, str], *, max_gap_s: float = 0.05) -> Aligned:
        """Linearly interpolate each named stream (name → topic) at ``t_ns``; NaN across gaps > max_gap_s."""
        t = np.asarray(t_ns, dtype=np.int64)
        values: dict[str, np.ndarray] = {}
        columns: dict[str, tuple[str, ...]] = {}
        provenance: dict[str, dict[str, Any]] = {}
        gap_ns = max_gap_s * 1e9
        for name, topic in streams.items():
            s = self.stream(topic)
            x = s.t_capture_ns
            right = np.clip(np.searchsorted(x, t, side="left"), 1, max(1, x.size - 1))
            left = right - 1
            if x.size < 2:
                raise UserError(f"{topic}: fewer than two samples, cannot interpolate")
            span = (x[right] - x[left]).astype(np.float64)
            w = np.clip((t - x[left]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
            out = s.values[left] * (1 - w)[:, None] + s.values[right] * w[:, None]
            bad = (span > gap_ns) | (t < x[0] - gap_ns / 2) | (t > x[-1] + gap_ns / 2)
            out[bad] = np.nan
            values[name] = out
            columns[name] = s.columns
            provenance[name] = {
                "topic": topic, "method": "linear", "max_gap_s": max_gap_s,
                "fits": [f.__dict__ for f in s.fits], "left_index": left, "right_index": right,
                "n_gaps": int(bad.sum()), "clock": "offline lower-envelope fit of /clock pairs (piecewise where the rate wanders)",
            }
        return Aligned(t, values, columns, provenance)


def load_json(record: dict[str, str], key: str, default: Any = None) -> Any:
    """A JSON value stored in a metadata record."""
    try:
        return json.loads(record[key])
    except (KeyError, ValueError):
        return default
