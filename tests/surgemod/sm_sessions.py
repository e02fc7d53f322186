"""Test helpers: write MCAP sessions like the recorder's (stock mcap_ros2 writer) and lossless videos."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

_SEP = "=" * 80
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id"
IMAGE_DEF = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n"
    f"{_SEP}\n{_HEADER}\n{_SEP}\n{_TIME}\n"
)
COMPRESSED_DEF = f"std_msgs/Header header\nstring format\nuint8[] data\n{_SEP}\n{_HEADER}\n{_SEP}\n{_TIME}\n"
EVENT_DEF = f"builtin_interfaces/Time stamp\nstring kind\nstring detail\n{_SEP}\n{_TIME}\n"
WRENCH_DEF = (
    "std_msgs/Header header\ngeometry_msgs/Wrench wrench\n"
    f"{_SEP}\n{_HEADER}\n{_SEP}\n{_TIME}\n{_SEP}\nMSG: geometry_msgs/Wrench\n"
    "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n"
    f"{_SEP}\nMSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
)


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": int(t_ns // 1_000_000_000), "nanosec": int(t_ns % 1_000_000_000)}


def write_session(
    path: Path,
    frames: np.ndarray | None,
    t_ns: np.ndarray | None,
    *,
    events: list[tuple[int, str, str]] = (),  # type: ignore[assignment]
    compressed: bool = False,
    wrench_ns: np.ndarray | None = None,
    recv_latency_ns: int = 2_000_000,
    chunk_size: int = 1024 * 1024,
) -> Path:
    """Write an MCAP like the recorder's: camera frames (header stamp = capture time), events, wrenches."""
    from mcap_ros2.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        if frames is not None and t_ns is not None:
            if compressed:
                schema = w.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED_DEF)
                for i, (fr, t) in enumerate(zip(frames, t_ns, strict=True)):
                    ok, png = cv2.imencode(".png", cv2.cvtColor(fr, cv2.COLOR_RGB2BGR))
                    assert ok
                    msg = {
                        "header": {"stamp": _stamp(t), "frame_id": "cam"},
                        "format": "png",
                        "data": png.tobytes(),
                    }
                    w.write_message(
                        "/camera/color/compressed",
                        schema,
                        msg,
                        log_time=int(t) + recv_latency_ns,
                        publish_time=int(t),
                        sequence=i,
                    )
            else:
                schema = w.register_msgdef("sensor_msgs/msg/Image", IMAGE_DEF)
                for i, (fr, t) in enumerate(zip(frames, t_ns, strict=True)):
                    h, wd = fr.shape[:2]
                    msg = {
                        "header": {"stamp": _stamp(t), "frame_id": "cam"},
                        "height": h,
                        "width": wd,
                        "encoding": "rgb8",
                        "is_bigendian": 0,
                        "step": wd * 3,
                        "data": np.ascontiguousarray(fr).tobytes(),
                    }
                    w.write_message(
                        "/camera/color",
                        schema,
                        msg,
                        log_time=int(t) + recv_latency_ns,
                        publish_time=int(t),
                        sequence=i,
                    )
        if events:
            schema = w.register_msgdef("surgebench_msgs/msg/Event", EVENT_DEF)
            for t, kind, detail in events:
                w.write_message(
                    "/session/events",
                    schema,
                    {"stamp": _stamp(t), "kind": kind, "detail": detail},
                    log_time=int(t),
                    publish_time=int(t),
                )
        if wrench_ns is not None:
            schema = w.register_msgdef("geometry_msgs/msg/WrenchStamped", WRENCH_DEF)
            for t in wrench_ns:
                msg = {
                    "header": {"stamp": _stamp(t), "frame_id": "ft"},
                    "wrench": {
                        "force": {"x": 0.0, "y": 0.0, "z": 1.0},
                        "torque": {"x": 0.0, "y": 0.0, "z": 0.0},
                    },
                }
                w.write_message("/ft/wrench", schema, msg, log_time=int(t), publish_time=int(t))
        w.finish()
    return path


def write_video(path: Path, frames: np.ndarray, fps: float = 30.0) -> Path:
    """Lossless FFV1 .avi of RGB frames."""
    h, w = frames.shape[1:3]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (w, h))
    assert vw.isOpened()
    for fr in frames:
        vw.write(cv2.cvtColor(fr, cv2.COLOR_RGB2BGR))
    vw.release()
    return path
