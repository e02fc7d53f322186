"""Capture calibration data from any bench driver: camera frames, arm pose sequences, static wrenches.

Works with the real drivers and the sim twins alike, through the ``drivers.base`` role
interfaces. All waiting goes through ``idle(seconds)``: ``time.sleep`` for live devices (the
default), or a stepped simulator's ``run_for`` so that sim time advances while we wait.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from calibration.errors import CalibrationError
from calibration.handeye import pose_to_matrix

if TYPE_CHECKING:
    from drivers.base import Arm, ArmStateSample, Camera, Device, ForceTorqueSensor

__all__ = [
    "CaptureTimeoutError",
    "CapturedView",
    "SampleCatcher",
    "StaticWrench",
    "capture_frames",
    "capture_handeye_views",
    "capture_static_wrenches",
    "wait_until_still",
]

Idle = Callable[[float], None]


class CaptureTimeoutError(CalibrationError, TimeoutError):
    """A device did not deliver what the capture waited for."""


class SampleCatcher:
    """Collect one kind of sample from a device, counting from a mark.

    :param device: any ``drivers.base.Device``. :param attr: the attribute that marks the wanted
        samples (``"image"`` for frames, ``"force_n"`` for wrenches), so events are skipped.
    """

    def __init__(self, device: Device, attr: str):
        self.device = device
        self.attr = attr
        self._lock = threading.Lock()
        self._samples: list[Any] = []
        device.subscribe(self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        if hasattr(sample, self.attr):
            with self._lock:
                self._samples.append(sample)

    def mark(self) -> None:
        """Forget everything received so far."""
        with self._lock:
            self._samples.clear()

    def since_mark(self) -> list[Any]:
        """Samples received since the last :meth:`mark`."""
        with self._lock:
            return list(self._samples)

    def wait(self, n: int, *, idle: Idle, timeout_s: float, poll_s: float = 0.01) -> list[Any]:
        """Wait until ``n`` samples arrived after the mark; returns them."""
        for _ in range(max(1, math.ceil(timeout_s / poll_s))):
            got = self.since_mark()
            if len(got) >= n:
                return got[:n]
            idle(poll_s)
        raise CaptureTimeoutError(
            f"{self.device}: {len(self.since_mark())} of {n} samples within {timeout_s} s (is it streaming?)"
        )

    def close(self) -> None:
        """Unsubscribe."""
        self.device.unsubscribe(self._on_sample)

    def __enter__(self) -> SampleCatcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True, kw_only=True, eq=False)
class CapturedView:
    """One hand-eye view: the image and the arm's measured pose when it was taken.

    :param image: shape (H, W, 3), uint8 RGB. :param pose: (x, y, z mm, rx, ry, rz deg).
    :param T_base_tool: the pose as a 4×4 matrix, m.
    """

    name: str
    image: np.ndarray
    pose: tuple[float, ...]
    T_base_tool: np.ndarray


@dataclass(frozen=True, kw_only=True, eq=False)
class StaticWrench:
    """Mean F/T reading at one still pose: force (3,) N and torque (3,) N·m in the sensor frame."""

    pose: tuple[float, ...]
    T_base_tool: np.ndarray
    force_n: np.ndarray
    torque_nm: np.ndarray
    n_samples: int


def wait_until_still(
    arm: Arm, *, idle: Idle = time.sleep, timeout_s: float = 30.0, poll_s: float = 0.02
) -> ArmStateSample:
    """Poll the arm until it reports not moving; refuse an error or e-stop state."""
    for _ in range(max(1, math.ceil(timeout_s / poll_s))):
        state = arm.read_state()
        if state.error or state.estop:
            raise CalibrationError(
                f"{arm}: {'e-stop' if state.estop else f'error {state.error_code}'} during calibration moves; "
                "clear it, check the pose sequence is reachable, and rerun"
            )
        if not state.moving:
            return state
        idle(poll_s)
    raise CaptureTimeoutError(f"{arm}: still moving after {timeout_s} s")


def capture_frames(
    camera: Camera,
    *,
    n: int,
    before_each: Callable[[int], None] | None = None,
    interval_s: float = 1.0,
    idle: Idle = time.sleep,
    timeout_s: float = 5.0,
) -> list[tuple[str, np.ndarray]]:
    """Grab ``n`` frames for intrinsics, ``interval_s`` apart (move the board in between).

    ``before_each(i)`` runs before frame i (e.g. print "move the board", or pose a sim board).
    """
    frames = []
    with SampleCatcher(camera, "image") as catcher:
        for i in range(n):
            if before_each is not None:
                before_each(i)
            idle(interval_s)
            catcher.mark()
            sample = catcher.wait(1, idle=idle, timeout_s=timeout_s)[0]
            frames.append((f"frame{i:03d}", np.asarray(sample.image)))
    return frames


def capture_handeye_views(
    arm: Arm,
    camera: Camera,
    poses: Sequence[Sequence[float]],
    *,
    speed_mm_s: float = 50.0,
    settle_s: float = 0.5,
    idle: Idle = time.sleep,
    timeout_s: float = 30.0,
    euler: str = "xyz",
) -> list[CapturedView]:
    """Drive the arm through ``poses``; at each, wait still + ``settle_s``, grab a frame, read the pose."""
    views = []
    with SampleCatcher(camera, "image") as catcher:
        for i, pose in enumerate(poses):
            arm.move_linear(tuple(float(v) for v in pose), speed_mm_s=speed_mm_s)
            wait_until_still(arm, idle=idle, timeout_s=timeout_s)
            idle(settle_s)
            catcher.mark()
            frame = catcher.wait(1, idle=idle, timeout_s=5.0)[0]
            measured = tuple(arm.read_state().pose)
            views.append(
                CapturedView(
                    name=f"pose{i:03d}",
                    image=np.asarray(frame.image),
                    pose=measured,
                    T_base_tool=pose_to_matrix(measured, euler=euler),
                )
            )
    return views


def capture_static_wrenches(
    arm: Arm,
    ft: ForceTorqueSensor,
    poses: Sequence[Sequence[float]],
    *,
    n_samples: int = 100,
    speed_mm_s: float = 50.0,
    settle_s: float = 1.0,
    idle: Idle = time.sleep,
    timeout_s: float = 30.0,
    euler: str = "xyz",
) -> list[StaticWrench]:
    """Drive the arm through ``poses``; at each, settle and average ``n_samples`` F/T readings."""
    out = []
    with SampleCatcher(ft, "force_n") as catcher:
        for pose in poses:
            arm.move_linear(tuple(float(v) for v in pose), speed_mm_s=speed_mm_s)
            wait_until_still(arm, idle=idle, timeout_s=timeout_s)
            idle(settle_s)
            catcher.mark()
            samples = catcher.wait(n_samples, idle=idle, timeout_s=timeout_s)
            measured = tuple(arm.read_state().pose)
            out.append(
                StaticWrench(
                    pose=measured,
                    T_base_tool=pose_to_matrix(measured, euler=euler),
                    force_n=np.mean([s.force_n for s in samples], axis=0),
                    torque_nm=np.mean([s.torque_nm for s in samples], axis=0),
                    n_samples=len(samples),
                )
            )
    return out
