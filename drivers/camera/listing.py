"""Which cameras are attached, per backend, with the modes each offers (``rig camera list``).

RealSense and OAK are asked through their SDKs (imported only here, when listing); V4L2 nodes are
asked directly with the V4L2 ioctls (``VIDIOC_QUERYCAP``, ``VIDIOC_ENUM_FMT``,
``VIDIOC_ENUM_FRAMESIZES``, ``VIDIOC_ENUM_FRAMEINTERVALS``) because OpenCV cannot enumerate modes.
A backend that fails is reported with its error, never hides the others.
"""

from __future__ import annotations

import fcntl
import glob
import os
import struct
from dataclasses import dataclass, field
from typing import Any

BACKENDS: tuple[str, ...] = ("realsense", "v4l2", "oak")


@dataclass(frozen=True, kw_only=True)
class CameraMode:
    """One stream mode: size in px, rate in frames/s, pixel format as the backend names it."""

    width: int
    height: int
    fps: float
    format: str
    stream: str = "color"

    def __str__(self) -> str:
        return f"{self.stream} {self.width}x{self.height} {self.format}@{self.fps:g}"


@dataclass(frozen=True, kw_only=True)
class CameraInfo:
    """An attached camera: backend, the id to pass as ``--device``, a name, its modes."""

    backend: str
    id: str
    name: str
    modes: tuple[CameraMode, ...] = ()
    detail: str = ""


@dataclass(frozen=True, kw_only=True)
class BackendReport:
    """What one backend found, or why it could not look."""

    backend: str
    cameras: tuple[CameraInfo, ...] = ()
    error: str = ""
    notes: tuple[str, ...] = field(default_factory=tuple)


# --------------------------------------------------------------------------- RealSense


def list_realsense(ctx: Any = None) -> BackendReport:
    """RealSense devices in ``ctx`` (default: a fresh context) with their colour and depth modes."""
    try:
        import pyrealsense2 as rs

        from drivers.camera.realsense import SDK_L515_REMOVED, _version_tuple, sdk_version
    except ImportError as exc:
        return BackendReport(backend="realsense", error=f"pyrealsense2 not importable ({exc})")
    version = sdk_version()
    notes = [f"pyrealsense2 {version}"]
    if _version_tuple(version) >= SDK_L515_REMOVED:
        notes.append("this SDK has no L515 support (removed in 2.55.1)")
    cams = []
    for dev in (ctx or rs.context()).query_devices():

        def info(key: Any, dev: Any = dev) -> str:
            return str(dev.get_info(key)).splitlines()[-1] if dev.supports(key) else ""

        modes = set()
        for sensor in dev.query_sensors():
            for p in sensor.get_stream_profiles():
                if p.is_video_stream_profile() and p.stream_type() in (rs.stream.color, rs.stream.depth):
                    v = p.as_video_stream_profile()
                    modes.add(
                        CameraMode(
                            width=v.width(),
                            height=v.height(),
                            fps=float(p.fps()),
                            format=str(p.format()).rsplit(".", 1)[-1].upper(),
                            stream=p.stream_name().lower(),
                        )
                    )
        detail = " ".join(
            x
            for x in (
                info(rs.camera_info.product_line),
                f"fw {info(rs.camera_info.firmware_version)}"
                if info(rs.camera_info.firmware_version)
                else "",
                f"USB {info(rs.camera_info.usb_type_descriptor)}"
                if info(rs.camera_info.usb_type_descriptor)
                else "",
            )
            if x
        )
        cams.append(
            CameraInfo(
                backend="realsense",
                id=info(rs.camera_info.serial_number),
                name=info(rs.camera_info.name),
                detail=detail,
                modes=tuple(sorted(modes, key=lambda m: (m.stream, -m.width, -m.height, -m.fps))),
            )
        )
    return BackendReport(backend="realsense", cameras=tuple(cams), notes=tuple(notes))


# --------------------------------------------------------------------------- V4L2 (ioctl)


def _ioc(direction: int, nr: int, size: int) -> int:
    return (direction << 30) | (size << 16) | (ord("V") << 8) | nr


_CAP = struct.Struct("16s32s32sIII3I")  # struct v4l2_capability
_FMTDESC = struct.Struct("III32sII3I")  # struct v4l2_fmtdesc
_FRMSIZE = struct.Struct("III6I2I")  # struct v4l2_frmsizeenum
_FRMIVAL = struct.Struct("IIIII6I2I")  # struct v4l2_frmivalenum
VIDIOC_QUERYCAP = _ioc(2, 0, _CAP.size)
VIDIOC_ENUM_FMT = _ioc(3, 2, _FMTDESC.size)
VIDIOC_ENUM_FRAMESIZES = _ioc(3, 74, _FRMSIZE.size)
VIDIOC_ENUM_FRAMEINTERVALS = _ioc(3, 75, _FRMIVAL.size)
_BUF_TYPE_VIDEO_CAPTURE = 1
_CAP_VIDEO_CAPTURE, _CAP_DEVICE_CAPS = 0x1, 0x80000000
_DISCRETE = 1


def fourcc_name(code: int) -> str:
    """A V4L2 pixel format code as its four characters (``0x47504A4D`` → ``"MJPG"``)."""
    return "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4)).strip()


def _enum(fd: int, request: int, layout: struct.Struct, *head: int) -> list[tuple[int, ...]]:
    """Call an ENUM ioctl with index 0, 1, ... (the leading u32 fields set to ``index, *head``)."""
    out = []
    for index in range(256):
        buf = bytearray(layout.size)
        struct.pack_into(f"{1 + len(head)}I", buf, 0, index, *head)
        try:
            fcntl.ioctl(fd, request, buf, True)
        except OSError:
            break  # EINVAL: past the last entry
        out.append(layout.unpack(bytes(buf)))
    return out


def v4l2_modes(fd: int) -> list[CameraMode]:
    """Discrete capture modes of an open V4L2 node (stepwise/continuous sizes give their maximum)."""
    modes = []
    for fmt in _enum(fd, VIDIOC_ENUM_FMT, _FMTDESC, _BUF_TYPE_VIDEO_CAPTURE):
        pixfmt = fmt[4]
        for size in _enum(fd, VIDIOC_ENUM_FRAMESIZES, _FRMSIZE, pixfmt):
            kind = size[2]
            w, h = (size[3], size[4]) if kind == _DISCRETE else (size[4], size[7])
            for ival in _enum(fd, VIDIOC_ENUM_FRAMEINTERVALS, _FRMIVAL, pixfmt, w, h):
                num, den = ival[5], ival[6]  # discrete fract, or the stepwise minimum interval
                if num:
                    modes.append(
                        CameraMode(width=w, height=h, fps=round(den / num, 3), format=fourcc_name(pixfmt))
                    )
    return modes


def list_v4l2(pattern: str = "/dev/video*") -> BackendReport:
    """V4L2 capture nodes matching ``pattern`` with their modes (metadata-only nodes are skipped)."""
    cams, notes = [], []
    for path in sorted(glob.glob(pattern), key=lambda p: (len(p), p)):
        try:
            fd = os.open(path, os.O_RDWR | os.O_NONBLOCK)
        except OSError as exc:
            notes.append(f"{path}: {exc.strerror}")
            continue
        try:
            buf = bytearray(_CAP.size)
            fcntl.ioctl(fd, VIDIOC_QUERYCAP, buf, True)
            _drv, card, bus, _ver, caps, dcaps, *_ = _CAP.unpack(bytes(buf))
            effective = dcaps if caps & _CAP_DEVICE_CAPS else caps
            if not effective & _CAP_VIDEO_CAPTURE:
                continue
            cams.append(
                CameraInfo(
                    backend="v4l2",
                    id=path,
                    name=card.rstrip(b"\0").decode(errors="replace"),
                    detail=bus.rstrip(b"\0").decode(errors="replace"),
                    modes=tuple(v4l2_modes(fd)),
                )
            )
        except OSError as exc:
            notes.append(f"{path}: not a V4L2 device ({exc.strerror})")
        finally:
            os.close(fd)
    return BackendReport(backend="v4l2", cameras=tuple(cams), notes=tuple(notes))


# --------------------------------------------------------------------------- OAK


def list_oak(*, probe_modes: bool = True) -> BackendReport:
    """OAK devices depthai can see; with ``probe_modes`` each is opened to read its sensors' modes."""
    try:
        import depthai as dai
    except ImportError as exc:
        return BackendReport(backend="oak", error=f"depthai not importable ({exc})")
    cams, notes = [], []
    for info in dai.Device.getAllAvailableDevices():
        modes: list[CameraMode] = []
        detail = f"{info.protocol.name} {info.state.name}"
        if probe_modes:
            try:
                with dai.Device(info) as dev:
                    for feat in dev.getConnectedCameraFeatures():
                        for c in feat.configs:
                            modes.append(
                                CameraMode(
                                    width=c.width,
                                    height=c.height,
                                    fps=float(c.maxFps),
                                    format=str(c.type).rsplit(".", 1)[-1],
                                    stream=f"{feat.socket.name} {feat.sensorName}",
                                )
                            )
            except RuntimeError as exc:
                notes.append(f"{info.getDeviceId()}: could not open to read modes ({exc})")
        cams.append(
            CameraInfo(
                backend="oak", id=info.getDeviceId(), name=info.name, detail=detail, modes=tuple(modes)
            )
        )
    return BackendReport(backend="oak", cameras=tuple(cams), notes=tuple(notes))


# --------------------------------------------------------------------------- all


def list_cameras(
    backends: tuple[str, ...] = BACKENDS, *, probe_oak_modes: bool = True
) -> list[BackendReport]:
    """One report per backend, in ``backends`` order; a failing backend reports its error."""
    unknown = set(backends) - set(BACKENDS)
    if unknown:
        raise ValueError(f"backends must be among {BACKENDS}, got {sorted(unknown)}")
    listers = {
        "realsense": list_realsense,
        "v4l2": list_v4l2,
        "oak": lambda: list_oak(probe_modes=probe_oak_modes),
    }
    reports = []
    for name in backends:
        try:
            reports.append(listers[name]())
        except Exception as exc:  # noqa: BLE001 - one broken SDK must not hide the other backends
            reports.append(BackendReport(backend=name, error=f"{type(exc).__name__}: {exc}"))
    return reports


def format_reports(reports: list[BackendReport]) -> str:
    """Human-readable listing, one block per backend."""
    lines = []
    for rep in reports:
        head = f"{rep.backend}: " + (
            f"error: {rep.error}"
            if rep.error
            else f"{len(rep.cameras)} camera(s)"
            if rep.cameras
            else "none attached"
        )
        lines.append(head + (f"  [{'; '.join(rep.notes)}]" if rep.notes else ""))
        for cam in rep.cameras:
            lines.append(f"  {cam.id}  {cam.name}" + (f"  ({cam.detail})" if cam.detail else ""))
            for mode in cam.modes:
                lines.append(f"    {mode}")
    return "\n".join(lines)
