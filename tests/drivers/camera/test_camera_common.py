"""ThreadedCamera: capture-thread lifecycle, sequence-gap counting and event stamping."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from drivers.base import DeviceEvent, DeviceStatus, ImageSample, Sample
from drivers.camera.common import ThreadedCamera


class ListCamera(ThreadedCamera):
    """Emits one frame per sequence number in ``seqs`` from its thread, then idles until stopped."""

    def __init__(self, seqs: list[int]):
        super().__init__("cam")
        self.seqs = seqs
        self.width, self.height, self.fps = 4, 2, 30.0
        self.end_of_stream = threading.Event()
        self.delivered = threading.Event()
        self.thread_seen: threading.Thread | None = None

    def connect(self) -> None:
        self.status = DeviceStatus.CONNECTED

    def close(self) -> None:
        self.stop()
        self.status = DeviceStatus.CLOSED

    def start(self) -> None:
        self._require(DeviceStatus.CONFIGURED)
        self._start_capture("list", self.end_of_stream)

    def stop(self) -> None:
        if self.status is not DeviceStatus.RUNNING:
            return
        self._join_capture()
        self.status = DeviceStatus.CONFIGURED

    def _run(self) -> None:
        self.thread_seen = threading.current_thread()
        for seq in self.seqs:
            self.feed(seq)
        self.delivered.set()
        self._stop.wait()
        self.end_of_stream.set()

    def feed(self, seq: int) -> None:
        t_device, t_host = 1_000 * seq, time.monotonic_ns()
        self._count_seq(
            seq, t_device_ns=t_device, t_host_ns=t_host, gap_label="seq", reset_label="seq number"
        )
        self.frames_received += 1
        image = np.zeros((self.height, self.width, 3), np.uint8)
        self._emit(ImageSample(t_device_ns=t_device, t_host_ns=t_host, seq=seq, image=image))


def _collect(cam: ThreadedCamera) -> list[Sample]:
    got: list[Sample] = []
    cam.subscribe(got.append)
    return got


def test_gaps_count_drops_and_steps_back_report_a_reset() -> None:
    cam = ListCamera([])
    got = _collect(cam)
    for seq in (5, 6, 9, 10, 10, 3, 4, 8):
        cam.feed(seq)
    events = [s for s in got if isinstance(s, DeviceEvent)]
    assert cam.frames_received == 8 and cam.frames_dropped == 2 + 3
    assert [(e.kind, e.seq, e.t_device_ns) for e in events] == [
        ("frame_drop", 9, 9_000),
        ("counter_reset", 10, 10_000),
        ("counter_reset", 3, 3_000),
        ("frame_drop", 8, 8_000),
    ]
    assert [e.detail for e in events] == [
        "2 frame(s) missing between seq 6 and 9",
        "seq number went from 10 to 10",
        "seq number went from 10 to 3",
        "3 frame(s) missing between seq 4 and 8",
    ]
    # the event carries the frame's host time, not the time it was built
    frames = {s.seq: s for s in got if isinstance(s, ImageSample)}
    assert events[0].t_host_ns == frames[9].t_host_ns


def test_event_defaults_to_now_and_the_last_sequence_number() -> None:
    cam = ListCamera([])
    got = _collect(cam)
    before = time.monotonic_ns()
    cam._event("timeout", "no frame within 2.0 s")
    after = time.monotonic_ns()
    cam.feed(41)
    cam._event("timeout", "again")
    cam._event("end_of_file", "given", seq=7, t_device_ns=11, t_host_ns=12)
    first, second, third = [s for s in got if isinstance(s, DeviceEvent)]
    assert (first.kind, first.detail, first.seq) == ("timeout", "no frame within 2.0 s", 0)
    assert before <= first.t_host_ns == first.t_device_ns <= after
    assert second.seq == 41
    assert (third.seq, third.t_device_ns, third.t_host_ns) == (7, 11, 12)


def test_start_runs_the_loop_on_a_named_daemon_thread_and_stop_joins_it() -> None:
    cam = ListCamera([1, 2, 4])
    got = _collect(cam)
    cam.connect()
    cam.configure()
    cam.end_of_stream.set()  # a previous run's end must not leak into this one
    cam.start()
    assert cam.status is DeviceStatus.RUNNING and not cam.end_of_stream.is_set()
    assert cam.delivered.wait(10.0)
    thread = cam.thread_seen
    assert thread is not None and thread.name == "list:cam" and thread.daemon
    cam.stop()
    assert cam.status is DeviceStatus.CONFIGURED and not thread.is_alive()
    assert cam.end_of_stream.is_set() and cam._thread is None
    assert [s.seq for s in got if isinstance(s, ImageSample)] == [1, 2, 4]
    assert cam.frames_dropped == 1
    cam.stop()  # not running: nothing to do
    assert cam.status is DeviceStatus.CONFIGURED


def test_a_restarted_camera_runs_a_fresh_thread() -> None:
    cam = ListCamera([3])
    with cam:
        for _ in range(2):
            cam.delivered.clear()
            cam.start()
            assert cam.delivered.wait(10.0)
            first = cam.thread_seen
            cam.stop()
            assert first is not None and not first.is_alive()
    assert cam.status is DeviceStatus.CLOSED
    assert cam.frames_received == 2 and cam.frames_dropped == 0


def test_the_capture_loop_is_abstract() -> None:
    class NoLoop(ThreadedCamera):
        def connect(self) -> None: ...

        def close(self) -> None: ...

    with pytest.raises(TypeError, match="_run"):
        NoLoop("cam")  # type: ignore[abstract]
