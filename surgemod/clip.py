"""A video clip (RGB frames + capture times) and its loaders: plain video files and MCAP sessions.

Frames are RGB uint8, shape (H, W, 3). Times are int64 nanoseconds; for a session they are the
camera header stamps (capture time, the recorder's host clock), for a video file they count from
the first frame (i / fps). A clip can hold its frames in memory or re-open its source lazily, so a
long session never has to fit in memory: every consumer walks the frames once with `iter_frames()`.

Example (in memory):

>>> import numpy as np
>>> clip = Clip.from_array(np.zeros((4, 8, 8, 3), np.uint8), fps=30.0)
>>> clip.n_frames, clip.frame_hw, int(clip.t_ns[1])
(4, (8, 8), 33333333)
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from surgemod.errors import DamagedSessionError, InputFileError, SegmentError
from surgemod.session import DamagedSpan, PhaseEvent, read_session_index

__all__ = ["Clip", "load_clip", "load_video", "load_session", "select_span"]

#: A lazy source: called with (start, stop) source indices, yields those frames in order.
FrameSource = Callable[[int, int], Iterator[np.ndarray]]


@dataclass(frozen=True, kw_only=True, eq=False)
class Clip:
    """RGB frames with capture times.

    :param frames: ndarray, shape (T, H, W, 3), uint8 RGB, or a lazy source: a callable
        ``(start, stop) -> iterator`` of (H, W, 3) uint8 RGB frames, re-opened on each call.
    :param t_ns: ndarray, shape (T,), int64, capture time of each frame in ns (epoch: see module doc).
    :param fps: nominal frame rate in Hz (used for FFT bin frequencies and Δt).
    :param frame_hw: (H, W); required for a lazy source, derived for an array.
    :param source: where the clip came from (for messages).
    :param events: phase events inside the clip, if it came from a session.
    :param source_start: index of frame 0 in the lazy source (set by `slice`).
    :param damaged: damaged records of the source session that held frames or events, read around
        (``allow_damaged``); the CLI refuses a clip whose span they touch.
    :param depth: depth aligned to the frames, (T, H, W) float32 m (0: no depth) or a lazy source like
        ``frames``; None for an RGB-only clip.
    :param fx_px: the camera's focal length in px (from its CameraInfo), which turns depth changes into
        pixel-equivalent displacement; None when unknown.
    """

    frames: np.ndarray | FrameSource
    t_ns: np.ndarray
    fps: float
    frame_hw: tuple[int, int] | None = None
    source: str = "<array>"
    events: tuple[PhaseEvent, ...] = field(default=())
    source_start: int = 0
    damaged: tuple[DamagedSpan, ...] = ()
    depth: np.ndarray | FrameSource | None = None
    fx_px: float | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.t_ns)
        if t.ndim != 1 or not np.issubdtype(t.dtype, np.integer):
            raise InputFileError(
                self.source, f"t_ns must be a 1-D integer array, got shape {t.shape} {t.dtype}"
            )
        object.__setattr__(self, "t_ns", t.astype(np.int64))
        if len(t) > 1 and np.any(np.diff(t) <= 0):
            raise InputFileError(self.source, "frame times must increase strictly")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise InputFileError(self.source, f"fps must be a positive number, got {self.fps!r}")
        if isinstance(self.frames, np.ndarray):
            f = self.frames
            if f.ndim != 4 or f.shape[3] != 3 or f.dtype != np.uint8:
                raise InputFileError(
                    self.source, f"frames must be (T, H, W, 3) uint8, got {f.shape} {f.dtype}"
                )
            if f.shape[0] != len(t):
                raise InputFileError(self.source, f"{f.shape[0]} frames but {len(t)} timestamps")
            object.__setattr__(self, "frame_hw", (int(f.shape[1]), int(f.shape[2])))
        elif self.frame_hw is None:
            raise InputFileError(self.source, "a lazy clip needs frame_hw")
        if isinstance(self.depth, np.ndarray) and self.depth.shape != (len(t), *self.frame_hw):
            raise InputFileError(self.source, f"depth must be (T, H, W) = {(len(t), *self.frame_hw)}, "
                                              f"got {self.depth.shape}")  # fmt: skip

    @property
    def has_depth(self) -> bool:
        """True when the clip carries depth aligned to its frames (an RGB-D camera's)."""
        return self.depth is not None

    def iter_depth(self) -> Iterator[np.ndarray]:
        """Yield the T depth frames in order, each (H, W) float32 m (0: none); nothing for an RGB-only clip."""
        if self.depth is None:
            return
        if isinstance(self.depth, np.ndarray):
            yield from self.depth.astype(np.float32, copy=False)
            return
        yield from itertools.islice(self.depth(self.source_start, self.source_start + self.n_frames), self.n_frames)

    @classmethod
    def from_array(
        cls, frames: np.ndarray, *, fps: float, t_ns: np.ndarray | None = None, source: str = "<array>"
    ) -> Clip:
        """Wrap an in-memory (T, H, W, 3) uint8 RGB array; times default to i / fps from 0."""
        if t_ns is None:
            t_ns = np.round(np.arange(len(frames)) * (1e9 / fps)).astype(np.int64)
        return cls(frames=frames, t_ns=t_ns, fps=fps, source=source)

    @property
    def n_frames(self) -> int:
        """Number of frames T."""
        return len(self.t_ns)

    @property
    def dt_s(self) -> float:
        """Frame period 1 / fps in seconds."""
        return 1.0 / self.fps

    def iter_frames(self) -> Iterator[np.ndarray]:
        """Yield the T frames in order, each (H, W, 3) uint8 RGB; a lazy source is re-opened each call."""
        if isinstance(self.frames, np.ndarray):
            yield from self.frames
            return
        n = 0
        for frame in self.frames(self.source_start, self.source_start + self.n_frames):
            if n == self.n_frames:
                break
            yield frame
            n += 1
        if n != self.n_frames:
            raise InputFileError(self.source, f"expected {self.n_frames} frames, the source gave {n}")

    def first_frame(self) -> np.ndarray:
        """The reference frame (frame 0), (H, W, 3) uint8 RGB."""
        return next(self.iter_frames())

    def slice(self, start: int, stop: int) -> Clip:
        """Frames start..stop-1 as a new clip (lazy stays lazy)."""
        start, stop, _ = slice(start, stop).indices(self.n_frames)
        if stop - start < 1:
            raise SegmentError(f"{self.source}: frame range {start}..{stop} is empty")
        t = self.t_ns[start:stop]
        events = tuple(e for e in self.events if t[0] <= e.t_ns <= t[-1])
        if isinstance(self.frames, np.ndarray):
            return Clip(
                frames=self.frames[start:stop],
                t_ns=t,
                fps=self.fps,
                source=self.source,
                events=events,
                damaged=self.damaged,
                depth=self.depth[start:stop] if isinstance(self.depth, np.ndarray) else self.depth,
                fx_px=self.fx_px,
            )
        return Clip(
            frames=self.frames,
            t_ns=t,
            fps=self.fps,
            frame_hw=self.frame_hw,
            source=self.source,
            events=events,
            source_start=self.source_start + start,
            damaged=self.damaged,
            depth=self.depth,
            fx_px=self.fx_px,
        )

    def select_time(self, start_s: float | None = None, end_s: float | None = None) -> Clip:
        """Frames with start_s <= t − t[0] < end_s (seconds from the first frame of this clip)."""
        if start_s is None and end_s is None:
            return self
        rel = (self.t_ns - self.t_ns[0]) / 1e9
        keep = np.ones(self.n_frames, bool)
        if start_s is not None:
            keep &= rel >= start_s
        if end_s is not None:
            keep &= rel < end_s
        idx = np.flatnonzero(keep)
        if len(idx) == 0:
            raise SegmentError(
                f"{self.source}: no frames in {start_s}..{end_s} s (the clip spans 0..{rel[-1]:.3f} s)"
            )
        return self.slice(int(idx[0]), int(idx[-1]) + 1)

    def select_phases(self, first: str, last: str | None = None) -> Clip:
        """Frames from the start of the first `first` phase to the end of the last `last` phase.

        A phase runs from its event to the next phase event (or the end of the clip). `last`
        defaults to `first`, which selects one contiguous phase (e.g. ``natural``).
        """
        last = last or first
        phases = [e for e in self.events if e.kind == "phase"]
        starts = [i for i, e in enumerate(phases) if e.detail == first]
        ends = [i for i, e in enumerate(phases) if e.detail == last]
        if not starts or not ends or ends[-1] < starts[0]:
            seen = sorted({e.detail for e in phases})
            raise SegmentError(
                f"{self.source}: no phase span {first}..{last} (phases present: {', '.join(seen) or 'none'})"
            )
        t0 = phases[starts[0]].t_ns
        t1 = phases[ends[-1] + 1].t_ns if ends[-1] + 1 < len(phases) else None
        keep = self.t_ns >= t0
        if t1 is not None:
            keep &= self.t_ns < t1
        idx = np.flatnonzero(keep)
        if len(idx) == 0:
            raise SegmentError(f"{self.source}: phase span {first}..{last} contains no frames")
        return self.slice(int(idx[0]), int(idx[-1]) + 1)


def load_video(path: str | Path, *, fps: float | None = None) -> Clip:
    """Open a video file lazily with cv2.VideoCapture; times are i / fps from the first frame."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "no such video file")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise InputFileError(path, "OpenCV cannot open this video")
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        rate = fps or float(cap.get(cv2.CAP_PROP_FPS))
    finally:
        cap.release()
    if n <= 0 or w <= 0 or h <= 0:
        raise InputFileError(path, "the video reports no frames")
    if not rate or rate <= 0:
        raise InputFileError(path, "the video has no frame rate; pass fps")

    def frames(start: int, stop: int) -> Iterator[np.ndarray]:
        c = cv2.VideoCapture(str(path))
        try:
            for _ in range(start):  # grab without converting: seeking is inexact for many codecs
                if not c.grab():
                    return
            for _ in range(start, stop):
                ok, bgr = c.read()
                if not ok:
                    return
                yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        finally:
            c.release()

    t = np.round(np.arange(n) * (1e9 / rate)).astype(np.int64)
    return Clip(frames=frames, t_ns=t, fps=rate, frame_hw=(h, w), source=str(path))


def load_session(path: str | Path, *, topic: str | None = None, allow_damaged: bool = False) -> Clip:
    """Open the camera stream of an MCAP session lazily (see surgemod.session for the topics read).

    A session whose damaged records held frames or events raises DamagedSessionError unless
    ``allow_damaged`` (then the clip holds the intact frames and names the damage in ``damaged``).
    """
    index = read_session_index(path, topic=topic, allow_damaged=allow_damaged)
    t = index.t_ns
    if len(t) > 1:
        rate = (len(t) - 1) / ((t[-1] - t[0]) / 1e9)
    else:
        rate = 30.0
    return Clip(
        frames=index.iter_frames,
        t_ns=t,
        fps=float(rate),
        frame_hw=index.frame_hw,
        source=str(path),
        events=index.events,
        damaged=index.damaged,
        depth=index.iter_depth if index.depth_topic else None,
        fx_px=index.fx_px,
    )


def load_clip(path: str | Path, *, topic: str | None = None, allow_damaged: bool = False) -> Clip:
    """Load an `.mcap` session or any video file OpenCV reads, chosen by the file extension."""
    path = Path(path)
    if not path.exists():
        raise InputFileError(path, "no such file")
    if path.suffix.lower() == ".mcap":
        return load_session(path, topic=topic, allow_damaged=allow_damaged)
    return load_video(path)


def select_span(
    clip: Clip,
    *,
    segment: str | None = "all",
    start_s: float | None = None,
    end_s: float | None = None,
    auto_phase: str | None = None,
    allow_damaged: bool = False,
) -> Clip:
    """The frames of a phase span (``PHASE`` or ``FIRST:LAST``, ``all``, or ``auto`` = ``auto_phase``
    if the clip has it) and a time window in it, refusing damage of the source session that touches them.

    Damage on events (or on unknown topics) is refused before the span is chosen, since phase
    boundaries may be lost; damage that held only frames is refused when it lies between the span's
    start (its phase event, or the session's start: lost frames there would shift ``start_s``, which
    counts from the span's first frame) and its last frame (the session's end when the span runs
    there). ``allow_damaged`` reads the intact part instead; the returned clip's ``damaged`` lists
    the damage that touched it.
    """
    touched = [d for d in clip.damaged if not d.frames_only]
    if touched and not allow_damaged:
        raise DamagedSessionError(clip.source, [d.text for d in touched])
    seg = segment
    if seg == "auto":
        has = auto_phase is not None and any(
            e.kind == "phase" and e.detail == auto_phase for e in clip.events
        )
        seg = auto_phase if has else "all"
    lo = None
    if seg and seg != "all":
        first, _, last = seg.partition(":")
        first = first.strip().lower()
        whole, clip = clip, clip.select_phases(first, (last.strip().lower() or None))
        lo = max(
            e.t_ns for e in whole.events if e.kind == "phase" and e.detail == first and e.t_ns <= clip.t_ns[0]
        )
    clip = clip.select_time(start_s, end_s)
    t0 = lo if lo is not None else -(2**62)
    t1 = int(clip.t_ns[-1]) if end_s is not None or lo is not None else 2**62
    touched += [d for d in clip.damaged if d.frames_only and d.overlaps(t0, t1)]
    if touched and not allow_damaged:
        raise DamagedSessionError(clip.source, [d.text for d in touched])
    return replace(clip, damaged=tuple(touched))
