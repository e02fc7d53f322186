"""Capture-thread lifecycle, sequence-gap counting and event stamping shared by the camera drivers.

The OAK, RealSense and V4L2 drivers each run their SDK's frame loop on a daemon thread that
``stop()`` ends and joins, count the frames they deliver and lose, and report drops, stalls and
ends of stream as :class:`DeviceEvent`. How a frame is fetched and turned into an
:class:`ImageSample` stays in each driver.
"""

from __future__ import annotations

import threading
import time
from abc import abstractmethod

from drivers.base import Camera, DeviceEvent, DeviceStatus
from drivers.threads import join_started

__all__ = ["ThreadedCamera"]


class ThreadedCamera(Camera):
    """A :class:`Camera` whose frames come from a capture loop on its own daemon thread.

    A subclass implements :meth:`_run` (loop until ``self._stop`` is set), calls
    :meth:`_start_capture` at the end of ``start`` and :meth:`_join_capture` from ``stop``.
    ``frames_received`` counts frames delivered, ``frames_dropped`` frames lost on the way.

    :param name: bench role, used in topics and messages.
    """

    def __init__(self, name: str):
        super().__init__(name)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._last_seq: int | None = None
        self.frames_received = 0
        self.frames_dropped = 0

    @abstractmethod
    def _run(self) -> None:
        """The capture loop, run on the thread until ``self._stop`` is set or the source ends."""

    def _start_capture(self, thread_prefix: str, end_event: threading.Event) -> None:
        """Mark the camera running and start ``_run`` on thread ``<thread_prefix>:<name>``.

        The stop flag and ``end_event`` (the driver's public end-of-stream flag) are cleared first,
        so that a restarted camera does not report the previous run's end.
        """
        self._stop.clear()
        end_event.clear()
        self.status = DeviceStatus.RUNNING
        self._thread = threading.Thread(target=self._run, name=f"{thread_prefix}:{self.name}", daemon=True)
        self._thread.start()

    def _join_capture(self) -> None:
        """Ask the capture loop to stop and wait until it has returned."""
        self._stop.set()
        if self._thread is not None:
            join_started(self._thread)
            self._thread = None

    def _count_seq(
        self, seq: int, *, t_device_ns: int, t_host_ns: int, gap_label: str, reset_label: str
    ) -> None:
        """Track the frame sequence number: a gap adds to ``frames_dropped``, a step back is reported.

        A gap emits ``frame_drop`` ("N frame(s) missing between <gap_label> A and B"), a number
        that does not increase emits ``counter_reset`` ("<reset_label> went from A to B").
        """
        last, self._last_seq = self._last_seq, seq
        if last is None:
            return
        if seq > last + 1:
            missing = seq - last - 1
            self.frames_dropped += missing
            self._event(
                "frame_drop",
                f"{missing} frame(s) missing between {gap_label} {last} and {seq}",
                seq=seq,
                t_device_ns=t_device_ns,
                t_host_ns=t_host_ns,
            )
        elif seq <= last:
            self._event(
                "counter_reset",
                f"{reset_label} went from {last} to {seq}",
                seq=seq,
                t_device_ns=t_device_ns,
                t_host_ns=t_host_ns,
            )

    def _event(
        self,
        kind: str,
        detail: str,
        *,
        seq: int | None = None,
        t_device_ns: int | None = None,
        t_host_ns: int | None = None,
    ) -> None:
        """Emit a :class:`DeviceEvent`; a time not given is now (host CLOCK_MONOTONIC), a seq the last seen."""
        now = time.monotonic_ns()
        self._emit(
            DeviceEvent(
                t_device_ns=now if t_device_ns is None else t_device_ns,
                t_host_ns=now if t_host_ns is None else t_host_ns,
                seq=(self._last_seq or 0) if seq is None else seq,
                kind=kind,
                detail=detail,
            )
        )
