"""Camera listing: RealSense through a software device in a real SDK context, V4L2 ioctl layout."""

from __future__ import annotations

import pytest

from drivers.camera.listing import (
    VIDIOC_ENUM_FMT,
    VIDIOC_ENUM_FRAMEINTERVALS,
    VIDIOC_ENUM_FRAMESIZES,
    VIDIOC_QUERYCAP,
    CameraMode,
    format_reports,
    fourcc_name,
    list_cameras,
    list_realsense,
    list_v4l2,
)


def test_v4l2_ioctl_numbers_match_videodev2_h():
    # values of the kernel's videodev2.h on x86-64 / arm64
    assert VIDIOC_QUERYCAP == 0x80685600
    assert VIDIOC_ENUM_FMT == 0xC0405602
    assert VIDIOC_ENUM_FRAMESIZES == 0xC02C564A
    assert VIDIOC_ENUM_FRAMEINTERVALS == 0xC034564B
    assert fourcc_name(0x47504A4D) == "MJPG" and fourcc_name(0x56595559) == "YUYV"


def test_realsense_software_device_is_listed_with_its_modes():
    rs = pytest.importorskip("pyrealsense2")
    from tests.drivers.camera.test_camera_realsense import SoftwareL515

    sw = SoftwareL515(depth=True)
    ctx = rs.context()
    sw.device.add_to(ctx)
    rep = list_realsense(ctx)
    assert not rep.error and rep.notes[0].startswith("pyrealsense2 2.54.2")
    (cam,) = rep.cameras
    assert (cam.id, cam.name) == ("f0000001", "Intel RealSense L515")
    assert [str(m) for m in cam.modes] == ["color 960x540 RGB8@30", "depth 320x240 Z16@30"]


def test_listing_this_machine_reports_every_backend(tmp_path):
    reports = list_cameras(probe_oak_modes=False)
    assert [r.backend for r in reports] == ["realsense", "v4l2", "oak"]
    assert all(not r.error for r in reports), [r.error for r in reports]
    text = format_reports(reports)
    assert text.splitlines()[0].startswith("realsense: ")
    assert list_v4l2(str(tmp_path / "video*")).cameras == ()


def test_unknown_backend_is_refused():
    with pytest.raises(ValueError, match=r"backends must be among .* got \['gige'\]"):
        list_cameras(("gige",))


def test_mode_text():
    assert str(CameraMode(width=1920, height=1080, fps=30.0, format="RGB8")) == "color 1920x1080 RGB8@30"
