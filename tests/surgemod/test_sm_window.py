"""The flow on a window around the organ, and the per-frame work run one stage ahead on a second thread."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest

from surgemod.ahead import read_ahead
from surgemod.clip import Clip
from surgemod.displacement import iter_displacements
from surgemod.errors import InputFileError
from surgemod.flow import FlowConfig, flow_window
from surgemod.robust import Stabiliser
from surgemod.window import Window
from tests.surgemod.test_sm_robust import HW, colour, poked, shifted, speckle


def _organ() -> np.ndarray:
    organ = np.zeros(HW, bool)
    organ[70:170, 100:230] = True  # a third of the frame, away from its borders
    return organ


def _poke_clip(shifts: list[tuple[float, float]]) -> Clip:
    base = speckle(3)
    frames = [colour(shifted(poked(base, (165, 120), 1.5 * (i > 0)), dx, dy)) for i, (dx, dy) in enumerate(shifts)]
    return Clip.from_array(np.stack(frames), fps=30.0)


def test_the_window_is_the_masks_bounding_box_grown_and_clipped_to_the_frame() -> None:
    organ = _organ()
    w = Window.around(organ, margin_px=32)
    assert (w.y0, w.y1, w.x0, w.x1) == (38, 202, 68, 262)
    assert w.crop(organ).sum() == organ.sum()  # all of the organ is inside
    edge = np.zeros(HW, bool)
    edge[0:10, 300:] = True
    assert Window.around(edge, margin_px=32) == Window(0, 42, 268, 320)
    assert Window.around(np.zeros(HW, bool)) == Window.full(HW)  # nothing to bound: the whole frame


def test_the_flow_window_lies_on_dis_grid_and_gets_the_whole_frames_flow_inside_the_mask() -> None:
    """DIS lays its pyramid and its patches from the image's corner: a window on that grid (for 320x240, medium:
    coarsest scale 3, patches every 3 px of each level, so origins on multiples of 24 and sizes of 8) sees the same
    pyramid pixels and patches as the whole frame, and its flow inside the mask is the whole frame's but for what
    lies beyond its edges; the same window a few pixels off the grid is not."""
    organ = _organ()
    win = flow_window(organ, FlowConfig())
    assert (win.y0 % 24, win.x0 % 24, win.hw[0] % 8, win.hw[1] % 8) == (0, 0, 0, 0)
    assert win.crop(organ).sum() == organ.sum() and max(win.hw) >= 181  # the whole frame's coarsest scale kept
    assert flow_window(organ, FlowConfig(method="farneback")) == Window.around(organ, margin_px=32)  # no grid there
    a, b = (cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in _poke_clip([(0.0, 0.0), (0.45, -0.3)]).iter_frames())
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    whole = dis.calc(a, b, None)[organ]

    def error(w: Window) -> float:
        return float(np.abs(dis.calc(w.crop(a).copy(), w.crop(b).copy(), None)[w.crop(organ)] - whole).mean())

    on_grid, off_grid = error(win), error(Window(win.y0 + 5, win.y1, win.x0 + 7, win.x1))
    assert on_grid < 0.005 and on_grid < off_grid / 3, (on_grid, off_grid)


@pytest.mark.parametrize("interpolation", ["linear", "cubic"])
def test_the_stabiliser_on_a_window_registers_and_moves_back_exactly_what_it_does_on_the_whole_frame(
    interpolation: str,
) -> None:
    clip = _poke_clip([(0.0, 0.0), (0.4, -0.3), (-0.25, 0.6)])
    organ = _organ()
    win = Window.around(organ, margin_px=32)
    whole = Stabiliser(organ, interpolation=interpolation)
    part = Stabiliser(organ, window=win, interpolation=interpolation)
    for frame in clip.iter_frames():
        back_whole, shift_whole = whole(frame)
        back_part, shift_part = part(frame)
        assert shift_part == pytest.approx(shift_whole, abs=1e-6)
        assert back_part.shape[:2] == win.hw
        inner = Window.around(organ, margin_px=4)  # the window's edge reflects what lies beyond it: look inside
        sub = Window(inner.y0 - win.y0, inner.y1 - win.y0, inner.x0 - win.x0, inner.x1 - win.x0)
        diff = np.abs(sub.crop(back_part).astype(int) - inner.crop(back_whole).astype(int))
        if interpolation == "cubic":
            assert not diff.any()
        else:  # OpenCV's bilinear 8-bit path rounds a pixel here and there by one grey level, offset by offset
            assert diff.max() <= 1 and (diff > 0).mean() < 1e-3, (diff.max(), (diff > 0).mean())


def test_the_displacement_on_a_window_agrees_with_the_whole_frames_inside_the_mask() -> None:
    """The flow on the window is DIS on fewer pixels: not bit-identical (its patch grid starts elsewhere), but the
    same camera shift is found and the poke reads the same to a few hundredths of a pixel."""
    shifts = [(0.0, 0.0), (0.3, -0.2), (0.6, -0.4), (-0.2, 0.35)]
    clip, organ = _poke_clip(shifts), _organ()
    whole = list(iter_displacements(clip, organ, flow=FlowConfig(window_margin_px=None)))
    part = list(iter_displacements(clip, organ))  # the default: a window
    n = int(organ.sum())
    near = np.zeros(HW, bool)
    near[105:136, 150:181] = True
    roi = near[organ]
    for a, b, (dx, dy) in zip(whole, part, shifts, strict=True):
        assert b.x.shape == a.x.shape == (2 * n,)
        assert b.shift_px == pytest.approx(a.shift_px, abs=0.02) and b.shift_px == pytest.approx((dx, dy), abs=0.05)
        assert np.abs(b.x - a.x).mean() < 0.02
        assert b.x[n:][roi].mean() == pytest.approx(a.x[n:][roi].mean(), abs=0.03)
        assert b.frame.shape == (*HW, 3)  # the frame as recorded, whole, for overlays and the modes' reference
    assert part[-1].x[n:][roi].mean() < -0.3  # the poke is there (v up: it moves down)


def test_a_frame_of_the_wrong_size_is_still_named_when_it_is_read_ahead() -> None:
    frames = [np.zeros((*HW, 3), np.uint8)] * 2 + [np.zeros((100, 100, 3), np.uint8)]

    def source(_start: int, _stop: int):
        yield from frames

    clip = Clip(frames=source, t_ns=np.arange(3) * 33_000_000, fps=30.0, frame_hw=HW, source="wrong.mcap")
    with pytest.raises(InputFileError, match=r"frame 2 is 100x100, expected 320x240"):
        list(iter_displacements(clip, _organ()))


def test_read_ahead_keeps_order_and_raises_the_producers_error_at_its_place() -> None:
    def items():
        yield from range(3)
        raise InputFileError("s.mcap", "record 3 is truncated")

    got = []
    with pytest.raises(InputFileError, match="record 3 is truncated"):
        for x in read_ahead(items(), depth=2):
            got.append(x)
    assert got == [0, 1, 2]


def test_closing_the_consumer_stops_the_producer() -> None:
    produced = []

    def endless():
        i = 0
        while True:
            produced.append(i)
            yield i
            i += 1

    it = read_ahead(endless(), depth=2, name="test:endless")
    assert [next(it) for _ in range(5)] == [0, 1, 2, 3, 4]
    it.close()
    time.sleep(0.05)
    n = len(produced)
    time.sleep(0.2)
    assert len(produced) == n <= 5 + 3  # no more than the queue and one in hand ran ahead, and nothing since
    assert not any(t.name == "test:endless" for t in threading.enumerate())
