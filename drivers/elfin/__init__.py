"""The Han's Elfin arm over its TCP text protocol (port 10003): codec, command dialects, driver,
servo mode, and the Elfin 3's kinematics and reach on the bench."""

from drivers.elfin.codec import (
    ElfinError,
    ElfinFailError,
    ElfinProtocolError,
    ElfinReplyMismatchError,
    ElfinTimeoutError,
    ElfinUnknownCommandError,
    FrameSplit,
    MalformedReply,
    Reply,
    ReplyFramer,
    ReplyStatus,
    Request,
    RobotState,
    expect_reply,
    format_token,
    parse_floats,
    parse_ints,
    split_frame,
)
from drivers.elfin.config import (
    ElfinConfig,
    ElfinMotionBlockedError,
)
from drivers.elfin.dialects import (
    CurrentDialect,
    Dialect,
    DialectName,
    LegacyDialect,
    PolledState,
    make_dialect,
)
from drivers.elfin.driver import (
    ElfinArm,
)
from drivers.elfin.kinematics import (
    Margins,
    UnreachableError,
    forward_pose,
    inverse,
    margins,
)
from drivers.elfin.polling import (
    PolledSample,
    StatePolling,
)
from drivers.elfin.reach import (
    SIM_MOUNT,
    ArmMount,
    ReachError,
    ReachMargins,
    follow_path,
)
from drivers.elfin.servo import ServoStreaming

__all__ = [
    "ElfinError",
    "ElfinFailError",
    "ElfinUnknownCommandError",
    "ElfinProtocolError",
    "ElfinReplyMismatchError",
    "ElfinTimeoutError",
    "format_token",
    "Request",
    "ReplyStatus",
    "Reply",
    "MalformedReply",
    "FrameSplit",
    "split_frame",
    "ReplyFramer",
    "expect_reply",
    "parse_floats",
    "parse_ints",
    "RobotState",
    "ElfinConfig",
    "ElfinMotionBlockedError",
    "CurrentDialect",
    "Dialect",
    "DialectName",
    "LegacyDialect",
    "PolledState",
    "make_dialect",
    "ElfinArm",
    "PolledSample",
    "StatePolling",
    "Margins",
    "UnreachableError",
    "forward_pose",
    "inverse",
    "margins",
    "SIM_MOUNT",
    "ArmMount",
    "ReachError",
    "ReachMargins",
    "follow_path",
    "ServoStreaming",
]
