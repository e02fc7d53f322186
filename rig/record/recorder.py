"""Session recorder: one MCAP file per session, one topic per stream, ROS 2 (CDR) encoding.

Devices acquire on their own threads and call :meth:`Recorder.write_sample` (via
:meth:`Recorder.attach`), which only enqueues. One writer thread owns the file, encodes, and flushes
a chunk at least every ``flush_interval_s`` so a killed process loses at most about that much.
A full queue drops (counted, never silent) unless ``block_when_full`` — used by the free-running
simulation, which can simply wait.

Times: ``log_time`` is the host receive time, ``publish_time`` and header stamps the capture time
mapped to host time; both on the UTC timeline through one monotonic↔UTC anchor in the metadata.
"""

from __future__ import annotations

import json
import os
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType

from drivers.base import (
    ArmStateSample,
    CommandRecord,
    Device,
    DeviceEvent,
    ImageSample,
    PressureSample,
    Sample,
    WrenchSample,
)
from drivers.threads import join_started, put_or_drop
from rig.errors import RecorderError
from rig.record import messages as msgs
from rig.record.clockonline import OnlineClock
from rig.record.depth_codec import depth_messages, depth_metadata, depth_mm_or_none
from rig.record.live_tee import LiveSink, Ros2TeeWriter
from rig.record.messages import TOPIC_TYPES
from rig.record.recover import marker_path

EVENTS_TOPIC = "/session/events"

#: maps (device name, sample) to the host-time capture estimate in ns; the clock models plug in here
CaptureTimeFn = Callable[[str, Sample], int]


@dataclass(frozen=True, kw_only=True)
class TimeAnchor:
    """One pairing of the host monotonic clock with UTC, taken at session start."""

    monotonic_ns: int
    utc_ns: int

    @classmethod
    def now(cls, monotonic_ns: int | None = None) -> TimeAnchor:
        return cls(monotonic_ns=time.monotonic_ns() if monotonic_ns is None else monotonic_ns,
                   utc_ns=time.time_ns())

    def to_utc(self, t_host_ns: int) -> int:
        return int(t_host_ns) - self.monotonic_ns + self.utc_ns


@dataclass
class _Item:
    topic: str
    schema: str
    message: Any  # a dict, or a zero-arg callable building it on the writer thread
    log_time: int
    publish_time: int
    sequence: int
    nbytes: int = 0


_STOP = object()


class Recorder:
    """Write a session to ``path`` as MCAP.

    :param path: output file; refused if it exists unless ``overwrite``.
    :param metadata: name → {key: value} records written at the start (config, versions, protocol).
    :param anchor: monotonic↔UTC anchor; taken now if not given.
    :param flush_interval_s: upper bound on the time between chunk flushes.
    :param queue_size: messages buffered between acquisition threads and the writer.
    :param block_when_full: wait instead of dropping when the queue is full (simulation).
    :param capture_time: device name, sample → capture time in host ns; default: each device's
        online clock model (:class:`~rig.record.clockonline.OnlineClock`), whose raw pairs and fit go to
        ``/clock/<device>`` so a reader can refit offline.
    :param clock_latency_ns: known constant transport latency per device, subtracted from mapped times.
    :param image_encoder: turns an ImageSample into (topic suffix, message dict); default raw rgb8. A frame
        with aligned depth (``meta["depth"]``) also gets ``depth`` (16UC1 mm; PNG if the encoder's
        ``storage.depth_format`` says so) and ``depth/info`` (:mod:`rig.record.depth_codec`).
    :param compression: chunk compression, ``zstd`` (default), ``lz4`` or ``none``; raw 1080p30 video
        of real (noisy) scenes needs ``lz4`` or ``none`` on a 2-core machine (bench/bench_camera_storage.py).
    :param max_queue_bytes: bound on image bytes waiting for the writer; beyond it frames are dropped
        (counted) instead of exhausting memory.
    :param live: a live view (:mod:`rig.live`), handed CDR bytes and frames without waiting; stats in ``live``.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        metadata: dict[str, dict[str, str]] | None = None,
        anchor: TimeAnchor | None = None,
        flush_interval_s: float = 1.0,
        chunk_size: int = 4 * 1024 * 1024,
        queue_size: int = 4096,
        block_when_full: bool = False,
        capture_time: CaptureTimeFn | None = None,
        image_encoder: Callable[[ImageSample, int], tuple[str, dict[str, Any]]] | None = None,
        clock_latency_ns: dict[str, int] | None = None,
        overwrite: bool = True,
        opener: Callable[[Path], Any] | None = None,
        compression: str = "zstd",
        max_queue_bytes: int = 512 * 1024 * 1024,
        live: LiveSink | None = None,
    ):
        self.path = Path(path)
        self.anchor = anchor or TimeAnchor.now()
        self.flush_interval_s = flush_interval_s
        self._chunk_size = chunk_size
        compressions = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in compressions:
            raise RecorderError(f"compression must be one of {', '.join(compressions)}, got {compression!r}")
        self._compression = compressions[compression]
        self._max_queue_bytes = max_queue_bytes
        self._queued_bytes = 0
        self._bytes_lock = threading.Lock()
        self._initial_metadata = dict(metadata or {})
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=queue_size)
        self._block = block_when_full
        self._capture_time = capture_time
        self._clock_latency = dict(clock_latency_ns or {})
        self.clocks: dict[str, OnlineClock] = {}
        self._image_encoder = image_encoder
        self._overwrite = overwrite
        self._opener = opener or (lambda p: open(p, "wb"))  # noqa: SIM115 - owned by the writer thread
        self.counts: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self.encode_errors: Counter[str] = Counter()
        self.last_encode_error = ""
        self.error: BaseException | None = None
        self._schemas: dict[str, Any] = {}
        self._live = live
        self._attachments: list[tuple[str, bytes, str]] = []
        self._late_metadata: dict[str, dict[str, str]] = {}
        self._thread: threading.Thread | None = None
        self._writer: Ros2TeeWriter | None = None
        self._file = None
        self._closed = False
        self._first_log: int | None = None
        self._last_log: int | None = None

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> Recorder:
        """Create the file and start the writer thread."""
        if self.path.exists() and not self._overwrite:
            raise RecorderError(f"{self.path}: exists (pass overwrite=True or choose another path)")
        if not self.path.parent.exists():
            raise RecorderError(f"{self.path.parent}: output directory does not exist")
        try:
            self._file = self._opener(self.path)
            marker_path(self.path).write_text(json.dumps({"pid": os.getpid(), "started_utc_ns": self.anchor.utc_ns}))
        except OSError as exc:
            raise RecorderError(f"{self.path}: cannot create ({exc.strerror or exc})") from None
        self._writer = Ros2TeeWriter(self._file, chunk_size=self._chunk_size, compression=self._compression)
        anchor = {"monotonic_ns": str(self.anchor.monotonic_ns), "utc_ns": str(self.anchor.utc_ns),
                  "flush_interval_s": str(self.flush_interval_s)}
        self._writer._writer.add_metadata("time_anchor", anchor)
        self._writer._writer.add_metadata("clock_latency_ns", {k: str(v) for k, v in self._clock_latency.items()})
        for name, record in self._initial_metadata.items():
            self._writer._writer.add_metadata(name, _stringify(record))
        self._file.flush()
        self._thread = threading.Thread(target=self._run, name=f"recorder:{self.path.name}", daemon=True)
        self._thread.start()
        if hasattr(self._live, "attach_recorder"):  # a live estimate writes its forces back through us
            self._live.attach_recorder(self)
        return self

    def __enter__(self) -> Recorder:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Drain the queue, write counters and attachments, and finish the file (idempotent)."""
        if self._closed or self._thread is None:
            return
        if self._live is not None:
            self._live.flush()  # what the live view still computes (forces) is queued before the end
        self._closed = True
        self._queue.put(_STOP)
        join_started(self._thread)
        writer = self._writer
        if writer is None:
            return
        try:
            if self.error is None:
                stats = {
                    "messages": json.dumps(dict(self.counts), sort_keys=True),
                    "dropped": json.dumps(dict(self.dropped), sort_keys=True),
                    "dropped_total": str(sum(self.dropped.values())),
                    "encode_errors": json.dumps(dict(self.encode_errors), sort_keys=True),
                    "last_encode_error": self.last_encode_error,
                }
                if self._live is not None:
                    stats["live"] = json.dumps(self._live.stats(), sort_keys=True)
                writer._writer.add_metadata("recorder_stats", stats)
                writer._writer.add_metadata("clock_models", {
                    name: json.dumps({"latency_ns": c.latency_ns, "resets": c.resets,
                                      "offset_ns": c.fit.offset_ns if c.fit else None,
                                      "drift": c.fit.drift if c.fit else None})
                    for name, c in self.clocks.items()})
                for name, record in self._late_metadata.items():
                    writer._writer.add_metadata(name, _stringify(record))
                for name, data, media_type in self._attachments:
                    t = time.time_ns()
                    writer._writer.add_attachment(t, t, name, media_type, data)
                writer.finish()
        except OSError as exc:
            self.error = self.error or exc
        finally:
            try:
                self._file.close()
            except OSError as exc:
                self.error = self.error or exc
        if self.error is None:
            marker_path(self.path).unlink(missing_ok=True)
        if self.error is not None:
            raise RecorderError(
                f"{self.path}: write failed ({_why(self.error)}); data up to the last flush is readable, "
                f"run `rig recover {self.path}`"
            ) from None

    @property
    def failed(self) -> bool:
        """True once a write error (disk full, I/O error) has stopped the writer."""
        return self.error is not None

    # ------------------------------------------------------------------ inputs
    def attach(self, device: Device) -> None:
        """Record every sample ``device`` produces on the topics named after ``device.name``."""
        name = device.name
        device.subscribe(lambda sample: self.write_sample(name, sample))

    def write_sample(self, device: str, sample: Sample) -> None:
        """Route one driver sample to its topic(s); thread-safe, returns without waiting for I/O."""
        seq = int(sample.seq)
        t_log = self.anchor.to_utc(sample.t_host_ns)
        if isinstance(sample, CommandRecord | DeviceEvent) or (isinstance(sample, PressureSample)
                                                                and sample.kind == "setpoint"):  # fmt: skip
            t_cap = t_log  # host-side records: written, sent or noticed at host time
        elif self._capture_time is not None:
            t_cap = self.anchor.to_utc(self._capture_time(device, sample))
        else:
            t_cap = self.anchor.to_utc(self._map_clock(device, sample, seq))
        base = f"/{device}"
        if isinstance(sample, WrenchSample):
            self._put(f"{base}/wrench", "wrench", msgs.wrench_msg(sample, t_cap), t_log, t_cap, seq)
        elif isinstance(sample, ImageSample):
            self._put_image(base, sample, t_log, t_cap, seq)
        elif isinstance(sample, ArmStateSample):
            self._put(f"{base}/state", "state", msgs.arm_state_msg(sample, t_cap), t_log, t_cap, seq)
            self._put(f"{base}/joints", "joints", msgs.joint_state_msg(sample, t_cap), t_log, t_cap, seq)
            self._put(f"{base}/pose", "pose", msgs.pose_msg(sample, t_cap), t_log, t_cap, seq)
            self._put("/tf", "tf", msgs.flange_tf_msg(sample, t_cap), t_log, t_cap, seq)
        elif isinstance(sample, PressureSample):
            suffix = "setpoint" if sample.kind == "setpoint" else "pressure"
            self._put(f"{base}/{suffix}", suffix, msgs.pressure_msg(sample, t_cap), t_log, t_cap, seq)
        elif isinstance(sample, CommandRecord):
            self._put(f"{base}/command", "command", msgs.command_msg(sample, device, t_cap), t_log, t_cap, seq)
        elif isinstance(sample, DeviceEvent):
            msg = msgs.event_from_sample(sample, device, t_cap)
            self._put(EVENTS_TOPIC, "events", msg, t_log, t_cap, seq)
        else:
            raise TypeError(f"recorder cannot store {type(sample).__name__} from {device}")

    def _map_clock(self, device: str, sample: Sample, seq: int) -> int:
        """Capture time in host ns from the device's online clock model; records the raw pair."""
        clock = self.clocks.get(device)
        if clock is None:
            clock = self.clocks[device] = OnlineClock(device, latency_ns=self._clock_latency.get(device, 0))
        t_cap, reset = clock.update(int(sample.t_device_ns), int(sample.t_host_ns))
        fit = clock.fit
        assert fit is not None
        t_log = self.anchor.to_utc(sample.t_host_ns)
        pair = {
            "header": msgs.header(self.anchor.to_utc(t_cap), device),
            "device": device,
            "t_device_ns": int(sample.t_device_ns),
            "t_host_ns": int(sample.t_host_ns),
            "seq": seq,
            "offset_ns": float(fit.offset_ns),
            "drift": float(fit.drift),
            "residual_ns": float(sample.t_host_ns - fit.to_host(int(sample.t_device_ns))),
        }
        self._put(f"/clock/{device}", "clock", pair, t_log, self.anchor.to_utc(t_cap), seq)
        if reset:
            self._put(EVENTS_TOPIC, "events",
                      msgs.event_msg(device, "clock_reset", f"segment {clock.segment}: device time jumped",
                                     t_log), t_log, t_log, seq)
        return t_cap

    def _put_image(self, base: str, sample: ImageSample, t_log: int, t_cap: int, seq: int) -> None:
        image = sample.image
        height, width = image.shape[:2]
        k = sample.meta.get("K")
        if k is not None:
            info = msgs.camera_info_msg(width, height, k, t_cap, distortion=sample.meta.get("D"))
            self._put(f"{base}/info", "info", info, t_log, t_cap, seq)
        if self._live is not None:  # the live view gets its own (downscaled JPEG) copy; the live estimate the depth too
            fx = None if k is None else float(np.asarray(k, np.float64).reshape(-1)[0])
            self._live.offer_image(f"{base}/color/compressed", image, stamp_ns=t_cap, log_time=t_log,
                                   depth=depth_mm_or_none(sample), fx_px=fx)  # fmt: skip
        if self._image_encoder is not None:
            encoder = self._image_encoder

            def build() -> dict[str, Any]:
                return encoder(sample, t_cap)[1]

            suffix = getattr(encoder, "topic_suffix", "color")
            self._put(f"{base}/{suffix}", suffix, build, t_log, t_cap, seq, nbytes=image.nbytes)
        else:
            self._put(f"{base}/color", "color", lambda: msgs.image_msg(image, t_cap), t_log, t_cap, seq,
                      nbytes=image.nbytes)
        depth_format = getattr(getattr(self._image_encoder, "storage", None), "depth_format", "raw")
        try:
            depth = depth_messages(sample, t_cap, depth_format)
        except ValueError as exc:  # a malformed depth frame is counted; its colour frame is kept
            self.dropped[f"{base}/depth"] += 1
            self.encode_errors[f"{base}/depth"] += 1
            self.last_encode_error = f"{base}/depth: {exc}"
            depth = []
        for suffix, build, nbytes in depth:  # aligned depth, if any
            self._put(f"{base}/{suffix}", suffix, build, t_log, t_cap, seq, nbytes=nbytes)
            if nbytes and f"{base}/{suffix}" not in self._late_metadata.get("depth", {}):
                self._late_metadata.setdefault("depth", {})[f"{base}/{suffix}"] = depth_metadata(sample, f"{base}/{suffix}")

    def event(self, kind: str, detail: str = "", *, source: str = "session", t_host_ns: int | None = None) -> None:
        """Record a session event (phase boundary, fault, operator note) at host time ``t_host_ns``."""
        t_host = time.monotonic_ns() if t_host_ns is None else t_host_ns
        t = self.anchor.to_utc(t_host)
        self._put(EVENTS_TOPIC, "events", msgs.event_msg(source, kind, detail, t), t, t, 0)

    def write_raw(self, topic: str, suffix: str, message: dict[str, Any], *, t_host_ns: int,
                  t_capture_ns: int | None = None, seq: int = 0) -> None:
        """Record a prepared message dict on ``topic`` with the type of ``suffix`` (see TOPIC_TYPES)."""
        t_log = self.anchor.to_utc(t_host_ns)
        t_cap = self.anchor.to_utc(t_host_ns if t_capture_ns is None else t_capture_ns)
        self._put(topic, suffix, message, t_log, t_cap, seq)

    def add_metadata(self, name: str, record: dict[str, Any]) -> None:
        """Add a metadata record, written when the session closes (e.g. driver counters)."""
        self._late_metadata[name] = dict(record)

    def add_attachment(self, name: str, data: bytes, media_type: str = "application/octet-stream") -> None:
        """Attach a file (e.g. the calibration bundle), written when the session closes."""
        self._attachments.append((name, bytes(data), media_type))

    def _put(self, topic: str, suffix: str, message: Any, t_log: int, t_pub: int, seq: int, *,
             nbytes: int = 0) -> None:
        if self._closed or self.error is not None:
            self.dropped[topic] += 1
            return
        item = _Item(topic, TOPIC_TYPES[suffix], message, t_log, t_pub, seq, nbytes)
        if nbytes:
            with self._bytes_lock:
                over = self._queued_bytes + nbytes > self._max_queue_bytes and self._queued_bytes > 0
                if over and not self._block:
                    self.dropped[topic] += 1
                    return
                self._queued_bytes += nbytes
        if not put_or_drop(self._queue, item, block=self._block):
            self._release(item)
            self.dropped[topic] += 1

    def _release(self, item: _Item) -> None:
        with self._bytes_lock:
            self._queued_bytes -= item.nbytes

    # ------------------------------------------------------------------ writer thread
    def _run(self) -> None:
        writer = self._writer
        assert writer is not None
        last_flush = time.monotonic()
        while True:
            timeout = max(0.01, self.flush_interval_s - (time.monotonic() - last_flush))
            try:
                item = self._queue.get(timeout=timeout)
            except queue.Empty:
                item = None
            if item is _STOP:
                return
            if item is not None:
                self._release(item)
            if item is not None and self.error is None:
                try:
                    self._write(writer, item)
                except OSError as exc:
                    self.error = exc
                except Exception as exc:  # noqa: BLE001 - a bad or dropped message must not kill the session
                    self.dropped[item.topic] += 1
                    if type(exc).__name__ != "ImageDroppedError":  # the encoder pool's counted drop
                        self.encode_errors[item.topic] += 1
                        self.last_encode_error = f"{item.topic}: {exc!r}"
            if self.error is None and time.monotonic() - last_flush >= self.flush_interval_s:
                try:
                    writer._writer.flush()
                except OSError as exc:
                    self.error = exc
                last_flush = time.monotonic()

    def _write(self, writer: Ros2TeeWriter, item: _Item) -> None:
        schema = self._schemas.get(item.schema)
        if schema is None:
            schema = writer.register_msgdef(item.schema, msgs.msgdef(item.schema))
            self._schemas[item.schema] = schema
        message = item.message() if callable(item.message) else item.message
        data = writer.write_message(item.topic, schema, message, log_time=item.log_time,
                                    publish_time=item.publish_time, sequence=item.sequence)
        if self._live is not None and not item.nbytes:  # frames went to the live view as they arrived
            self._live.offer(item.topic, item.schema, schema.data, data, item.log_time)
        self.counts[item.topic] += 1
        self._first_log = item.log_time if self._first_log is None else self._first_log
        self._last_log = item.log_time


def _stringify(record: dict[str, Any]) -> dict[str, str]:
    return {str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True, default=str)
            for k, v in record.items()}


def _why(exc: BaseException) -> str:
    return exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc) or type(exc).__name__
