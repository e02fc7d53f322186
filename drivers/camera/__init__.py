"""Cameras: Intel RealSense L515, V4L2 through OpenCV, Luxonis OAK, and the listing of attached ones."""

from drivers.camera.common import (
    ThreadedCamera,
)
from drivers.camera.listing import (
    BackendReport,
    CameraInfo,
    CameraMode,
    format_reports,
    fourcc_name,
    list_cameras,
    list_oak,
    list_realsense,
    list_v4l2,
    v4l2_modes,
)
from drivers.camera.oak import (
    OakCamera,
    OakConfig,
    build_pipeline,
    depthai_version,
    td_ns,
)
from drivers.camera.realsense import (
    CameraModeError,
    HardwareClockUnwrapper,
    RealSenseCamera,
    RealSenseConfig,
    sdk_version,
)
from drivers.camera.v4l2 import (
    V4L2Camera,
    V4L2Config,
    V4L2ModeError,
    fix_select_timeout,
    frames_missing,
)

__all__ = [
    "ThreadedCamera",
    "CameraMode",
    "CameraInfo",
    "BackendReport",
    "list_realsense",
    "fourcc_name",
    "v4l2_modes",
    "list_v4l2",
    "list_oak",
    "list_cameras",
    "format_reports",
    "depthai_version",
    "td_ns",
    "OakConfig",
    "build_pipeline",
    "OakCamera",
    "sdk_version",
    "CameraModeError",
    "RealSenseConfig",
    "HardwareClockUnwrapper",
    "RealSenseCamera",
    "fix_select_timeout",
    "frames_missing",
    "V4L2ModeError",
    "V4L2Config",
    "V4L2Camera",
]
