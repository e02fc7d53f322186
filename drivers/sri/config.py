"""Settings of one SRI M8128 box (port or TCP address, rate, check mode, timeouts) and the driver's errors."""

from __future__ import annotations

from dataclasses import dataclass, field

from drivers.base import (
    DeviceTimeoutError,
    DriverError,
)
from drivers.sri.codec import (
    Ack,
    CheckMode,
    Command,
    UploadFormat,
    max_frame_rate_hz,
)
from drivers.transport import open_transport

__all__ = ["BAUDS", "MAX_RATE_HZ", "SriAckTimeoutError", "SriCommandError", "SriConfig", "SriReplyError"]


BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)


MAX_RATE_HZ = 2000


class SriAckTimeoutError(DeviceTimeoutError):
    """No ``ACK+<name>`` line came back for a command within the timeout."""

    def __init__(self, where: str, command: Command, timeout_s: float, stray: int, sample: bytes, hint: str):
        self.command = command
        got = (
            f"got {stray} other bytes ({sample!r}...): {hint}"
            if stray
            else "no reply at all: is the box powered, on this port, and streaming stopped?"
        )
        super().__init__(f"{where}: no ACK+{command.name} to {command} within {timeout_s} s; {got}")


class SriCommandError(DriverError):
    """The box answered a command but refused it or confirmed a different value."""

    def __init__(self, where: str, command: Command, ack: Ack):
        self.command, self.ack = command, ack
        super().__init__(f"{where}: {command} answered {ack} (refused or changed; check the value)")


class SriReplyError(DriverError):
    """A binary reply (``AT+GOD``) was not one valid frame."""


@dataclass(frozen=True, kw_only=True)
class SriConfig:
    """Link and acquisition settings of one M8128 box.

    :param url: serial device path (``/dev/ttyUSB0``, ``serial:///dev/ttyUSB0?baud=N``) or ``tcp://HOST:PORT``
        (M8128 Ethernet, default 192.168.0.108:4008).
    :param baud: serial baud rate (8N1); the box must already be set to it (``AT+UARTCFG``).
    :param rate_hz: sample rate sent with ``AT+SMPF``; over serial it must fit the baud rate.
    :param check: frame check mode sent with ``AT+DCKMD`` (``SUM`` or ``CRC32``).
    :param upload_format: ``AT+SGDM`` parameters (six calibrated channels; WMA filter taps).
    :param ack_timeout_s: how long each command waits for its ``ACK+`` line.
    :param stall_timeout_s: no confirmed frame for this long while streaming = link lost.
    :param stop_drain_s: after ``AT+GSD=STOP``, read until the line is quiet this long, then flush.
    :param reconnect: reconnect after a lost link (else the acquisition thread stops).
    :param reconnect_initial_s: first backoff delay; doubles per failed attempt up to ``reconnect_max_s``.
    :param connect_timeout_s: TCP connect timeout.
    """

    url: str
    baud: int = 115200
    rate_hz: int = 100
    check: CheckMode = CheckMode.SUM
    upload_format: UploadFormat = field(default_factory=UploadFormat)
    ack_timeout_s: float = 1.0
    stall_timeout_s: float = 1.0
    stop_drain_s: float = 0.05
    reconnect: bool = True
    reconnect_initial_s: float = 0.2
    reconnect_max_s: float = 5.0
    connect_timeout_s: float = 2.0

    def __post_init__(self) -> None:
        if isinstance(self.check, str):
            try:
                object.__setattr__(self, "check", CheckMode(self.check))
            except ValueError:
                raise ValueError(
                    f"SriConfig.check must be one of {{'SUM', 'CRC32'}}, got {self.check!r}"
                ) from None
        if not isinstance(self.url, str) or not self.url.strip():
            raise ValueError(f"SriConfig.url must be a serial path or tcp://HOST:PORT, got {self.url!r}")
        try:
            open_transport(self.url, baud=self.baud)
        except ValueError as exc:
            raise ValueError(f"SriConfig.url: {exc}") from None
        if self.baud not in BAUDS:
            raise ValueError(f"SriConfig.baud must be one of {BAUDS}, got {self.baud!r}")
        if not isinstance(self.rate_hz, int) or not 1 <= self.rate_hz <= MAX_RATE_HZ:
            raise ValueError(f"SriConfig.rate_hz must be an integer 1..{MAX_RATE_HZ}, got {self.rate_hz!r}")
        limit = max_frame_rate_hz(self.baud, self.check)
        if not self.is_tcp and self.rate_hz > limit:
            need = self.rate_hz * 10 * self.check.frame_size
            raise ValueError(
                f"SriConfig.rate_hz={self.rate_hz} needs {need} baud ({self.check.frame_size} B x 10 bit per "
                f"frame); baud={self.baud} carries at most {int(limit)} frames/s: raise baud or lower rate_hz"
            )
        for name in ("ack_timeout_s", "stall_timeout_s", "reconnect_initial_s", "connect_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SriConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.stop_drain_s >= 0:
            raise ValueError(f"SriConfig.stop_drain_s must be >= 0, got {self.stop_drain_s!r}")
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ValueError(
                f"SriConfig.reconnect_max_s must be >= reconnect_initial_s={self.reconnect_initial_s}, "
                f"got {self.reconnect_max_s!r}"
            )
        if self.stall_timeout_s < 3.0 / self.rate_hz:
            raise ValueError(
                f"SriConfig.stall_timeout_s must be >= 3 frame periods ({3.0 / self.rate_hz:.3g} s at "
                f"{self.rate_hz} Hz), got {self.stall_timeout_s!r}"
            )

    @property
    def is_tcp(self) -> bool:
        """True for the M8128 Ethernet port."""
        return self.url.startswith("tcp://")
