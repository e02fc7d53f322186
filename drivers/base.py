"""Device lifecycle and typed samples shared by every bench driver and its sim twin.

Every sample carries three things the recorder needs to align streams later: the device's own
timestamp (``t_device_ns``, in the device clock), the host ``CLOCK_MONOTONIC`` receive time
(``t_host_ns``) and the device sequence number (``seq``).
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Self

import numpy as np


class DriverError(Exception):
    """Base of every error a driver raises; the message names the device and a fix."""


class DeviceConnectionError(DriverError, ConnectionError):
    """The device could not be reached, or the link dropped."""


class DeviceTimeoutError(DriverError, TimeoutError):
    """The device did not answer within the configured time."""


class DeviceStateError(DriverError):
    """A call was made in the wrong lifecycle state (e.g. ``start`` before ``connect``)."""


class SafetyError(DriverError, ValueError):
    """A command was refused before it left the host because it breaks a configured limit."""


class NotConnectedError(DriverError, ConnectionError):
    """Connecting several devices failed; one line per failing device."""

    def __init__(self, failures: dict[str, BaseException]):
        self.failures = failures
        lines = [f"{name}: {exc}" for name, exc in failures.items()]
        super().__init__("; ".join(lines) if len(lines) == 1 else "\n".join(lines))


# --------------------------------------------------------------------------- samples


@dataclass(frozen=True, kw_only=True, slots=True)
class Sample:
    """Base of every sample.

    :param t_device_ns: capture time in the device's own clock, ns (epoch: the device's).
    :param t_host_ns: host ``CLOCK_MONOTONIC`` time when the sample was received, ns.
    :param seq: device sequence number (package number, frame counter, ...).
    """

    t_device_ns: int
    t_host_ns: int
    seq: int


@dataclass(frozen=True, kw_only=True, slots=True)
class WrenchSample(Sample):
    """One F/T reading in the sensor frame: force in N, torque in N·m."""

    force_n: tuple[float, float, float]
    torque_nm: tuple[float, float, float]


@dataclass(frozen=True, kw_only=True, slots=True)
class ImageSample(Sample):
    """One camera frame, ``image`` shape (H, W, 3) uint8 RGB; ``meta`` holds SDK metadata."""

    image: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True, slots=True)
class ArmStateSample(Sample):
    """Arm state: joints in degrees, TCP pose (x, y, z mm; rx, ry, rz deg) in the base frame."""

    joints_deg: tuple[float, ...]
    pose: tuple[float, float, float, float, float, float]
    fsm: int
    moving: bool
    error: bool
    estop: bool
    error_code: int = 0


@dataclass(frozen=True, kw_only=True, slots=True)
class PressureSample(Sample):
    """A pressure value in bar gauge; ``kind`` is ``"measured"`` or ``"setpoint"``."""

    pressure_bar: float
    kind: str = "measured"


@dataclass(frozen=True, kw_only=True, slots=True)
class CommandRecord(Sample):
    """A command as it left the host (``t_host_ns`` = send time), for the ``*/command`` topics."""

    command: str
    args: tuple[Any, ...] = ()


@dataclass(frozen=True, kw_only=True, slots=True)
class DeviceEvent(Sample):
    """Something a device reported that is not a measurement: a drop, a reconnect, an e-stop."""

    kind: str
    detail: str = ""


# --------------------------------------------------------------------------- lifecycle


class DeviceStatus(Enum):
    """Where a device is in its lifecycle."""

    CLOSED = "closed"
    CONNECTED = "connected"
    CONFIGURED = "configured"
    RUNNING = "running"


SampleCallback = Callable[[Sample], None]


class Device(ABC):
    """A bench device: ``connect → configure → start → stop → close``.

    Samples go to every subscriber, called from the device's acquisition thread (or from the
    simulation loop for in-process twins). A subscriber must return quickly: the recorder only
    puts the sample on its queue.

    :param name: the role of the device on the bench (``"ft"``, ``"arm"``, ``"camera"``, ...),
        used in topic names and in error messages.
    """

    def __init__(self, name: str):
        self.name = name
        self.status = DeviceStatus.CLOSED
        self._subscribers: list[SampleCallback] = []
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"

    __str__ = __repr__

    # -- subscription
    def subscribe(self, callback: SampleCallback) -> None:
        """Call ``callback(sample)`` for every sample and event this device produces."""
        with self._lock:
            self._subscribers.append(callback)

    def unsubscribe(self, callback: SampleCallback) -> None:
        """Stop sending samples to ``callback``."""
        with self._lock:
            if callback in self._subscribers:
                self._subscribers.remove(callback)

    def _emit(self, sample: Sample) -> None:
        with self._lock:
            subscribers = list(self._subscribers)
        for callback in subscribers:
            callback(sample)

    # -- lifecycle
    @abstractmethod
    def connect(self) -> None:
        """Open the link to the device (port, socket, SDK handle)."""

    def configure(self) -> None:
        """Apply the configuration (rates, formats, limits). Default: nothing to configure."""
        self._require(DeviceStatus.CONNECTED, DeviceStatus.CONFIGURED)
        self.status = DeviceStatus.CONFIGURED

    def start(self) -> None:
        """Start streaming samples to subscribers."""
        self._require(DeviceStatus.CONFIGURED, DeviceStatus.CONNECTED)
        self.status = DeviceStatus.RUNNING

    def stop(self) -> None:
        """Stop streaming; safe to call when not running."""
        if self.status is DeviceStatus.RUNNING:
            self.status = DeviceStatus.CONFIGURED

    @abstractmethod
    def close(self) -> None:
        """Release the link; safe to call more than once."""

    def _require(self, *allowed: DeviceStatus) -> None:
        if self.status not in allowed:
            wanted = " or ".join(s.value for s in allowed)
            raise DeviceStateError(f"{self}: is {self.status.value}, needs to be {wanted}")

    def __enter__(self) -> Self:
        self.connect()
        self.configure()
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.stop()
        finally:
            self.close()


# --------------------------------------------------------------------------- role interfaces


class ForceTorqueSensor(Device):
    """A 6-axis F/T sensor streaming :class:`WrenchSample`."""

    @abstractmethod
    def tare(self) -> None:
        """Zero all six channels at the current load."""


class Camera(Device):
    """A camera streaming :class:`ImageSample`.

    ``intrinsics`` is the 3×3 pinhole matrix K in pixels (or None when the SDK gives none).
    """

    width: int
    height: int
    fps: float
    intrinsics: np.ndarray | None = None


class Arm(Device):
    """A robot arm streaming :class:`ArmStateSample` and accepting checked motion commands."""

    @abstractmethod
    def move_linear(self, pose: tuple[float, ...], *, speed_mm_s: float, acc_mm_s2: float = 500.0) -> None:
        """Start a straight-line move of the TCP to ``pose`` (mm, deg); returns once accepted."""

    @abstractmethod
    def stop_motion(self) -> None:
        """Stop any motion now. Never refused, never checked."""

    @abstractmethod
    def reset(self) -> None:
        """Clear an error or e-stop latch so that motion may resume."""

    @abstractmethod
    def read_state(self) -> ArmStateSample:
        """The latest arm state."""


class PressureRegulator(Device):
    """A proportional pressure regulator: setpoints in bar gauge, measured pressure streamed."""

    @abstractmethod
    def set_pressure(self, pressure_bar: float) -> None:
        """Command a setpoint in bar; refused above the configured maximum."""

    @abstractmethod
    def vent(self) -> None:
        """Exhaust to atmosphere (setpoint 0 and vent valve where the device has one)."""

    @abstractmethod
    def read_pressure(self) -> float:
        """The measured output pressure in bar."""
