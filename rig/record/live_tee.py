"""The recorder's hook for a live view: what it hands over, and a ROS 2 writer that keeps the bytes.

A live view (:class:`rig.live.LiveServer`) serves exactly what the file holds, so the recorder gives
it each message's CDR bytes as written, encoded once: :class:`Ros2TeeWriter` is mcap-ros2-support's
writer with ``write_message`` returning the bytes it wrote.
"""

from __future__ import annotations

import time
from typing import Any, Protocol

from mcap.well_known import SchemaEncoding
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.writer import McapROS2WriteError
from mcap_ros2.writer import Writer as Ros2Writer

from rig.record.chunk_index import pack_chunk_indexes

__all__ = ["LiveSink", "Ros2TeeWriter"]


class LiveSink(Protocol):
    """What the recorder hands a live view; every call returns at once (a viewer never delays the file)."""

    def offer(self, topic: str, schema_name: str, schema_text: bytes, data: bytes, log_time: int) -> None:
        """One written message: its topic, ``ros2msg`` schema, CDR bytes and log time (UTC ns)."""

    def offer_image(self, topic: str, image: Any, *, stamp_ns: int, log_time: int) -> None:
        """One camera frame (H, W, 3) uint8 RGB as it arrives, for the view's own (JPEG) channel."""

    def flush(self, timeout_s: float = 2.0) -> bool:
        """Finish what is queued (a little wait); called once, as the session closes, before its last write.

        A sink that also has ``attach_recorder(rec)`` is given the recorder when it opens, to write
        what it computes (the live force estimate) back into the session.
        """

    def stats(self) -> dict[str, Any]:
        """Counts for the session's ``recorder_stats`` (published, dropped, per client)."""


class Ros2TeeWriter(Ros2Writer):
    """mcap-ros2-support's :class:`~mcap_ros2.writer.Writer`, whose ``write_message`` returns the CDR bytes, and
    whose chunk indexes are kept packed until the summary (:mod:`rig.record.chunk_index`)."""

    def __init__(self, output: Any, **kwargs: Any) -> None:
        super().__init__(output, **kwargs)
        pack_chunk_indexes(self._writer)

    def write_message(  # type: ignore[override]
        self, topic: str, schema: Any, message: Any, log_time: int | None = None,
        publish_time: int | None = None, sequence: int = 0,
    ) -> bytes:  # fmt: skip
        """Encode ``message`` with ``schema`` (a registered ros2msg schema), write it, return its bytes."""
        encoder = self._encoders.get(schema.id)
        if encoder is None:
            if schema.encoding != SchemaEncoding.ROS2:
                raise McapROS2WriteError(f"can't parse schema with encoding {schema.encoding!r}")
            encoders = serialize_dynamic(schema.name, schema.data.decode())
            if schema.name not in encoders:
                raise McapROS2WriteError(f"schema parsing failed for {schema.name!r}")
            encoder = self._encoders[schema.id] = encoders[schema.name]
        channel_id = self._channel_ids.get(topic)
        if channel_id is None:
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=schema.id
            )
            self._channel_ids[topic] = channel_id
        data = encoder(message)
        log_time = time.time_ns() if log_time is None else log_time
        self._writer.add_message(
            channel_id=channel_id, log_time=log_time, sequence=sequence, data=data,
            publish_time=log_time if publish_time is None else publish_time,
        )  # fmt: skip
        return data
