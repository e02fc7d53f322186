"""Live-view settings and the ``[HOST:]PORT`` address syntax of ``--live``."""

from __future__ import annotations

from dataclasses import dataclass

from rig.errors import UserError

__all__ = ["DEFAULT_HOST", "LiveConfig", "parse_live_address"]

#: bound to loopback unless the operator names a host: a bench camera is not for the whole network
DEFAULT_HOST = "127.0.0.1"


@dataclass(frozen=True, kw_only=True)
class LiveConfig:
    """How the live server binds and what it sends.

    :param host: address to bind; ``0.0.0.0`` serves every interface.
    :param port: TCP port; 0 picks a free one (printed at start).
    :param image_width_px: width of the live JPEG frames (height keeps the aspect ratio); frames
        narrower than this are sent at their own size. The file keeps its own storage.
    :param jpeg_quality: quality of the live JPEG frames, 1–100.
    :param queue_size: messages waiting between the recorder and the publishing thread; a full
        queue drops the new message (counted per subscribed client), never waits.
    :param backlog_messages: per-client outbox of the Foxglove server; a client that does not
        read loses its oldest messages once this many are waiting.
    """

    host: str = DEFAULT_HOST
    port: int = 8765
    image_width_px: int = 320
    jpeg_quality: int = 70
    queue_size: int = 4096
    backlog_messages: int = 1024

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise UserError(f"live port must be within 0..65535, got {self.port}")
        if self.image_width_px < 16:
            raise UserError(f"live image width must be >= 16 px, got {self.image_width_px}")
        if not 1 <= self.jpeg_quality <= 100:
            raise UserError(f"live JPEG quality must be within 1..100, got {self.jpeg_quality}")
        if self.queue_size < 1 or self.backlog_messages < 1:
            raise UserError(
                f"live queue and backlog must be >= 1, got {self.queue_size} and {self.backlog_messages}"
            )


def parse_live_address(text: str) -> tuple[str, int]:
    """``"8765"`` → (127.0.0.1, 8765); ``"0.0.0.0:8765"`` → (0.0.0.0, 8765); ``"[::1]:8765"`` too.

    >>> parse_live_address("9000")
    ('127.0.0.1', 9000)
    >>> parse_live_address("0.0.0.0:9000")
    ('0.0.0.0', 9000)
    """
    host, sep, port = text.strip().rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    host = host.strip("[]") or DEFAULT_HOST
    try:
        number = int(port)
    except ValueError:
        raise UserError(f"--live {text!r}: expected [HOST:]PORT, e.g. 8765 or 0.0.0.0:8765") from None
    if not 0 <= number <= 65535:
        raise UserError(f"--live {text!r}: port must be within 0..65535")
    return host, number
