"""The SRI M3815A1 F/T sensor on its M8128 interface box: codec, stream decoder and driver."""

from drivers.sri.codec import (
    Ack,
    AckScanner,
    CheckMode,
    CodecError,
    Command,
    Frame,
    UploadFormat,
    max_frame_rate_hz,
)
from drivers.sri.config import (
    BAUDS,
    MAX_RATE_HZ,
    SriAckTimeoutError,
    SriCommandError,
    SriConfig,
    SriReplyError,
)
from drivers.sri.decoder import (
    FrameDecoder,
    Received,
)
from drivers.sri.driver import (
    SriFtSensor,
)

__all__ = [
    "CodecError",
    "CheckMode",
    "max_frame_rate_hz",
    "Command",
    "Ack",
    "AckScanner",
    "UploadFormat",
    "Frame",
    "BAUDS",
    "MAX_RATE_HZ",
    "SriAckTimeoutError",
    "SriCommandError",
    "SriConfig",
    "SriReplyError",
    "FrameDecoder",
    "Received",
    "SriFtSensor",
]
