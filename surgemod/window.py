"""Where in the frame the flow is computed: the organ mask's bounding box, grown by a margin.

The estimator only ever reads the flow inside the organ mask, and on the bench camera's view the
organ fills a quarter of the frame, so computing the flow, its reliability checks and the filtering on
a window around the mask does the same work on fewer pixels (a third of them on the 640×480 overhead
view). DIS is not local, though: its coarse pyramid levels and its propagation see the whole picture.
A window that cuts the frame anywhere gives a different, equally valid answer (0.013–0.028 px from the
whole frame's inside the mask on realistic bench footage, which moved CC on the norm of the paper-size
realistic dataset by −0.006 and two cells by −0.022). So the flow's window is laid on DIS's own grid
(:func:`surgemod.flow.flow_window`, with :meth:`Window.on_grid`): the same pyramid pixels and patches
as the whole frame, and a flow within 0.002–0.008 px of the whole frame's with a 32 px margin.
"""

from __future__ import annotations

import argparse
import functools
from dataclasses import dataclass

import numpy as np

__all__ = ["Window", "DEFAULT_MARGIN_PX", "add_flow_window_argument", "margin_arg", "pixel_grid"]

#: pixels the window extends beyond the organ mask's bounding box on every side (clipped to the frame)
DEFAULT_MARGIN_PX = 32


@dataclass(frozen=True)
class Window:
    """Rows ``y0:y1`` and columns ``x0:x1`` of a frame.

    >>> m = np.zeros((100, 200), bool); m[40:50, 60:90] = True
    >>> w = Window.around(m, margin_px=8); (w.y0, w.y1, w.x0, w.x1), w.hw
    ((32, 58, 52, 98), (26, 46))
    >>> Window.around(m, margin_px=None) == Window.full((100, 200))
    True
    """

    y0: int
    y1: int
    x0: int
    x1: int

    @classmethod
    def full(cls, hw: tuple[int, int]) -> Window:
        """The whole (H, W) frame."""
        return cls(0, int(hw[0]), 0, int(hw[1]))

    @classmethod
    def around(cls, mask: np.ndarray, *, margin_px: int | None = DEFAULT_MARGIN_PX) -> Window:
        """The bounding box of ``mask`` ((H, W) bool) grown by ``margin_px``; the whole frame for None or an empty mask."""
        h, w = mask.shape
        if margin_px is None or not mask.any():
            return cls.full((h, w))
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        m = int(margin_px)
        return cls(max(0, int(rows[0]) - m), min(h, int(rows[-1]) + 1 + m),
                   max(0, int(cols[0]) - m), min(w, int(cols[-1]) + 1 + m))  # fmt: skip

    @property
    def hw(self) -> tuple[int, int]:
        """(H, W) of the window."""
        return self.y1 - self.y0, self.x1 - self.x0

    @property
    def offset_xy(self) -> tuple[int, int]:
        """(x, y) of the window's top-left pixel in the frame."""
        return self.x0, self.y0

    def crop(self, image: np.ndarray) -> np.ndarray:
        """The window of an (H, W, ...) array (a view)."""
        return image[self.y0 : self.y1, self.x0 : self.x1]

    def on_grid(self, hw: tuple[int, int], *, origin_step: int, size_step: int,
                min_sides: tuple[int, int] = (0, 0)) -> Window:  # fmt: skip
        """This window grown (inside the (H, W) frame) to start on multiples of ``origin_step``, to span multiples of
        ``size_step`` unless it reaches the frame's far edge, and to have a short and a long side of at least
        ``min_sides`` where the frame allows.

        >>> Window(69, 437, 111, 529).on_grid((480, 640), origin_step=48, size_step=16)
        Window(y0=48, y1=448, x0=96, x1=544)
        >>> Window(200, 230, 300, 330).on_grid((480, 640), origin_step=48, size_step=16, min_sides=(128, 368))
        Window(y0=192, y1=320, x0=240, x1=608)
        """
        spans = [(self.y0, self.y1, int(hw[0])), (self.x0, self.x1, int(hw[1]))]
        short = 0 if spans[0][1] - spans[0][0] <= spans[1][1] - spans[1][0] else 1
        out: list[int] = []
        for axis, (lo, hi, n) in enumerate(spans):
            least = min_sides[0] if axis == short else min_sides[1]
            lo -= lo % origin_step
            while max(hi, lo + least) > n and lo >= origin_step:  # the frame's far edge: start earlier instead
                lo -= origin_step
            hi = max(hi, lo + least)
            out += [lo, min(n, lo + -(-(hi - lo) // size_step) * size_step)]
        return Window(out[0], out[1], out[2], out[3])

    def inside(self, outer: Window) -> Window:
        """This window (clipped to ``outer``) in the coordinates of ``outer``: to crop what ``outer`` cropped.

        >>> Window(10, 20, 30, 40).inside(Window(5, 50, 0, 35))
        Window(y0=5, y1=15, x0=30, x1=35)
        """
        y0, y1 = max(self.y0, outer.y0), min(self.y1, outer.y1)
        x0, x1 = max(self.x0, outer.x0), min(self.x1, outer.x1)
        return Window(y0 - outer.y0, max(y0, y1) - outer.y0, x0 - outer.x0, max(x0, x1) - outer.x0)


@functools.lru_cache(maxsize=8)
def pixel_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) float32 pixel coordinates of an (h, w) frame or window, made once per size (read-only, shared)."""
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    xs.flags.writeable = ys.flags.writeable = False
    return xs, ys


def margin_arg(text: str) -> int | None:
    """``--flow-window``'s value: a margin in whole pixels, or ``whole`` (None: the whole frame)."""
    if text == "whole":
        return None
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f"{text!r}: a margin in whole pixels (>= 0) or 'whole'")
    return int(text)


def add_flow_window_argument(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--flow-window PX|whole`` (into ``flow_window``), shared by the estimator's subcommands and ``surgemod evaluate``."""
    parser.add_argument("--flow-window", type=margin_arg, default=DEFAULT_MARGIN_PX, metavar="PX|whole",
                        help=f"flow only on the organ mask's box grown by PX (default {DEFAULT_MARGIN_PX}), on DIS's "
                        "pyramid grid; whole: the whole frame")  # fmt: skip
