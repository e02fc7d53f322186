"""The live view: a Foxglove WebSocket server fed by the recorder, never slowing it down.

The recorder hands every message it writes to :meth:`LiveServer.offer` (the CDR bytes and the
``ros2msg`` schema of the file, so a viewer sees exactly what is recorded) and every camera frame to
:meth:`LiveServer.offer_image`. Both only enqueue, without waiting: one publishing thread owns the
Foxglove channels, downscales frames to JPEG ``CompressedImage`` (only while someone watches) and
logs to the server, whose per-client outbox drops a slow client's oldest messages. Nothing a
client does (connect, stall, vanish) can block acquisition or the file.

Drops are counted per client: a message that finds the queue full counts against every client
subscribed to its topic at that moment, and :meth:`stats` goes into the session's recorder stats.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.threads import join_started, put_or_drop
from rig.errors import UserError
from rig.live.config import LiveConfig
from rig.record.frames import TF_STATIC_TOPIC

__all__ = ["LiveServer", "LiveServerError"]

COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
#: topics whose last message a client gets when it subscribes (ROS "latched" / transient local):
#: the fixed frames are written once, at the start, before any viewer could have subscribed. The SDK
#: logs to a channel's every subscriber, so viewers already there get the re-sent message again.
LATCHED_TOPICS = frozenset({TF_STATIC_TOPIC})
#: how long a closing server keeps sending what its per-client outboxes hold (foxglove-sdk has no
#: "drained" signal); a client too slow for that loses the tail of its view, never the file's
LINGER_S = 0.5


class LiveServerError(UserError):
    """The live server could not start (port in use, bad host)."""

    def __init__(self, host: str, port: int, reason: str):
        self.host, self.port = host, port
        super().__init__(
            f"live server: cannot listen on {host}:{port} ({reason}); choose another --live port"
        )


@dataclass
class _ClientStats:
    topics: set[str] = field(default_factory=set)
    sent: int = 0
    dropped: Counter[str] = field(default_factory=Counter)


@dataclass(frozen=True)
class _Message:
    topic: str
    schema_name: str
    schema_text: bytes
    data: bytes
    log_time: int


@dataclass(frozen=True)
class _Frame:
    topic: str
    image: np.ndarray
    stamp_ns: int
    frame_id: str
    log_time: int


@dataclass(frozen=True)
class _Relatch:
    topic: str


_STOP = object()


class _Listener:
    """Foxglove server callbacks (called on the server's threads): who watches what."""

    def __init__(self, server: LiveServer):
        self._server = server

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self._server._subscribed(int(client.id), str(channel.topic), True)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self._server._subscribed(int(client.id), str(channel.topic), False)


class LiveServer:
    """A Foxglove WebSocket server serving the session's topics while it records.

    :param config: bind address, live image size and quality, queue and backlog sizes.
    :param name: server name shown by Foxglove.
    :param block_when_full: make :meth:`offer` wait for room instead of dropping; for a replay,
        which has no acquisition to protect (never for a recording).

    Start it before the devices (:meth:`start` raises :class:`LiveServerError` if the port is
    taken, so nothing else has started), hand it to the recorder, and :meth:`close` it after the
    recorder has closed.
    """

    def __init__(
        self, config: LiveConfig | None = None, *, name: str = "surgebench", block_when_full: bool = False
    ):
        self.config = config or LiveConfig()
        self.name = name
        self._block = block_when_full
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=self.config.queue_size)
        self._lock = threading.Lock()
        self._clients: dict[int, _ClientStats] = {}
        self._watched: Counter[str] = Counter()  # topic → number of subscribed clients
        self._channels: dict[str, Any] = {}
        self._encoder: Any = None
        self.published: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self.errors: Counter[str] = Counter()
        self.last_error = ""
        self._server: Any = None
        self._context: Any = None
        self._thread: threading.Thread | None = None
        self._closed = False
        self._port = self.config.port
        self._channel_lock = threading.Lock()
        self._latched: dict[str, _Message] = {}
        self._first_subscriber = threading.Event()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> LiveServer:
        """Bind and start serving; raises :class:`LiveServerError` (nothing started) on failure."""
        import foxglove

        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name=self.name, host=self.config.host, port=self.config.port, context=self._context,
                server_listener=_Listener(self), message_backlog_size=self.config.backlog_messages,
            )  # fmt: skip
        except (RuntimeError, OSError, ValueError) as exc:
            raise LiveServerError(self.config.host, self.config.port, _bind_reason(exc)) from None
        self._port = int(self._server.port)
        self._thread = threading.Thread(target=self._run, name="live:publish", daemon=True)
        self._thread.start()
        return self

    @property
    def port(self) -> int:
        """The bound port (the chosen one when the config said 0)."""
        return self._port

    @property
    def url(self) -> str:
        """What to open in Foxglove (Open connection → Foxglove WebSocket)."""
        host = self.config.host
        shown = f"[{host}]" if ":" in host else host
        return f"ws://{shown}:{self.port}"

    def flush(self, timeout_s: float = 2.0) -> bool:
        """Wait until the queue is published (or ``timeout_s``); True if it emptied."""
        deadline = time.monotonic() + timeout_s
        while self._queue.unfinished_tasks and time.monotonic() < deadline:
            time.sleep(0.005)
        return not self._queue.unfinished_tasks

    def close(self, timeout_s: float = 2.0) -> None:
        """Publish what is queued (up to ``timeout_s``), then stop the server (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None:
            self.flush(timeout_s)
            self._queue.put(_STOP)
            join_started(self._thread, timeout_s)
            if self._first_subscriber.is_set():
                time.sleep(LINGER_S)  # let the server's outboxes reach the clients before it stops
        if self._server is not None:
            self._server.stop()
        for channel in self._channels.values():
            channel.close()

    def __enter__(self) -> LiveServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ inputs (any thread, never wait)
    def offer(self, topic: str, schema_name: str, schema_text: bytes, data: bytes, log_time: int) -> None:
        """Queue one recorded message (its CDR bytes) for the viewers; returns at once."""
        self._enqueue(topic, _Message(topic, schema_name, schema_text, data, log_time))

    def offer_image(
        self, topic: str, image: np.ndarray, *, stamp_ns: int, log_time: int, frame_id: str = "camera", **_: Any
    ) -> None:
        """Queue one camera frame (H, W, 3) uint8 RGB, sent as a downscaled JPEG while watched (its depth, offered
        for the live estimate, is not sent: 600 kB a frame)."""
        if topic in self._channels and not self._is_watched(topic):
            return  # nobody looks: spare the JPEG encoding
        self._enqueue(topic, _Frame(topic, image, stamp_ns, frame_id, log_time))

    def _enqueue(self, topic: str, item: _Message | _Frame | _Relatch) -> None:
        if self._closed:
            return
        if not put_or_drop(self._queue, item, block=self._block):
            with self._lock:
                self.dropped[topic] += 1
                for stats in self._clients.values():
                    if topic in stats.topics:
                        stats.dropped[topic] += 1

    # ------------------------------------------------------------------ stats
    def stats(self) -> dict[str, Any]:
        """Published and dropped counts, overall and per client (for the recorder stats)."""
        with self._lock:
            clients = {
                str(cid): {"sent": c.sent, "dropped": sum(c.dropped.values()), "dropped_by_topic": dict(c.dropped),
                           "topics": len(c.topics)}
                for cid, c in sorted(self._clients.items())
            }  # fmt: skip
            return {
                "url": self.url,
                "clients": clients,
                "published": sum(self.published.values()),
                "dropped": dict(self.dropped),
                "dropped_total": sum(self.dropped.values()),
                "errors": dict(self.errors),
                "last_error": self.last_error,
                "backlog_messages": self.config.backlog_messages,
                "note": "drops inside the Foxglove server's per-client outbox (oldest first, "
                "beyond backlog_messages) are not reported by foxglove-sdk and are not counted here",
            }

    def advertise(self, topic: str, schema_name: str, schema_text: bytes) -> None:
        """Announce a channel before its first message (a replay knows all of them up front)."""
        self._channel(topic, schema_name, schema_text)

    def advertise_image(self, topic: str) -> None:
        """Announce a live JPEG camera channel (see :meth:`offer_image`) before its first frame."""
        self._channel(topic, COMPRESSED_IMAGE, _compressed_schema())

    def wait_for_subscriber(self, timeout_s: float | None = None) -> bool:
        """Block until some client subscribes to some channel (or ``timeout_s``); True if one did."""
        return self._first_subscriber.wait(timeout_s)

    def watching_all(self) -> bool:
        """True when every announced channel has at least one subscriber."""
        with self._lock:
            return all(self._watched[topic] > 0 for topic in self._channels)

    def restart_view(self) -> None:
        """Tell the clients to drop what they have (a replay starting over sends old times again)."""
        if self._server is not None:
            self._server.clear_session()

    def _is_watched(self, topic: str) -> bool:
        """Whether a client subscribes to ``topic``: our count, or the SDK's own view of the channel.

        The SDK can miss an ``on_subscribe`` callback when a client subscribes to a channel created
        while it connects (seen once in the suite: a viewer got no frame at all); ``has_sinks`` is the
        SDK's truth about who receives the channel, so a frame is never withheld from a real subscriber.
        """
        if self._watched[topic] > 0:
            return True
        channel = self._channels.get(topic)
        return channel is not None and bool(channel.has_sinks())

    def _subscribed(self, client_id: int, topic: str, on: bool) -> None:
        with self._lock:
            stats = self._clients.setdefault(client_id, _ClientStats())
            if on and topic not in stats.topics:
                stats.topics.add(topic)
                self._watched[topic] += 1
            elif not on and topic in stats.topics:
                stats.topics.discard(topic)
                self._watched[topic] -= 1
        if on:
            self._first_subscriber.set()
            if topic in LATCHED_TOPICS:
                self._enqueue(topic, _Relatch(topic))

    # ------------------------------------------------------------------ publishing thread
    def _run(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item is _STOP:
                    return
                self._publish(item)
            except Exception as exc:  # noqa: BLE001 - a bad frame must not end the live view
                self.errors[item.topic] += 1
                self.last_error = f"{item.topic}: {exc!r}"
            finally:
                self._queue.task_done()

    def _publish(self, item: _Message | _Frame | _Relatch) -> None:
        if isinstance(item, _Relatch):
            latched = self._latched.get(item.topic)
            if latched is None:
                return
            item = latched
        elif isinstance(item, _Message) and item.topic in LATCHED_TOPICS:
            self._latched[item.topic] = item
        if isinstance(item, _Frame):
            if item.topic in self._channels and not self._is_watched(item.topic):
                return
            data = self._jpeg(item)
            channel = self._channel(item.topic, COMPRESSED_IMAGE, _compressed_schema())
        else:
            data = item.data
            channel = self._channel(item.topic, item.schema_name, item.schema_text)
        channel.log(data, log_time=item.log_time)
        with self._lock:
            self.published[item.topic] += 1
            for stats in self._clients.values():
                if item.topic in stats.topics:
                    stats.sent += 1

    def _channel(self, topic: str, schema_name: str, schema_text: bytes) -> Any:
        channel = self._channels.get(topic)
        if channel is None:
            import foxglove

            with self._channel_lock:
                channel = self._channels.get(topic)
                if channel is None:
                    schema = foxglove.Schema(name=schema_name, encoding="ros2msg", data=schema_text)
                    channel = foxglove.Channel(
                        topic, schema=schema, message_encoding="cdr", context=self._context
                    )
                    self._channels[topic] = channel
        return channel

    def _jpeg(self, frame: _Frame) -> bytes:
        import cv2

        from rig.record import messages as msgs

        image = frame.image
        height, width = image.shape[:2]
        if width > self.config.image_width_px:
            size = (self.config.image_width_px, max(1, round(height * self.config.image_width_px / width)))
            image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, self.config.jpeg_quality])  # fmt: skip
        if not ok:
            raise ValueError("OpenCV could not encode the live frame as JPEG")
        if self._encoder is None:
            self._encoder = _cdr_encoder(COMPRESSED_IMAGE)
        return self._encoder({"header": msgs.header(frame.stamp_ns, frame.frame_id), "format": "jpeg",
                              "data": buf.tobytes()})  # fmt: skip


def _compressed_schema() -> bytes:
    from rig.record import messages as msgs

    return msgs.msgdef(COMPRESSED_IMAGE).encode()


def _cdr_encoder(schema_name: str) -> Any:
    """The CDR encoder mcap-ros2-support builds for ``schema_name`` (the file's, byte for byte)."""
    from mcap_ros2._dynamic import serialize_dynamic

    from rig.record import messages as msgs

    return serialize_dynamic(schema_name, msgs.msgdef(schema_name))[schema_name]


def _bind_reason(exc: BaseException) -> str:
    text = str(exc)
    if "in use" in text.lower():
        return "address already in use"
    return text.removeprefix("FoxgloveError: ") or type(exc).__name__
