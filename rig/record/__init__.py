"""Recording sessions to MCAP: the recorder, message types, image storage, clock models, frames, crash
recovery, and the one tolerant reading path every reader of a torn or damaged file goes through.

Names are imported on first use (PEP 562), so importing the package stays light and
cannot create import cycles between the bench packages.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "msgdef": "rig.record.messages",
    "stamp": "rig.record.messages",
    "header": "rig.record.messages",
    "euler_deg_to_quat": "rig.record.messages",
    "wrench_msg": "rig.record.messages",
    "pressure_msg": "rig.record.messages",
    "arm_state_msg": "rig.record.messages",
    "joint_state_msg": "rig.record.messages",
    "pose_msg": "rig.record.messages",
    "command_msg": "rig.record.messages",
    "event_msg": "rig.record.messages",
    "event_from_sample": "rig.record.messages",
    "camera_info_msg": "rig.record.messages",
    "image_msg": "rig.record.messages",
    "ClockFit": "rig.record.clockmodel",
    "fit_lower_envelope": "rig.record.clockmodel",
    "fit_wandering": "rig.record.clockmodel",
    "split_segments": "rig.record.clockmodel",
    "fit_offline": "rig.record.clockmodel",
    "map_offline": "rig.record.clockmodel",
    "OnlineClock": "rig.record.clockonline",
    "DAMAGED_EXIT_CODE": "rig.record.damage",
    "ChannelStats": "rig.record.damage",
    "ChunkInfo": "rig.record.damage",
    "DamagedRecord": "rig.record.damage",
    "FileScan": "rig.record.damage",
    "NotMcapError": "rig.record.damage",
    "COMPRESSED_SCHEMA": "rig.record.image_codec",
    "IMAGE_SCHEMA": "rig.record.image_codec",
    "EncodedImage": "rig.record.image_codec",
    "ImageDroppedError": "rig.record.image_codec",
    "ImageEncoder": "rig.record.image_codec",
    "ImageEncoderPool": "rig.record.image_codec",
    "ImageStorage": "rig.record.image_codec",
    "decode_image": "rig.record.image_codec",
    "encode_image": "rig.record.image_codec",
    "TimeAnchor": "rig.record.recorder",
    "TF_STATIC_TOPIC": "rig.record.frames",
    "bench_static_transforms": "rig.record.frames",
    "static_transforms": "rig.record.frames",
    "write_static_transforms": "rig.record.frames",
    "LiveSink": "rig.record.live_tee",
    "Ros2TeeWriter": "rig.record.live_tee",
    "Recorder": "rig.record.recorder",
    "RecoveryReport": "rig.record.recover",
    "is_closed": "rig.record.recover",
    "marker_path": "rig.record.recover",
    "find_unclosed": "rig.record.recover",
    "recover": "rig.record.recover",
    "iter_messages": "rig.record.tolerant",
    "scan": "rig.record.tolerant",
    "PokeSessionConfig": "rig.record.sim_session",
    "SessionSummary": "rig.record.sim_session",
    "run_poke_session": "rig.record.sim_session",
}

__all__ = list(_WHERE)


def __getattr__(name: str) -> Any:
    """Import a public name on first use."""
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
