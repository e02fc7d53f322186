"""What the M8128 box simulator streams and breaks: the scripted wrench, injected faults, the send ledger."""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

from drivers.sri.codec import PACKAGE_MODULUS, Frame

Wrench6 = tuple[float, float, float, float, float, float]

__all__ = ["IntactFrames", "Wrench6", "SriFaults", "SriLedger", "scripted_wrench"]


def scripted_wrench(t_s: float) -> Wrench6:
    """Default signal: a 2 Hz pumping load on Fz over slow lateral sways, small moments (N, N·m)."""
    w = 2 * math.pi
    return (
        0.8 * math.sin(w * 0.25 * t_s),
        0.5 * math.cos(w * 0.15 * t_s),
        -3.0 - 1.5 * math.sin(w * 2.0 * t_s),
        0.02 * math.sin(w * 0.3 * t_s),
        -0.015 * math.cos(w * 0.2 * t_s),
        0.001 * math.sin(w * 2.0 * t_s),
    )


@dataclass(frozen=True, kw_only=True)
class SriFaults:
    """Per-frame fault probabilities and reply faults; all off by default.

    :param bit_flip_p: chance a frame gets one random bit flipped.
    :param drop_byte_p: chance a frame loses one random byte.
    :param dup_byte_p: chance a frame has one random byte sent twice.
    :param garbage_p: chance a burst of 1..``garbage_max_bytes`` random bytes follows a frame.
    :param fake_frame_p: chance a burst embeds a fake frame with a correct check.
    :param mute: command names the box does not answer (a missing ACK).
    :param babble: answer every command with random bytes instead of an ACK (a wrong device).
    """

    bit_flip_p: float = 0.0
    drop_byte_p: float = 0.0
    dup_byte_p: float = 0.0
    garbage_p: float = 0.0
    garbage_max_bytes: int = 64
    fake_frame_p: float = 0.0
    mute: frozenset[str] = frozenset()
    babble: bool = False

    def __post_init__(self) -> None:
        for name in ("bit_flip_p", "drop_byte_p", "dup_byte_p", "garbage_p", "fake_frame_p"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"SriFaults.{name} must be in [0, 1], got {value!r}")
        if self.garbage_max_bytes < 1:
            raise ValueError(f"SriFaults.garbage_max_bytes must be >= 1, got {self.garbage_max_bytes!r}")
        object.__setattr__(self, "mute", frozenset(m.upper() for m in self.mute))


class IntactFrames(Mapping[int, Frame]):
    """Frames by unwrapped package index, kept as their 24 data bytes and decoded when looked up.

    A box streams 360,000 frames an hour; kept as :class:`Frame` objects (each a tracked object with
    two tuples) they made every full garbage collection of the simulators' process walk them all,
    90 ms at 9 minutes on a 2-core machine, with replies late by as much. Bytes are not tracked.

    >>> frames = IntactFrames({65537: Frame(package=1, force_n=(1.0, 2.0, 3.0), torque_nm=(0.5, 0.25, 0.0)).payload()})
    >>> frames[65537]
    Frame(package=1, force_n=(1.0, 2.0, 3.0), torque_nm=(0.5, 0.25, 0.0))
    """

    def __init__(self, payloads: dict[int, bytes] | None = None) -> None:
        self._payloads: dict[int, bytes] = payloads if payloads is not None else {}

    def __getitem__(self, index: int) -> Frame:
        return Frame.from_payload(index % PACKAGE_MODULUS, self._payloads[index])

    def __iter__(self) -> Iterator[int]:
        return iter(self._payloads)

    def __len__(self) -> int:
        return len(self._payloads)

    def __contains__(self, index: object) -> bool:
        return index in self._payloads


@dataclass(frozen=True)
class SriLedger:
    """What the box sent, by unwrapped package index (package number = index % 65536).

    ``intact``: frames written byte-exact (index → frame); ``damaged``: written with injected damage
    or cut off; ``unsent``: sampled but never written (stall, vanished port, full buffer).
    """

    intact: Mapping[int, Frame] = field(default_factory=IntactFrames)
    damaged: frozenset[int] = frozenset()
    unsent: frozenset[int] = frozenset()


@dataclass
class _Segment:
    data: bytes
    index: int | None = None  # package index when the segment is a frame
    intact: bool = True
    frame: Frame | None = None
    written: int = 0
