"""Clip loaders: video files, MCAP sessions (Image and CompressedImage), phase and time selection."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sm_sessions import write_session, write_video

from surgemod.clip import Clip, load_clip, load_session, load_video
from surgemod.errors import InputFileError, NoCameraTopicError, SegmentError
from surgemod.session import read_session_index

T0 = 1_700_000_000_000_000_000  # an arbitrary host-clock epoch, ns


def _frames(n: int, hw: tuple[int, int] = (24, 32), seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, *hw, 3), dtype=np.uint8)


def _stamps(n: int, fps: float = 30.0, jitter_ns: int = 0, seed: int = 0) -> np.ndarray:
    j = np.random.default_rng(seed).integers(-jitter_ns, jitter_ns + 1, n) if jitter_ns else 0
    return (T0 + np.round(np.arange(n) * 1e9 / fps) + j).astype(np.int64)


def test_in_memory_clip_slicing_and_time_selection() -> None:
    clip = Clip.from_array(_frames(10), fps=10.0)
    sub = clip.slice(2, 5)
    assert sub.n_frames == 3 and np.array_equal(next(sub.iter_frames()), clip.frames[2])
    sel = clip.select_time(0.25, 0.65)  # frames at 0.3, 0.4, 0.5, 0.6 s
    assert list(sel.t_ns) == [300_000_000, 400_000_000, 500_000_000, 600_000_000]
    with pytest.raises(SegmentError, match="no frames"):
        clip.select_time(5.0, 6.0)
    with pytest.raises(InputFileError, match="increase"):
        Clip(frames=_frames(2), t_ns=np.array([5, 5]), fps=30.0)


def test_video_round_trip(tmp_path: Path) -> None:
    frames = _frames(12, (40, 48))
    clip = load_video(write_video(tmp_path / "v.avi", frames, fps=25.0))
    assert clip.n_frames == 12 and clip.frame_hw == (40, 48) and clip.fps == pytest.approx(25.0)
    assert clip.t_ns[1] == 40_000_000  # i / fps from the first frame
    np.testing.assert_array_equal(
        np.stack(list(clip.iter_frames())), frames
    )  # lossless codec, RGB order kept
    tail = clip.slice(9, 12)  # lazy slices re-open the file and skip ahead
    np.testing.assert_array_equal(np.stack(list(tail.iter_frames())), frames[9:])
    with pytest.raises(InputFileError, match="no such"):
        load_clip(tmp_path / "missing.avi")


def test_session_image_topic_uses_header_stamps(tmp_path: Path) -> None:
    frames, t = _frames(15), _stamps(15, jitter_ns=3_000_000)
    path = write_session(tmp_path / "s.mcap", frames, t)
    clip = load_session(path)
    assert clip.n_frames == 15 and clip.frame_hw == (24, 32)
    np.testing.assert_array_equal(clip.t_ns, t)  # capture time, not the receive (log) time
    np.testing.assert_array_equal(np.stack(list(clip.iter_frames())), frames)
    np.testing.assert_array_equal(np.stack(list(clip.slice(4, 9).iter_frames())), frames[4:9])
    assert clip.fps == pytest.approx(30.0, rel=0.01)


def test_session_compressed_topic(tmp_path: Path) -> None:
    frames, t = _frames(6, seed=1), _stamps(6)
    clip = load_clip(write_session(tmp_path / "c.mcap", frames, t, compressed=True))
    assert read_session_index(tmp_path / "c.mcap").topic == "/camera/color/compressed"
    np.testing.assert_array_equal(np.stack(list(clip.iter_frames())), frames)  # PNG: lossless


def test_phase_selection_from_session_events(tmp_path: Path) -> None:
    n = 60
    frames, t = _frames(n), _stamps(n)
    dt = int(1e9 / 30)
    events = [
        (T0 - 1, "phase", "natural"),
        (T0 + 20 * dt, "phase", "rest"),
        (T0 + 30 * dt, "phase", "push"),
        (T0 + 40 * dt, "phase", "lock"),
        (T0 + 45 * dt, "phase", "release"),
        (T0 + 55 * dt, "note", "operator comment"),
        (T0 + 56 * dt, "phase", "rest"),
    ]
    clip = load_session(write_session(tmp_path / "p.mcap", frames, t, events=events))
    assert [e.detail for e in clip.events if e.kind == "phase"] == [
        "natural",
        "rest",
        "push",
        "lock",
        "release",
        "rest",
    ]
    nat = clip.select_phases("natural")
    assert nat.n_frames == 20 and nat.t_ns[0] == t[0]
    np.testing.assert_array_equal(np.stack(list(nat.iter_frames())), frames[:20])
    poke = clip.select_phases("rest", "release")  # first rest .. end of the last release
    assert poke.t_ns[0] == t[20] and poke.t_ns[-1] == t[55]
    np.testing.assert_array_equal(next(poke.iter_frames()), frames[20])
    with pytest.raises(SegmentError, match="phases present: lock, natural, push, release, rest"):
        clip.select_phases("breathing")


def test_event_reader_is_tolerant(tmp_path: Path) -> None:
    frames, t = _frames(10), _stamps(10)
    dt = int(1e9 / 30)
    events = [(T0, "Phase", "Push (depth 4 mm)"), (T0 + 5 * dt, "release", "")]  # odd case, kind = phase name
    clip = load_session(write_session(tmp_path / "e.mcap", frames, t, events=events))
    assert [(e.kind, e.detail) for e in clip.events] == [("phase", "push"), ("phase", "release")]
    assert clip.select_phases("push").n_frames == 5


def test_session_without_camera_topic(tmp_path: Path) -> None:
    path = write_session(
        tmp_path / "ft.mcap", None, None, wrench_ns=_stamps(5), events=[(T0, "phase", "rest")]
    )
    with pytest.raises(
        NoCameraTopicError, match=r"no camera topic .*/camera/color.*the file has /ft/wrench, /session/events"
    ):
        load_clip(path)
    (tmp_path / "bad.mcap").write_bytes(b"\x89MCAP0\r\n garbage")
    with pytest.raises(InputFileError, match="not a readable MCAP"):
        load_clip(tmp_path / "bad.mcap")


def test_a_session_clip_streams_depth_in_step_with_its_frames_and_a_lost_depth_frame_is_a_hole(tmp_path):
    """``load_session`` gives the clip the session's depth (m) and the camera's fx; a frame whose depth frame
    was lost gets an all-zero (no depth) frame in its place, and the frames after it keep theirs."""
    from drivers.base import ImageSample
    from rig.record.recorder import Recorder, TimeAnchor
    from surgemod.clip import load_session

    k = np.array([[300.0, 0, 31.5], [0, 300.0, 23.5], [0, 0, 1]])
    path = tmp_path / "rgbd.mcap"
    with Recorder(path, anchor=TimeAnchor(monotonic_ns=0, utc_ns=10**18)) as rec:
        for i in range(6):
            meta = {"K": k} if i == 2 else {"K": k, "depth": np.full((48, 64), 100 + i, np.uint16)}
            t = 1_000_000 + i * 33_333_333
            rec.write_sample("camera", ImageSample(t_device_ns=t, t_host_ns=t, seq=i,
                                                   image=np.full((48, 64, 3), 10 * i, np.uint8), meta=meta))  # fmt: skip
    clip = load_session(path)
    assert clip.has_depth and clip.fx_px == 300.0
    depth = list(clip.iter_depth())
    assert len(depth) == 6 and not depth[2].any()
    assert [float(d[0, 0]) for i, d in enumerate(depth) if i != 2] == pytest.approx([0.100, 0.101, 0.103, 0.104, 0.105])
    part = list(clip.slice(3, 6).iter_depth())  # a slice reads its own span
    assert [float(d[0, 0]) for d in part] == pytest.approx([0.103, 0.104, 0.105])
