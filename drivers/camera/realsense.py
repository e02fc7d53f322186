"""Intel RealSense L515 colour (and optional depth) camera through pyrealsense2 2.54.2.

The L515 needs librealsense ≤ 2.54.x: 2.55.1 removed the L500 code, so a newer SDK reports "No
device detected" for an attached L515 (../shared/specs/protocols.md §4.1). Every frame keeps its
hardware timestamp (``frame_timestamp`` metadata, µs, unwrapped), the host-synced global timestamp
(``rs.option.global_time_enabled`` is switched on for every sensor that has it, since the L515
ships with it off) and the frame counter, whose gaps are counted as dropped frames.

Three sources behind one pipeline: an attached L515, a ``.bag`` file (``playback_path``, read as
fast as the consumer takes frames) or an injected ``rs.device`` such as an ``rs.software_device``
fed with rendered frames — the tests run the real SDK pipeline this way. ``record_path`` writes
a ``.bag`` alongside (raw streams: depth is aligned again when the file is played back).

Depth is aligned to colour by the SDK's own ``rs.align(rs.stream.color)`` (mm at the colour size, so
``K`` / ``D`` hold for it). A live ``rs.software_device``'s depth frames lack the units ``rs.align``
needs (pyrealsense2 2.54 cannot set them), so those are refused; a ``.bag`` recorded from one has them.
"""

from __future__ import annotations

import importlib.metadata
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivers.base import DeviceConnectionError, DeviceStatus, DriverError, ImageSample
from drivers.camera.common import ThreadedCamera

COLOR_SIZES: tuple[tuple[int, int], ...] = ((1920, 1080), (1280, 720), (960, 540))
DEPTH_SIZES: tuple[tuple[int, int], ...] = ((1024, 768), (640, 480), (320, 240))
FPS_CHOICES: tuple[int, ...] = (30,)
#: first librealsense release without L515 support
SDK_L515_REMOVED = (2, 55)
_WRAP_US = 1 << 32  # the L515 hardware timestamp is a 32-bit µs counter (wraps every ~71.6 min)


def sdk_version() -> str:
    """The installed pyrealsense2 version, e.g. ``"2.54.2.5684"`` (``"unknown"`` for source builds)."""
    try:
        return importlib.metadata.version("pyrealsense2")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def _import_rs() -> Any:
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise DriverError(
            f"pyrealsense2 is not importable ({exc}); install pyrealsense2==2.54.2.5684 "
            "(Python 3.9-3.11; no L515-capable wheel exists for 3.12+)"
        ) from None
    return rs


class CameraModeError(DriverError, ValueError):
    """The camera does not offer the requested mode."""

    def __init__(self, device: str, requested: str, offered: list[str]):
        self.requested, self.offered = requested, offered
        shown = ", ".join(offered[:12]) or "none"
        super().__init__(
            f"{device}: mode {requested} not offered (offers: {shown}); on an L515 a USB2 "
            "link limits colour to 640x480 — use a USB3 port and cable"
        )


@dataclass(frozen=True, kw_only=True)
class RealSenseConfig:
    """L515 stream setup.

    :param width, height: colour size, one of ``COLOR_SIZES``.
    :param fps: frame rate, one of ``FPS_CHOICES``.
    :param depth: also stream Z16 depth into ``meta["depth"]``.
    :param align_depth: align depth to colour with ``rs.align``: ``meta["depth"]`` is then uint16 mm at
        the colour size; False keeps the raw, unaligned frame in the sensor's depth units.
    :param depth_width, depth_height: depth size, one of ``DEPTH_SIZES``.
    :param serial: pick this serial number when several cameras are attached.
    :param record_path: write the streams to this ``.bag`` while running.
    :param playback_path: read this ``.bag`` instead of a camera (size and rate come from the file).
    :param timeout_s: how long to wait for a frame before reporting a stall.
    :param global_time: switch ``global_time_enabled`` on for every sensor that supports it.
    """

    width: int = 1280
    height: int = 720
    fps: int = 30
    depth: bool = False
    align_depth: bool = True
    depth_width: int = 640
    depth_height: int = 480
    serial: str | None = None
    record_path: Path | None = None
    playback_path: Path | None = None
    timeout_s: float = 2.0
    global_time: bool = True

    def __post_init__(self) -> None:
        if (self.width, self.height) not in COLOR_SIZES:
            raise ValueError(
                f"RealSenseConfig.width/height must be one of {COLOR_SIZES}, got {(self.width, self.height)}"
            )
        if self.fps not in FPS_CHOICES:
            raise ValueError(f"RealSenseConfig.fps must be one of {FPS_CHOICES}, got {self.fps!r}")
        if (self.depth_width, self.depth_height) not in DEPTH_SIZES:
            raise ValueError(
                f"RealSenseConfig.depth_width/depth_height must be one of {DEPTH_SIZES}, got "
                f"{(self.depth_width, self.depth_height)}"
            )
        if not self.timeout_s > 0:
            raise ValueError(f"RealSenseConfig.timeout_s must be > 0, got {self.timeout_s!r}")
        for field_name in ("record_path", "playback_path"):
            path = getattr(self, field_name)
            if path is not None:
                object.__setattr__(self, field_name, Path(path))
                if Path(path).suffix != ".bag":
                    raise ValueError(f"RealSenseConfig.{field_name} must end in .bag, got {str(path)!r}")
        if self.record_path is not None and self.playback_path is not None:
            raise ValueError("RealSenseConfig: record_path and playback_path are exclusive (got both)")


class HardwareClockUnwrapper:
    """Extends the 32-bit µs hardware timestamp to a monotonic 64-bit count."""

    def __init__(self, wrap: int = _WRAP_US):
        self.wrap = wrap
        self._offset = 0
        self._last: int | None = None

    def __call__(self, raw: int) -> int:
        if self._last is not None and raw < self._last and self._last - raw > self.wrap // 2:
            self._offset += self.wrap
        self._last = raw
        return raw + self._offset


class RealSenseCamera(ThreadedCamera):
    """An L515 (or a ``.bag``, or an injected rs device) streaming :class:`ImageSample`.

    ``seq`` is the frame counter, ``t_device_ns`` the hardware timestamp (µs × 1000, unwrapped).
    ``meta`` holds ``frame_counter``, ``hw_timestamp_us``, ``timestamp_ms`` and
    ``timestamp_domain`` (as the SDK reports them), ``global_timestamp_ns`` (host system clock, UTC
    epoch, when the domain is GLOBAL_TIME), ``sensor_timestamp_us`` / ``time_of_arrival_ms`` where
    present and ``K`` / ``D`` (colour intrinsics). With a depth frame in the frameset: ``depth``, (H, W)
    uint16 — aligned: mm at the colour size, 0 = no depth; else the raw Z16 —, ``depth_scale_m`` (metres
    per unit of ``depth``: 0.001 aligned), ``depth_units_m`` (the sensor's own unit, e.g. 0.00025),
    ``depth_aligned``, ``depth_frame_counter`` and ``depth_t_device_ns`` (the depth frame's own device
    time, reckoned as ``t_device_ns``). Gaps in the frame counter emit a ``frame_drop`` event.

    :param config: stream setup.
    :param name: bench role, used in topics and messages.
    :param device: an existing ``rs.device`` (e.g. ``rs.software_device``) to use instead of
        searching for an attached L515.
    """

    def __init__(self, config: RealSenseConfig | None = None, *, name: str = "camera", device: Any = None):
        super().__init__(name)
        self.config = config or RealSenseConfig()
        self.width, self.height, self.fps = self.config.width, self.config.height, float(self.config.fps)
        self._injected = device
        self._rs: Any = None
        self._ctx: Any = None
        self._pipe: Any = None
        self._rs_config: Any = None
        self._serial: str | None = None
        self._unwrap, self._depth_unwrap = HardwareClockUnwrapper(), HardwareClockUnwrapper()
        self._depth_scale_m: float | None = None
        self._align: Any = None  # the rs.align(color) block, when depth is aligned
        self.playback_device: Any = None  # the rs.playback of a .bag source, resolved by configure()
        self.device_name = ""
        self.global_time_sensors: list[str] = []
        self.end_of_file = threading.Event()
        self.error: BaseException | None = None

    # ------------------------------------------------------------------ lifecycle
    def connect(self) -> None:
        """Find the L515 (or open the ``.bag`` / take the injected device)."""
        self._require(DeviceStatus.CLOSED)
        rs = self._rs = _import_rs()
        version = sdk_version()
        if _version_tuple(version) >= SDK_L515_REMOVED:
            raise DriverError(
                f"{self}: pyrealsense2 {version} has no L515 support (removed in 2.55.1); "
                "install pyrealsense2==2.54.2.5684"
            )
        self._ctx = rs.context()
        cfg = self.config
        if cfg.playback_path is not None:
            if not cfg.playback_path.is_file():
                raise DeviceConnectionError(f"{self}: {cfg.playback_path}: no such .bag file")
            self.device_name = f"playback {cfg.playback_path.name}"
        elif self._injected is not None:
            if isinstance(self._injected, rs.software_device):
                # alone in a fresh context: the pipeline picks it (it does not match it by serial)
                self._injected.add_to(self._ctx)
            else:
                self._serial = _info(rs, self._injected, rs.camera_info.serial_number)
            name = _info(rs, self._injected, rs.camera_info.name) or "injected device"
            self.device_name = name.splitlines()[-1]  # software devices prefix "Software-Device\n"
        else:
            self._serial, self.device_name = self._find_l515(rs, version)
        self.status = DeviceStatus.CONNECTED

    def _find_l515(self, rs: Any, version: str) -> tuple[str, str]:
        seen: list[str] = []
        for dev in self._ctx.query_devices():
            name = _info(rs, dev, rs.camera_info.name) or "?"
            serial = _info(rs, dev, rs.camera_info.serial_number) or "?"
            line = _info(rs, dev, rs.camera_info.product_line) or ""
            seen.append(f"{name} #{serial}")
            if ("L515" in name or line == "L500") and self.config.serial in (None, serial):
                return serial, name
        wanted = "L515" if self.config.serial is None else f"L515 #{self.config.serial}"
        raise DeviceConnectionError(
            f"{self}: no RealSense {wanted} attached (pyrealsense2 {version} sees: "
            f"{', '.join(seen) or 'no devices'}); connect it to a USB3 port — note SDK >= 2.55 dropped "
            "L515 support, so keep pyrealsense2 2.54.2"
        )

    def configure(self) -> None:
        """Build the stream request and check that the camera can serve it."""
        self._require(DeviceStatus.CONNECTED, DeviceStatus.CONFIGURED)
        rs, cfg = self._rs, self.config
        rc = rs.config()
        if cfg.playback_path is not None:
            rc.enable_device_from_file(str(cfg.playback_path), repeat_playback=False)
        else:
            if self._serial:
                rc.enable_device(self._serial)
            rc.enable_stream(rs.stream.color, cfg.width, cfg.height, rs.format.rgb8, cfg.fps)
            if cfg.depth:
                rc.enable_stream(rs.stream.depth, cfg.depth_width, cfg.depth_height, rs.format.z16, cfg.fps)
            if cfg.record_path is not None:
                rc.enable_record_to_file(str(cfg.record_path))
        self._pipe = rs.pipeline(self._ctx)
        if cfg.playback_path is not None:
            # Real time off *before* the pipeline starts: set after start(), a file plays in real time
            # until then and the pipeline keeps only the newest frameset, so a start delayed by a
            # loaded machine lost the first frames. The pipeline reuses the device resolved here.
            self.playback_device = rc.resolve(rs.pipeline_wrapper(self._pipe)).get_device().as_playback()
            self.playback_device.set_real_time(False)  # every frame, as fast as we take them
        elif not rc.can_resolve(rs.pipeline_wrapper(self._pipe)):
            requested = f"colour {cfg.width}x{cfg.height} RGB8@{cfg.fps}" + (
                f" + depth {cfg.depth_width}x{cfg.depth_height} Z16@{cfg.fps}" if cfg.depth else ""
            )
            raise CameraModeError(str(self), requested, self._offered_modes())
        self._rs_config = rc
        self.status = DeviceStatus.CONFIGURED

    def _offered_modes(self) -> list[str]:
        devices = [self._injected] if self._injected is not None else list(self._ctx.query_devices())
        out: set[str] = set()
        for dev in devices:
            for sensor in dev.query_sensors():
                for p in sensor.get_stream_profiles():
                    if p.is_video_stream_profile():
                        v = p.as_video_stream_profile()
                        fmt = str(p.format()).rsplit(".", 1)[-1].upper()
                        out.add(f"{p.stream_name().lower()} {v.width()}x{v.height()} {fmt}@{p.fps()}")
        return sorted(out)

    def start(self) -> None:
        """Start the pipeline and the acquisition thread."""
        self._require(DeviceStatus.CONFIGURED)
        rs = self._rs
        try:
            profile = self._pipe.start(self._rs_config)
        except RuntimeError as exc:
            raise DeviceConnectionError(f"{self}: pipeline did not start ({exc})") from None
        device = profile.get_device()
        if self.config.playback_path is None and self.config.global_time:
            self.global_time_sensors = _enable_global_time(rs, device)
        color = profile.get_stream(rs.stream.color).as_video_stream_profile()
        self.width, self.height, self.fps = color.width(), color.height(), float(color.fps())
        intr = color.get_intrinsics()
        self.intrinsics = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])
        self._distortion = [float(c) for c in intr.coeffs]
        self._depth_scale_m = _depth_units(rs, profile)
        aligned = self._depth_scale_m is not None and self.config.align_depth
        self._align = rs.align(rs.stream.color) if aligned else None  # kept: it caches its tables
        self._start_capture("realsense", self.end_of_file)

    def stop(self) -> None:
        """Stop acquisition and the pipeline (which finishes a ``.bag`` being recorded)."""
        if self.status is not DeviceStatus.RUNNING:
            return
        self._join_capture()
        try:
            self._pipe.stop()
        except RuntimeError:
            pass  # already stopped by the SDK (end of a playback file)
        self.status = DeviceStatus.CONFIGURED

    def close(self) -> None:
        """Release the pipeline and context; safe to call more than once."""
        self.stop()
        self._pipe = self._rs_config = self._ctx = None
        self.status = DeviceStatus.CLOSED

    def wait_end_of_file(self, timeout_s: float | None = None) -> bool:
        """Block until a playback file has been read to its end; True if it was."""
        return self.end_of_file.wait(timeout_s)

    # ------------------------------------------------------------------ acquisition
    def _run(self) -> None:
        rs = self._rs
        slice_ms = min(100, int(self.config.timeout_s * 1000))  # short waits keep stop() prompt
        playback = self.config.playback_path is not None
        waited_ms, stalled = 0, False
        try:
            while not self._stop.is_set():
                ok, frames = self._pipe.try_wait_for_frames(slice_ms)
                if not ok:
                    waited_ms += slice_ms
                    if waited_ms < self.config.timeout_s * 1000:
                        continue
                    if playback:
                        self._event("end_of_file", f"{self.config.playback_path}")
                        self.end_of_file.set()
                        return
                    if not stalled:
                        self._event("timeout", f"no frame within {self.config.timeout_s} s")
                        stalled = True
                    continue
                waited_ms, stalled = 0, False
                self._handle(rs, frames, time.monotonic_ns())
        except Exception as exc:  # noqa: BLE001 - report, never die silently on the SDK thread
            self.error = exc
            self._event("error", f"{type(exc).__name__}: {exc}")

    def _handle(self, rs: Any, frames: Any, t_host_ns: int) -> None:
        color = frames.get_color_frame()
        if not color:
            return
        counter = _meta(rs, color, "frame_counter")
        if counter is None:
            counter = int(color.get_frame_number())
        meta: dict[str, Any] = {"frame_counter": counter, "K": self.intrinsics, "D": self._distortion}
        t_device_ns = self._timestamps(rs, color, meta)
        self._count_seq(
            counter,
            t_device_ns=t_device_ns,
            t_host_ns=t_host_ns,
            gap_label="counter",
            reset_label="frame counter",
        )
        image = np.array(np.asanyarray(color.get_data()), copy=True)  # the SDK recycles frame memory
        if self._depth_scale_m is not None:
            self._add_depth(rs, frames, meta)
        self.frames_received += 1
        self._emit(
            ImageSample(t_device_ns=t_device_ns, t_host_ns=t_host_ns, seq=counter, image=image, meta=meta)
        )

    def _add_depth(self, rs: Any, frames: Any, meta: dict[str, Any]) -> None:
        raw = frames.get_depth_frame()
        if not raw:
            return
        units = float(raw.get_units())  # what rs.align reckons with
        if self._align is not None:
            if units <= 0:
                why = "(a software device's cannot, in pyrealsense2 2.54): use align_depth=False"
                raise DriverError(f"{self}: rs.align needs depth frames with depth units {why}")
            aligned = self._align.process(frames).get_depth_frame()
            meta["depth"] = depth_to_mm(np.asanyarray(aligned.get_data()), units)
            meta["depth_scale_m"] = 0.001
        else:
            units = units or (self._depth_scale_m or 0.0)  # a software device's frames: the sensor's
            meta["depth"] = np.array(np.asanyarray(raw.get_data()), copy=True)
            meta["depth_scale_m"] = units
        meta["depth_units_m"], meta["depth_aligned"] = units, self._align is not None
        counter = _meta(rs, raw, "frame_counter")
        meta["depth_frame_counter"] = int(raw.get_frame_number()) if counter is None else counter
        meta["depth_t_device_ns"] = _device_ns(rs, raw, self._depth_unwrap)

    def _timestamps(self, rs: Any, frame: Any, meta: dict[str, Any]) -> int:
        ts_ms = float(frame.get_timestamp())
        domain = frame.get_frame_timestamp_domain()
        meta["timestamp_ms"] = ts_ms
        meta["timestamp_domain"] = domain.name
        hw_us = _meta(rs, frame, "frame_timestamp")
        for key, field_name in (
            ("sensor_timestamp_us", "sensor_timestamp"),
            ("time_of_arrival_ms", "time_of_arrival"),
            ("backend_timestamp_ms", "backend_timestamp"),
        ):
            value = _meta(rs, frame, field_name)
            if value is not None:
                meta[key] = value
        if domain == rs.timestamp_domain.global_time:
            meta["global_timestamp_ns"] = round(ts_ms * 1e6)
        if hw_us is not None:
            meta["hw_timestamp_us"] = hw_us
        return _device_ns(rs, frame, self._unwrap)


def depth_to_mm(raw: np.ndarray, units_m: float) -> np.ndarray:
    """Z16 in ``units_m`` metres to uint16 mm: round half up, 0 (no depth) stays 0, clipped to 65535."""
    mm = np.floor(raw.astype(np.float32) * np.float32(units_m * 1000.0) + np.float32(0.5))
    return np.minimum(mm, 65535.0).astype(np.uint16)


def _device_ns(rs: Any, frame: Any, unwrap: HardwareClockUnwrapper) -> int:
    """The frame's device time: the hardware timestamp (µs, unwrapped) × 1000; without metadata (a
    kernel without the RealSense metadata patch) the SDK time is all there is."""
    hw_us = _meta(rs, frame, "frame_timestamp")
    return unwrap(hw_us) * 1000 if hw_us is not None else round(float(frame.get_timestamp()) * 1e6)


def _enable_global_time(rs: Any, device: Any) -> list[str]:
    """Set ``global_time_enabled`` = 1 on each sensor of ``device`` that has it; their names."""
    done: list[str] = []
    for sensor in device.query_sensors():
        if sensor.supports(rs.option.global_time_enabled) and not sensor.is_option_read_only(
            rs.option.global_time_enabled
        ):
            sensor.set_option(rs.option.global_time_enabled, 1)
            done.append(_info(rs, sensor, rs.camera_info.name) or "sensor")
    return done


def _depth_units(rs: Any, profile: Any) -> float | None:
    """Depth unit (m) if ``profile`` streams depth; by option: a recorder's sensors aren't depth_sensors."""
    if not any(s.stream_type() == rs.stream.depth for s in profile.get_streams()):
        return None
    sensors = profile.get_device().query_sensors()
    units = [s.get_option(rs.option.depth_units) for s in sensors if s.supports(rs.option.depth_units)]
    return float(units[0]) if units else 0.0


def _meta(rs: Any, frame: Any, name: str) -> int | None:
    key = getattr(rs.frame_metadata_value, name)
    return int(frame.get_frame_metadata(key)) if frame.supports_frame_metadata(key) else None


def _info(rs: Any, obj: Any, key: Any) -> str | None:
    return str(obj.get_info(key)) if obj.supports(key) else None


def _version_tuple(version: str) -> tuple[int, ...]:
    parts = []
    for p in version.split(".")[:2]:
        if not p.isdigit():
            return (0,)
        parts.append(int(p))
    return tuple(parts)
