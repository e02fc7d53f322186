"""Luxonis OAK colour camera through depthai 3.x: ``Camera.build`` + ``requestOutput`` + output queue.

With ``depth`` the stereo pair (CAM_B, CAM_C) feeds a ``StereoDepth`` node aligned to the colour socket
(``setDepthAlign``, output at the colour size), and a ``Sync`` node groups each colour frame with the
depth frame of the same instant (within half a frame); the group's depth (RAW16, millimetres, 0 = none)
goes into ``ImageSample.meta["depth"]`` as the L515's does. Both nodes run on the device: a host-only
pipeline (the replay) refuses depth.

Each ``ImgFrame`` carries the device's monotonic capture time (``getTimestampDevice``), the same
instant on the host clock (``getTimestamp``, host-synced; ``dai.Clock`` is the steady clock, i.e.
``CLOCK_MONOTONIC`` on Linux) and a sequence number whose gaps are counted as drops. Instead of a
device, ``replay_path`` feeds a video file through a host-side ``ReplayVideo`` node, so the same
pipeline, queue and capture loop run without hardware. See ../shared/specs/protocols.md §4.3.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

import cv2
import numpy as np

from drivers.base import DeviceConnectionError, DeviceStatus, DriverError, ImageSample
from drivers.camera.common import ThreadedCamera

Socket = Literal["CAM_A", "CAM_B", "CAM_C", "CAM_D", "AUTO"]
FrameType = Literal["NV12", "BGR888i", "RGB888i"]


def _import_dai() -> Any:
    try:
        import depthai as dai
    except ImportError as exc:
        raise DriverError(f"depthai is not importable ({exc}); install depthai>=3,<4") from None
    return dai


def depthai_version() -> str:
    """The installed depthai version (``"unknown"`` when not installed as a package)."""
    try:
        return importlib.metadata.version("depthai")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def td_ns(td: datetime.timedelta) -> int:
    """A ``datetime.timedelta`` (what depthai returns for timestamps) in integer ns."""
    return ((td.days * 86_400 + td.seconds) * 1_000_000 + td.microseconds) * 1000


@dataclass(frozen=True, kw_only=True)
class OakConfig:
    """OAK colour stream setup.

    :param socket: board socket of the colour sensor (``CAM_A`` on OAK-D).
    :param width, height: output size in px (the ISP scales/crops to it).
    :param fps: sensor and output frame rate.
    :param frame_type: ImgFrame type on the link; NV12 halves the bandwidth of BGR.
    :param queue_size: host output queue length; it never blocks the device (oldest is overwritten).
    :param device_id: pick this device id / name / IP when several are attached.
    :param replay_path: replay this video file through a host ``ReplayVideo`` node (no device needed).
    :param timeout_s: how long without a frame before a stall is reported.
    :param depth: also stream stereo depth aligned to the colour frame (needs a device with a stereo pair).
    """

    socket: Socket = "CAM_A"
    width: int = 1920
    height: int = 1080
    fps: float = 30.0
    frame_type: FrameType = "NV12"
    queue_size: int = 8
    device_id: str | None = None
    replay_path: Path | None = None
    timeout_s: float = 2.0
    depth: bool = False

    def __post_init__(self) -> None:
        if self.socket not in get_args(Socket):
            raise ValueError(f"OakConfig.socket must be one of {get_args(Socket)}, got {self.socket!r}")
        if self.frame_type not in get_args(FrameType):
            raise ValueError(
                f"OakConfig.frame_type must be one of {get_args(FrameType)}, got {self.frame_type!r}"
            )
        if self.width < 16 or self.height < 16 or self.width % 2 or self.height % 2:
            raise ValueError(f"OakConfig.width/height must be even and >= 16, got {self.width}x{self.height}")
        if not 0 < self.fps <= 120:
            raise ValueError(f"OakConfig.fps must be in (0, 120], got {self.fps!r}")
        if not 1 <= self.queue_size <= 64:
            raise ValueError(f"OakConfig.queue_size must be in [1, 64], got {self.queue_size!r}")
        if not self.timeout_s > 0:
            raise ValueError(f"OakConfig.timeout_s must be > 0, got {self.timeout_s!r}")
        if self.replay_path is not None:
            object.__setattr__(self, "replay_path", Path(self.replay_path))
            if self.depth:
                raise ValueError("OakConfig.depth needs a device (StereoDepth and Sync run on it), not a replay")


def build_pipeline(pipeline: Any, config: OakConfig) -> Any:
    """Add the colour source to ``pipeline`` and return its output ``MessageQueue``.

    A device pipeline gets ``Camera.build(socket, sensorFps=fps).requestOutput((w, h), type, fps)``;
    with ``replay_path`` a ``ReplayVideo`` host node stands in for the camera.
    """
    dai = _import_dai()
    frame_type = getattr(dai.ImgFrame.Type, config.frame_type)
    try:
        if config.replay_path is not None:
            replay = pipeline.create(dai.node.ReplayVideo)
            replay.setReplayVideoFile(str(config.replay_path))
            replay.setOutFrameType(frame_type)
            replay.setSize(config.width, config.height)
            replay.setFps(config.fps)
            replay.setLoop(False)
            output = replay.out
        else:
            socket = getattr(dai.CameraBoardSocket, config.socket)
            cam = pipeline.create(dai.node.Camera).build(socket, sensorFps=config.fps)
            output = cam.requestOutput((config.width, config.height), type=frame_type, fps=config.fps)
            if config.depth:
                output = _with_depth(dai, pipeline, output, socket, config)
        return output.createOutputQueue(maxSize=config.queue_size, blocking=False)
    except RuntimeError as exc:
        raise DriverError(
            f"OAK pipeline: cannot add the {config.socket} camera ({exc}); a Camera node "
            "needs a pipeline made on a connected device"
        ) from None


def _with_depth(dai: Any, pipeline: Any, colour: Any, socket: Any, config: OakConfig) -> Any:
    """A Sync node's output grouping ``colour`` ("color") with stereo depth aligned to it ("depth")."""
    stereo = pipeline.create(dai.node.StereoDepth).build(autoCreateCameras=True, fps=config.fps)
    stereo.setDepthAlign(socket)
    stereo.setOutputSize(config.width, config.height)
    sync = pipeline.create(dai.node.Sync)
    sync.setSyncThreshold(datetime.timedelta(seconds=0.5 / config.fps))
    colour.link(sync.inputs["color"])
    stereo.depth.link(sync.inputs["depth"])
    return sync.out


class OakCamera(ThreadedCamera):
    """An OAK colour camera (or a replayed video) streaming :class:`ImageSample` (RGB).

    ``seq`` is the ImgFrame sequence number and ``t_device_ns`` the device clock capture time;
    ``meta`` has ``t_host_synced_ns`` (host CLOCK_MONOTONIC), ``exposure_us``, ``frame_type`` and
    ``K`` (from the device calibration) and, with depth, ``depth`` (uint16 mm aligned to colour, 0 = none),
    ``depth_scale_m``, ``depth_aligned`` and ``depth_t_device_ns``. Sequence gaps emit a ``frame_drop``
    :class:`DeviceEvent`.
    """

    def __init__(self, config: OakConfig | None = None, *, name: str = "camera"):
        super().__init__(name)
        self.config = config or OakConfig()
        self.width, self.height, self.fps = self.config.width, self.config.height, self.config.fps
        self._dai: Any = None
        self._device: Any = None
        self._pipeline: Any = None
        self._queue: Any = None
        self.end_of_stream = threading.Event()
        self.device_name = ""

    def connect(self) -> None:
        """Find and open the OAK (or prepare a host-only pipeline for the replay file)."""
        self._require(DeviceStatus.CLOSED)
        dai = self._dai = _import_dai()
        cfg = self.config
        if cfg.replay_path is not None:
            if not cfg.replay_path.is_file():
                raise DeviceConnectionError(f"{self}: {cfg.replay_path}: no such video file")
            self._pipeline = dai.Pipeline(False)
            self.device_name = f"replay {cfg.replay_path.name}"
            self.status = DeviceStatus.CONNECTED
            return
        infos = list(dai.Device.getAllAvailableDevices())
        if cfg.device_id is not None:
            infos = [i for i in infos if cfg.device_id in (i.getDeviceId(), i.name)]
        if not infos:
            which = "no OAK device" if cfg.device_id is None else f"no OAK device {cfg.device_id!r}"
            raise DeviceConnectionError(
                f"{self}: {which} found by depthai {depthai_version()} (USB or PoE); check the cable, the "
                "udev rule for vendor 03e7 and, for PoE, that the camera is on this subnet"
            )
        try:
            self._device = dai.Device(infos[0])
            self._pipeline = dai.Pipeline(self._device)
        except RuntimeError as exc:
            raise DeviceConnectionError(f"{self}: cannot open {infos[0].getDeviceId()} ({exc})") from None
        self.device_name = f"{self._device.getDeviceName()} #{self._device.getDeviceId()}"
        self.status = DeviceStatus.CONNECTED

    def configure(self) -> None:
        """Build the colour node and its output queue; read K from the device calibration."""
        self._require(DeviceStatus.CONNECTED)
        self._queue = build_pipeline(self._pipeline, self.config)
        if self._device is not None:
            try:
                calib = self._device.readCalibration()
                socket = getattr(self._dai.CameraBoardSocket, self.config.socket)
                self.intrinsics = np.array(calib.getCameraIntrinsics(socket, self.width, self.height), float)
            except RuntimeError:
                self.intrinsics = None  # uncalibrated unit
        self.status = DeviceStatus.CONFIGURED

    def start(self) -> None:
        """Start the pipeline and the capture thread."""
        self._require(DeviceStatus.CONFIGURED)
        try:
            self._pipeline.start()
        except RuntimeError as exc:
            raise DeviceConnectionError(f"{self}: pipeline did not start ({exc})") from None
        self._start_capture("oak", self.end_of_stream)

    def stop(self) -> None:
        """Stop capturing and the pipeline."""
        if self.status is not DeviceStatus.RUNNING:
            return
        self._join_capture()
        self._pipeline.stop()
        self.status = DeviceStatus.CONFIGURED

    def close(self) -> None:
        """Release the pipeline and the device; safe to call more than once."""
        self.stop()
        if self._device is not None:
            self._device.close()
        self._device = self._pipeline = self._queue = None
        self.status = DeviceStatus.CLOSED

    def wait_end_of_stream(self, timeout_s: float | None = None) -> bool:
        """Block until the queue closed (replay finished, device gone); True if it did."""
        return self.end_of_stream.wait(timeout_s)

    # ------------------------------------------------------------------ capture loop
    def _run(self) -> None:
        dai = self._dai
        wait = datetime.timedelta(milliseconds=min(100, int(self.config.timeout_s * 1000)))
        idle_ns, stalled = 0, False
        try:
            while not self._stop.is_set():
                try:
                    frame = self._queue.get(wait)
                except dai.MessageQueue.QueueException:
                    kind = "end_of_file" if self.config.replay_path is not None else "disconnected"
                    self._event(kind, "output queue closed")
                    return
                if frame is None:
                    idle_ns += td_ns(wait)
                    if idle_ns >= self.config.timeout_s * 1e9 and not stalled:
                        self._event("timeout", f"no frame within {self.config.timeout_s} s")
                        stalled = True
                    continue
                idle_ns, stalled = 0, False
                if isinstance(frame, dai.MessageGroup):  # with depth: the Sync node's colour + depth pair
                    self.handle_frame(frame["color"], time.monotonic_ns(), depth=frame["depth"])
                else:
                    self.handle_frame(frame, time.monotonic_ns())
        finally:
            self.end_of_stream.set()

    def handle_frame(self, frame: Any, t_host_ns: int, *, depth: Any = None) -> None:
        """Turn one ``dai.ImgFrame`` into an :class:`ImageSample` (and a drop event on a seq gap); ``depth``,
        the RAW16 depth frame synced with it, goes into ``meta`` (uint16 mm at the colour size)."""
        seq = int(frame.getSequenceNum())
        t_device = td_ns(frame.getTimestampDevice())
        self._count_seq(
            seq, t_device_ns=t_device, t_host_ns=t_host_ns, gap_label="seq", reset_label="sequence number"
        )
        bgr = frame.getCvFrame()
        image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if bgr.ndim == 3 else np.repeat(bgr[..., None], 3, 2)
        meta: dict[str, Any] = {
            "sequence_num": seq,
            "t_host_synced_ns": td_ns(frame.getTimestamp()),
            "exposure_us": td_ns(frame.getExposureTime()) // 1000,
            "frame_type": str(frame.getType()).rsplit(".", 1)[-1],
        }
        if self.intrinsics is not None:
            meta["K"] = self.intrinsics
        if depth is not None:
            mm = np.asarray(depth.getFrame(), np.uint16)
            if mm.shape != image.shape[:2]:  # aligned, at another size: scale without mixing depths
                mm = cv2.resize(mm, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_NEAREST)
            meta.update(depth=mm, depth_scale_m=0.001, depth_units_m=0.001, depth_aligned=True,
                        depth_t_device_ns=td_ns(depth.getTimestampDevice()))  # fmt: skip
        self.frames_received += 1
        self._emit(ImageSample(t_device_ns=t_device, t_host_ns=t_host_ns, seq=seq, image=image, meta=meta))
