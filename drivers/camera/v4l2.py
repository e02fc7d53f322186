"""UVC / V4L2 camera through OpenCV (``cv2.CAP_V4L2``), or a video file through the same loop.

Device time is ``CAP_PROP_POS_MSEC``: on V4L2 the dequeued buffer's kernel timestamp (CLOCK_MONOTONIC
for uvcvideo), on a file the frame's presentation time. A stalled camera cannot hang the recorder:
``OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT`` (whole seconds) is set before the first V4L2 capture of the
process — OpenCV reads it once, so the first camera opened decides it for all. OpenCV does not
expose the V4L2 buffer sequence number, so drops are inferred from gaps in the timestamps.
See ../shared/specs/protocols.md §4.2.
"""

from __future__ import annotations

import os
import stat
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from drivers.base import DeviceConnectionError, DeviceStatus, DriverError, ImageSample
from drivers.camera.common import ThreadedCamera

SELECT_TIMEOUT_ENV = "OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT"
_select_timeout_s: int | None = None  # what OpenCV will use in this process, once fixed
_select_lock = threading.Lock()


def fix_select_timeout(seconds: int) -> int:
    """Set the V4L2 read timeout before OpenCV's first V4L2 read; returns the one in effect."""
    global _select_timeout_s
    with _select_lock:
        if _select_timeout_s is None:
            os.environ[SELECT_TIMEOUT_ENV] = str(int(seconds))
            _select_timeout_s = int(seconds)
        return _select_timeout_s


def frames_missing(gap_ns: int, period_ns: float) -> int:
    """Frames lost in a timestamp gap: 0 up to 1.5 periods, then the rounded count of missing ones.

    >>> frames_missing(33_333_333, 1e9 / 30), frames_missing(100_000_000, 1e9 / 30)
    (0, 2)
    """
    if period_ns <= 0 or gap_ns <= 1.5 * period_ns:
        return 0
    return max(0, round(gap_ns / period_ns) - 1)


class V4L2ModeError(DriverError, ValueError):
    """The camera accepted the settings but delivers another mode."""

    def __init__(self, device: str, requested: str, actual: str):
        self.requested, self.actual = requested, actual
        super().__init__(
            f"{device}: asked for {requested}, camera gives {actual} "
            "(see `rig camera list` for the modes it offers)"
        )


@dataclass(frozen=True, kw_only=True)
class V4L2Config:
    """V4L2 capture settings.

    :param device: ``/dev/videoN``, an index (``"0"``) or a video file path (read through the same loop).
    :param width, height: frame size in px (a file's own size is used; None keeps the camera's).
    :param fps: frame rate asked of the camera (a file's own rate is used).
    :param fourcc: pixel format asked of the camera, e.g. ``"MJPG"`` or ``"YUYV"``; None keeps it.
    :param buffer_size: V4L2 buffers, 1–10 (OpenCV default 4); fewer means lower latency.
    :param read_timeout_s: longest a read may block before it fails, whole seconds (1–60).
    :param realtime: pace a file at its own frame rate instead of reading as fast as possible.
    :param max_failures: consecutive failed reads after which the camera is reported disconnected.
    """

    device: str = "/dev/video0"
    width: int | None = 1280
    height: int | None = 720
    fps: float = 30.0
    fourcc: str | None = None
    buffer_size: int = 4
    read_timeout_s: int = 2
    realtime: bool = False
    max_failures: int = 3

    def __post_init__(self) -> None:
        object.__setattr__(self, "device", str(self.device))
        if (self.width is None) != (self.height is None):
            raise ValueError(
                f"V4L2Config.width/height: give both or neither, got {self.width}, {self.height}"
            )
        if self.width is not None and (self.width < 1 or self.height < 1):  # type: ignore[operator]
            raise ValueError(f"V4L2Config.width/height must be >= 1, got {self.width}x{self.height}")
        if not self.fps > 0:
            raise ValueError(f"V4L2Config.fps must be > 0, got {self.fps!r}")
        if self.fourcc is not None and (len(self.fourcc) != 4 or not self.fourcc.isascii()):
            raise ValueError(
                f"V4L2Config.fourcc must be 4 ASCII characters (e.g. 'MJPG'), got {self.fourcc!r}"
            )
        if not 1 <= self.buffer_size <= 10:
            raise ValueError(f"V4L2Config.buffer_size must be in [1, 10], got {self.buffer_size!r}")
        if not (isinstance(self.read_timeout_s, int) and 1 <= self.read_timeout_s <= 60):
            raise ValueError(
                f"V4L2Config.read_timeout_s must be an int in [1, 60] s, got {self.read_timeout_s!r}"
            )
        if self.max_failures < 1:
            raise ValueError(f"V4L2Config.max_failures must be >= 1, got {self.max_failures!r}")

    @property
    def is_file(self) -> bool:
        """True when ``device`` names a regular file (a recording), not a V4L2 node or index."""
        try:
            return stat.S_ISREG(os.stat(self.device).st_mode)
        except OSError:
            return False


def _fourcc_str(code: float) -> str:
    c = int(code)
    return "".join(chr((c >> (8 * i)) & 0xFF) for i in range(4)) if c > 0 else "?"


class V4L2Camera(ThreadedCamera):
    """A V4L2 camera (or a video file) streaming :class:`ImageSample` (RGB).

    ``t_device_ns`` is ``CAP_PROP_POS_MSEC`` × 1e6; ``seq`` counts frames read (a file's frame
    index). ``meta`` has ``pos_msec``, ``backend`` and ``fourcc`` (V4L2 gives no intrinsics). Gaps
    over 1.5 frame periods emit a ``frame_drop`` :class:`DeviceEvent` with the estimated count.
    """

    def __init__(self, config: V4L2Config | None = None, *, name: str = "camera"):
        super().__init__(name)
        self.config = config or V4L2Config()
        self.width = self.config.width or 0
        self.height = self.config.height or 0
        self.fps = self.config.fps
        self.fourcc = self.config.fourcc or "?"
        self.read_timeout_s = self.config.read_timeout_s
        self._cap: cv2.VideoCapture | None = None
        self.end_of_file = threading.Event()
        self.backend = ""

    def __repr__(self) -> str:
        return f"V4L2Camera({self.name!r}, {self.config.device!r})"

    __str__ = __repr__

    def connect(self) -> None:
        """Open the device (or file); a device gets the V4L2 read timeout fixed first."""
        self._require(DeviceStatus.CLOSED)
        dev = self.config.device
        if self.config.is_file:
            cap = cv2.VideoCapture(dev)
        else:
            self.read_timeout_s = fix_select_timeout(self.config.read_timeout_s)
            cap = cv2.VideoCapture(int(dev) if dev.isdigit() else dev, cv2.CAP_V4L2)
        if not cap.isOpened():
            cap.release()
            hint = (
                "no such file or device"
                if not (dev.isdigit() or Path(dev).exists())
                else "busy, not a capture node, or no permission (group 'video')"
            )
            raise DeviceConnectionError(f"{self}: cannot open ({hint}); run `rig camera list`")
        self._cap = cap
        self.backend = cap.getBackendName()
        self.status = DeviceStatus.CONNECTED

    def configure(self) -> None:
        """Ask for FOURCC, size, rate and buffers (V4L2 only) and check what the camera gives."""
        self._require(DeviceStatus.CONNECTED, DeviceStatus.CONFIGURED)
        cap, cfg = self._cap, self.config
        assert cap is not None
        if not cfg.is_file:
            if cfg.fourcc:
                cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*cfg.fourcc))
            if cfg.width is not None:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, cfg.width)
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, cfg.height)
            cap.set(cv2.CAP_PROP_FPS, cfg.fps)
            cap.set(cv2.CAP_PROP_BUFFERSIZE, cfg.buffer_size)
        self.width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.fps = float(cap.get(cv2.CAP_PROP_FPS)) or cfg.fps
        self.fourcc = _fourcc_str(cap.get(cv2.CAP_PROP_FOURCC))
        if not cfg.is_file:
            wanted_size = (cfg.width, cfg.height) if cfg.width is not None else (self.width, self.height)
            wanted_fourcc = cfg.fourcc or self.fourcc
            if (self.width, self.height) != wanted_size or self.fourcc != wanted_fourcc:
                raise V4L2ModeError(
                    str(self),
                    f"{wanted_size[0]}x{wanted_size[1]} {wanted_fourcc}",
                    f"{self.width}x{self.height} {self.fourcc}",
                )
        self.status = DeviceStatus.CONFIGURED

    def start(self) -> None:
        """Start the capture thread."""
        self._require(DeviceStatus.CONFIGURED)
        self._start_capture("v4l2", self.end_of_file)

    def stop(self) -> None:
        """Stop capturing; waits at most one read timeout for the thread."""
        if self.status is not DeviceStatus.RUNNING:
            return
        self._join_capture()
        self.status = DeviceStatus.CONFIGURED

    def close(self) -> None:
        """Release the capture; safe to call more than once."""
        self.stop()
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self.status = DeviceStatus.CLOSED

    def wait_end_of_file(self, timeout_s: float | None = None) -> bool:
        """Block until a file source has been read to its end (or the camera went away)."""
        return self.end_of_file.wait(timeout_s)

    # ------------------------------------------------------------------ capture loop
    def _run(self) -> None:
        cap = self._cap
        assert cap is not None
        is_file = self.config.is_file
        period_ns = 1e9 / self.fps
        failures, seq = 0, 0
        last_t: int | None = None
        t0_host: int | None = None
        while not self._stop.is_set():
            ok, bgr = cap.read()  # blocks at most read_timeout_s on V4L2 (select timeout)
            t_host = time.monotonic_ns()
            if not ok or bgr is None:
                if is_file:
                    self._event("end_of_file", self.config.device, seq=seq)
                    break
                failures += 1
                self._event("read_timeout", f"no frame within {self.read_timeout_s} s", seq=seq)
                if failures >= self.config.max_failures:
                    self._event("disconnected", f"{failures} reads failed in a row", seq=seq)
                    break
                continue
            failures = 0
            pos_ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))
            t_device = round(pos_ms * 1e6)
            if is_file:
                seq = max(0, int(cap.get(cv2.CAP_PROP_POS_FRAMES)) - 1)
                if self.config.realtime:
                    t0_host = t_host - t_device if t0_host is None else t0_host
                    delay = (t0_host + t_device - time.monotonic_ns()) / 1e9
                    if delay > 0 and self._stop.wait(delay):
                        break
            if last_t is not None:
                missing = frames_missing(t_device - last_t, period_ns)
                if missing:
                    self.frames_dropped += missing
                    seq += missing if not is_file else 0
                    self._event(
                        "frame_drop",
                        f"~{missing} frame(s) missing: {(t_device - last_t) / 1e6:.1f} ms "
                        f"gap at {1e3 / period_ns:.3g} fps",
                        seq=seq,
                        t_device_ns=t_device,
                        t_host_ns=t_host,
                    )
            last_t = t_device
            image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if bgr.ndim == 3 else np.repeat(bgr[..., None], 3, 2)
            meta = {"pos_msec": pos_ms, "backend": self.backend, "fourcc": self.fourcc}
            self.frames_received += 1
            self._emit(ImageSample(t_device_ns=t_device, t_host_ns=t_host, seq=seq, image=image, meta=meta))
            if not is_file:
                seq += 1
        self.end_of_file.set()
