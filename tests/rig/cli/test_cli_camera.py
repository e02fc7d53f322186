"""``rig camera``: list, and record from the sim backends and a video file, checked by reading back."""

from __future__ import annotations

import argparse

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from drivers.base import DriverError
from rig.cli import camera as cli_camera
from rig.errors import UserError


def run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="rig")
    cli_camera.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def count(path, topic: str) -> int:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    ids = [c.id for c in summary.channels.values() if c.topic == topic]
    return sum(summary.statistics.channel_message_counts.get(i, 0) for i in ids)


def test_list_prints_every_backend(capsys):
    assert run(["camera", "list", "--no-probe"]) == 0
    out = capsys.readouterr().out
    assert [line.split(":")[0] for line in out.splitlines() if not line.startswith(" ")] == [
        "realsense",
        "v4l2",
        "oak",
    ]


def test_record_a_video_file_through_v4l2_then_replay_it_as_jpeg(tmp_path, capsys):
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 30, (64, 48))
    rng = np.random.default_rng(0)
    for _ in range(6):
        writer.write(rng.integers(0, 256, (48, 64, 3), dtype=np.uint8))
    writer.release()

    out = tmp_path / "clip.mcap"
    assert (
        run(
            [
                "camera",
                "record",
                "--backend",
                "v4l2",
                "--device",
                str(video),
                "--seconds",
                "10",
                "--out",
                str(out),
                "--storage",
                "png",
            ]
        )
        == 0
    )
    assert "6/6 frames written (png), 0 dropped" in capsys.readouterr().out
    assert count(out, "/camera/color/compressed") == 6

    again = tmp_path / "again.mcap"
    assert (
        run(
            [
                "camera",
                "record",
                "--backend",
                "sim",
                "--replay",
                str(out),
                "--seconds",
                "10",
                "--out",
                str(again),
                "--storage",
                "jpeg",
                "--jpeg-quality",
                "80",
            ]
        )
        == 0
    )
    assert count(again, "/camera/color/compressed") == 6


def test_bad_options_are_user_errors(tmp_path):
    with pytest.raises(UserError, match=r"jpeg_quality must be an int in \[1, 100\], got 0"):
        run(
            [
                "camera",
                "record",
                "--backend",
                "sim",
                "--seconds",
                "1",
                "--out",
                str(tmp_path / "x.mcap"),
                "--storage",
                "jpeg",
                "--jpeg-quality",
                "0",
            ]
        )
    with pytest.raises(UserError, match=r"width/height must be one of"):
        run(
            [
                "camera",
                "record",
                "--backend",
                "realsense",
                "--width",
                "640",
                "--height",
                "480",
                "--seconds",
                "1",
                "--out",
                str(tmp_path / "x.mcap"),
            ]
        )


def test_missing_camera_is_a_driver_error(tmp_path):
    with pytest.raises(DriverError, match="cannot open"):
        run(
            [
                "camera",
                "record",
                "--backend",
                "v4l2",
                "--device",
                "/dev/video96",
                "--seconds",
                "1",
                "--out",
                str(tmp_path / "x.mcap"),
            ]
        )


def test_record_the_rendered_phantom(tmp_path, capsys):
    out = tmp_path / "sim.mcap"
    assert (
        run(
            [
                "camera",
                "record",
                "--backend",
                "sim",
                "--width",
                "160",
                "--height",
                "120",
                "--seconds",
                "1",
                "--out",
                str(out),
                "--storage",
                "jpeg",
            ]
        )
        == 0
    )
    frames = count(out, "/camera/color/compressed")
    assert frames > 0 and count(out, "/camera/info") == frames
    assert f"{frames}/{frames} frames written (jpeg), 0 dropped" in capsys.readouterr().out


def test_record_the_rendered_phantom_with_depth_as_png(tmp_path, capsys):
    from rig.session.reader import SessionReader

    out = tmp_path / "rgbd.mcap"
    argv = ["camera", "record", "--backend", "sim", "--width", "160", "--height", "120", "--seconds", "1",
            "--out", str(out), "--depth", "--depth-storage", "png"]  # fmt: skip
    assert run(argv) == 0
    frames = count(out, "/camera/color")
    assert frames > 0 and count(out, "/camera/depth/compressed") == frames == count(out, "/camera/depth/info")
    depth = [d for _, _, d in SessionReader(out).iter_depth("/camera/depth/compressed")]
    assert depth[0].shape == (120, 160) and depth[0].dtype == np.uint16 and depth[0].max() > 100  # mm
