"""ROS 2 message definitions used in session files, and converters from driver samples.

Standard types wherever one fits (Foxglove renders them, ROS 2 replays them); our own
``surgebench_msgs`` types only for arm FSM and flags, commands, events and clock pairs.
Schemas are the ``ros2msg`` text that mcap-ros2-support expects: the main definition followed by
each dependency after a ``====`` line and ``MSG: pkg/Type``.
"""

from __future__ import annotations

import math
from typing import Any

from drivers.base import ArmStateSample, CommandRecord, DeviceEvent, PressureSample, WrenchSample

_BASE: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/Wrench": "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque",
    "geometry_msgs/WrenchStamped": "std_msgs/Header header\ngeometry_msgs/Wrench wrench",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\ngeometry_msgs/Pose pose",
    "geometry_msgs/Transform": "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation",
    "geometry_msgs/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform"
    ),
    "geometry_msgs/Vector3Stamped": "std_msgs/Header header\ngeometry_msgs/Vector3 vector",
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms",
    "sensor_msgs/JointState": (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort"
    ),
    "sensor_msgs/FluidPressure": "std_msgs/Header header\nfloat64 fluid_pressure\nfloat64 variance",
    "sensor_msgs/Image": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
        "uint32 step\nuint8[] data"
    ),
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "sensor_msgs/RegionOfInterest": (
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify"
    ),
    "sensor_msgs/CameraInfo": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\n"
        "float64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\n"
        "sensor_msgs/RegionOfInterest roi"
    ),
    # --- our own, only where no standard type fits
    "surgebench_msgs/ArmState": (
        "# Elfin controller state as polled; pose in mm and deg (base frame), joints in deg\n"
        "std_msgs/Header header\nint32 fsm\nbool moving\nbool error\nbool estop\nint32 error_code\n"
        "float64[6] pose\nfloat64[] joints_deg"
    ),
    "surgebench_msgs/Command": (
        "# A command as it left the host; args as text\nstd_msgs/Header header\nstring device\n"
        "string command\nstring[] args"
    ),
    "surgebench_msgs/Event": (
        "# Session event: phase boundaries (kind=phase, detail=rest|push|lock|release|...), faults, gaps\n"
        "std_msgs/Header header\nstring source\nstring kind\nstring detail"
    ),
    "surgebench_msgs/ClockPair": (
        "# One (device time, host receive time) pair and the current fit host = offset + (1+drift)*device\n"
        "std_msgs/Header header\nstring device\nint64 t_device_ns\nint64 t_host_ns\nint64 seq\n"
        "float64 offset_ns\nfloat64 drift\nfloat64 residual_ns"
    ),
}


def _deps(name: str, seen: list[str]) -> None:
    for line in _BASE[name].splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        ftype = line.split()[0].split("[")[0]
        if "/" in ftype and ftype not in seen:
            seen.append(ftype)
            _deps(ftype, seen)


def msgdef(name: str) -> str:
    """Full ``ros2msg`` schema text for ``pkg/msg/Type`` (or ``pkg/Type``), dependencies included."""
    short = name.replace("/msg/", "/")
    if short not in _BASE:
        raise KeyError(f"no message definition for {name!r}")
    seen: list[str] = []
    _deps(short, seen)
    parts = [_BASE[short]]
    for dep in seen:
        parts.append("=" * 80 + f"\nMSG: {dep}\n{_BASE[dep]}")
    return "\n".join(parts) + "\n"


def stamp(t_ns: int) -> dict[str, int]:
    """A builtin_interfaces/Time from ns."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nsec}


def header(t_ns: int, frame_id: str = "") -> dict[str, Any]:
    """A std_msgs/Header stamped with ``t_ns`` (capture time on the session's host timeline)."""
    return {"stamp": stamp(t_ns), "frame_id": frame_id}


def euler_deg_to_quat(rx: float, ry: float, rz: float) -> dict[str, float]:
    """Extrinsic XYZ Euler angles (deg) to a quaternion dict (x, y, z, w)."""
    hx, hy, hz = (math.radians(a) / 2 for a in (rx, ry, rz))
    cx, sx, cy, sy, cz, sz = math.cos(hx), math.sin(hx), math.cos(hy), math.sin(hy), math.cos(hz), math.sin(hz)
    return {
        "w": cz * cy * cx + sz * sy * sx,
        "x": cz * cy * sx - sz * sy * cx,
        "y": cz * sy * cx + sz * cy * sx,
        "z": sz * cy * cx - cz * sy * sx,
    }


def wrench_msg(s: WrenchSample, t_ns: int, frame_id: str = "ft_sensor") -> dict[str, Any]:
    fx, fy, fz = s.force_n
    tx, ty, tz = s.torque_nm
    return {
        "header": header(t_ns, frame_id),
        "wrench": {"force": {"x": fx, "y": fy, "z": fz}, "torque": {"x": tx, "y": ty, "z": tz}},
    }


def pressure_msg(s: PressureSample, t_ns: int) -> dict[str, Any]:
    """FluidPressure in Pa (ROS convention), from a sample in bar."""
    return {"header": header(t_ns, "regulator"), "fluid_pressure": s.pressure_bar * 1e5, "variance": 0.0}


def arm_state_msg(s: ArmStateSample, t_ns: int) -> dict[str, Any]:
    return {
        "header": header(t_ns, "base"),
        "fsm": int(s.fsm),
        "moving": bool(s.moving),
        "error": bool(s.error),
        "estop": bool(s.estop),
        "error_code": int(s.error_code),
        "pose": [float(v) for v in s.pose],
        "joints_deg": [float(v) for v in s.joints_deg],
    }


def joint_state_msg(s: ArmStateSample, t_ns: int) -> dict[str, Any]:
    names = [f"joint{i + 1}" for i in range(len(s.joints_deg))]
    return {
        "header": header(t_ns, "base"),
        "name": names,
        "position": [math.radians(v) for v in s.joints_deg],
        "velocity": [],
        "effort": [],
    }


def pose_msg(s: ArmStateSample, t_ns: int) -> dict[str, Any]:
    x, y, z, rx, ry, rz = s.pose
    return {
        "header": header(t_ns, "base"),
        "pose": {"position": {"x": x / 1000.0, "y": y / 1000.0, "z": z / 1000.0},
                 "orientation": euler_deg_to_quat(rx, ry, rz)},
    }


def transform_msg(parent: str, child: str, t_ns: int, translation_m: Any, rotation: dict[str, float]
                  ) -> dict[str, Any]:
    """A geometry_msgs/TransformStamped: ``child``'s pose in ``parent`` (m, quaternion x y z w)."""
    x, y, z = (float(v) for v in translation_m)
    return {"header": header(t_ns, parent), "child_frame_id": child,
            "transform": {"translation": {"x": x, "y": y, "z": z}, "rotation": rotation}}


def matrix_to_quat(rot: Any) -> dict[str, float]:
    """A 3×3 rotation matrix to a unit quaternion dict (x, y, z, w); Shepperd's method, stable near 180°."""
    m = [[float(rot[i][j]) for j in range(3)] for i in range(3)]
    tr = m[0][0] + m[1][1] + m[2][2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = s / 4, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s
    elif m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = math.sqrt(1.0 + m[0][0] - m[1][1] - m[2][2]) * 2
        w, x, y, z = (m[2][1] - m[1][2]) / s, s / 4, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s
    elif m[1][1] > m[2][2]:
        s = math.sqrt(1.0 + m[1][1] - m[0][0] - m[2][2]) * 2
        w, x, y, z = (m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, s / 4, (m[1][2] + m[2][1]) / s
    else:
        s = math.sqrt(1.0 + m[2][2] - m[0][0] - m[1][1]) * 2
        w, x, y, z = (m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, s / 4
    sign = -1.0 if w < 0 else 1.0  # q and -q are one rotation: keep w >= 0
    return {"x": sign * x, "y": sign * y, "z": sign * z, "w": sign * w}


def flange_tf_msg(s: ArmStateSample, t_ns: int) -> dict[str, Any]:
    """tf2_msgs/TFMessage with the flange in the arm base frame (the same pose as ``pose_msg``)."""
    x, y, z, rx, ry, rz = s.pose
    tf = transform_msg("base", "flange", t_ns, (x / 1000.0, y / 1000.0, z / 1000.0), euler_deg_to_quat(rx, ry, rz))
    return {"transforms": [tf]}


def command_msg(s: CommandRecord, device: str, t_ns: int) -> dict[str, Any]:
    return {"header": header(t_ns), "device": device, "command": s.command, "args": [str(a) for a in s.args]}


def event_msg(source: str, kind: str, detail: str, t_ns: int) -> dict[str, Any]:
    return {"header": header(t_ns), "source": source, "kind": kind, "detail": detail}


def event_from_sample(s: DeviceEvent, device: str, t_ns: int) -> dict[str, Any]:
    return event_msg(device, s.kind, s.detail, t_ns)


def camera_info_msg(width: int, height: int, k: Any, t_ns: int, frame_id: str = "camera",
                    distortion: list[float] | None = None) -> dict[str, Any]:
    """CameraInfo from a 3×3 K (px); plumb_bob with the given (or zero) distortion."""
    kk = [float(v) for v in (k.ravel() if hasattr(k, "ravel") else k)]
    p = [kk[0], kk[1], kk[2], 0.0, kk[3], kk[4], kk[5], 0.0, kk[6], kk[7], kk[8], 0.0]
    return {
        "header": header(t_ns, frame_id),
        "height": height,
        "width": width,
        "distortion_model": "plumb_bob",
        "d": list(distortion or [0.0] * 5),
        "k": kk,
        "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
        "p": p,
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


def image_msg(image: Any, t_ns: int, frame_id: str = "camera") -> dict[str, Any]:
    """sensor_msgs/Image rgb8 from an (H, W, 3) uint8 array."""
    h, w = image.shape[:2]
    return {
        "header": header(t_ns, frame_id),
        "height": h,
        "width": w,
        "encoding": "rgb8",
        "is_bigendian": 0,
        "step": w * 3,
        "data": image.tobytes() if hasattr(image, "tobytes") else bytes(image),
    }


#: Message type of each topic suffix the recorder writes.
TOPIC_TYPES: dict[str, str] = {
    "wrench": "geometry_msgs/msg/WrenchStamped",
    "color": "sensor_msgs/msg/Image",
    "color/compressed": "sensor_msgs/msg/CompressedImage",
    "info": "sensor_msgs/msg/CameraInfo", "depth/info": "sensor_msgs/msg/CameraInfo",
    "depth": "sensor_msgs/msg/Image", "depth/compressed": "sensor_msgs/msg/CompressedImage",  # 16UC1 mm, PNG
    "state": "surgebench_msgs/msg/ArmState",
    "joints": "sensor_msgs/msg/JointState",
    "pose": "geometry_msgs/msg/PoseStamped",
    "pressure": "sensor_msgs/msg/FluidPressure", "setpoint": "sensor_msgs/msg/FluidPressure",
    "command": "surgebench_msgs/msg/Command",
    "events": "surgebench_msgs/msg/Event",
    "clock": "surgebench_msgs/msg/ClockPair",
    "tf": "tf2_msgs/msg/TFMessage", "force": "geometry_msgs/msg/Vector3Stamped",  # frames; the live estimate
}


def is_depth_topic(topic: str) -> bool:
    """A camera's depth frames (``<camera>/depth`` raw or ``<camera>/depth/compressed`` PNG; not ``depth/info``).

    >>> is_depth_topic("/camera/depth/compressed"), is_depth_topic("/camera/depth/info")
    (True, False)
    """
    return topic.endswith(("/depth", "/depth/compressed"))
