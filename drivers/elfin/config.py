"""Settings of one Elfin arm (connection, polling, limits) and the error for a latched arm."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from drivers.base import (
    SafetyError,
)
from drivers.elfin.dialects import DialectName
from drivers.limits import MotionLimits

__all__ = ["ElfinConfig", "ElfinMotionBlockedError"]


@dataclass(frozen=True, kw_only=True)
class ElfinConfig:
    """Connection, polling and safety settings of one Elfin arm.

    :param host, port: the controller's command server (port 10003).
    :param dialect: command generation, ``"current"`` (WayPoint, ReadActPos, ...) or ``"legacy"``
        (MoveL, ReadMoveState, ...); query with the vendor tools if unsure.
    :param connect_timeout_s: TCP connect (and send) timeout.
    :param reply_timeout_s: how long a normal command waits for its reply.
    :param power_timeout_s: how long power-up and reset steps wait (Electrify alone takes ~44 s).
    :param poll_rate_hz: state polling rate while started.
    :param limits: workspace box (base frame, mm), max Cartesian speed and acceleration.
    :param max_joint_speed_deg_s, max_joint_acc_deg_s2: limits for joint-interpolated moves.
    :param reconnect_interval_s: pause between reconnect attempts while the link is down.
    :param legacy_full_speed_mm_s: legacy dialect only: the arm's speed at override 1.
    :param servo: offer servo mode (``StartServo`` + ``PushServoP`` at the control rate) to the
        session's force loop; False makes it fall back to short moves.
    :param servo_lookahead_s: the lookahead sent with ``StartServo`` (its effect is not documented).
    """

    host: str
    port: int = 10003
    dialect: DialectName = DialectName.CURRENT
    robot_id: int = 0
    connect_timeout_s: float = 2.0
    reply_timeout_s: float = 1.0
    power_timeout_s: float = 120.0
    poll_rate_hz: float = 100.0
    limits: MotionLimits = field(default_factory=MotionLimits)
    max_joint_speed_deg_s: float = 30.0
    max_joint_acc_deg_s2: float = 200.0
    reconnect_interval_s: float = 0.2
    legacy_full_speed_mm_s: float = 100.0
    servo: bool = True
    servo_lookahead_s: float = 0.02

    def __post_init__(self) -> None:
        if not isinstance(self.host, str) or not self.host.strip():
            raise ValueError(f"host must be a host name or address, got {self.host!r}")
        if not isinstance(self.port, int) or not 0 < self.port < 65536:
            raise ValueError(f"port must be an int in 1..65535, got {self.port!r}")
        object.__setattr__(self, "dialect", DialectName(self.dialect))
        if not isinstance(self.robot_id, int) or self.robot_id < 0:
            raise ValueError(f"robot_id must be an int >= 0, got {self.robot_id!r}")
        for name in (
            "connect_timeout_s",
            "reply_timeout_s",
            "power_timeout_s",
            "max_joint_speed_deg_s",
            "max_joint_acc_deg_s2",
            "reconnect_interval_s",
            "legacy_full_speed_mm_s",
        ):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not value > 0:
                raise ValueError(f"{name} must be a number > 0, got {value!r}")
        if not isinstance(self.servo, bool):
            raise ValueError(f"servo must be true or false, got {self.servo!r}")
        if not isinstance(self.servo_lookahead_s, int | float) or not 0 <= self.servo_lookahead_s <= 1:
            raise ValueError(
                f"servo_lookahead_s must be a number in [0, 1] s, got {self.servo_lookahead_s!r}"
            )
        if not 0 < self.poll_rate_hz <= 1000:
            raise ValueError(f"poll_rate_hz must be in (0, 1000], got {self.poll_rate_hz!r}")
        if not isinstance(self.limits, MotionLimits):
            raise ValueError(f"limits must be a MotionLimits, got {type(self.limits).__name__}")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> ElfinConfig:
        """Build from a TOML table; ``limits`` may be a sub-table of MotionLimits fields."""
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown Elfin config keys {unknown}; allowed: {sorted(known)}")
        values = dict(data)
        if isinstance(values.get("limits"), Mapping):
            values["limits"] = MotionLimits(
                **{k: tuple(v) if isinstance(v, list) else v for k, v in values["limits"].items()}
            )
        return cls(**values)


class ElfinMotionBlockedError(SafetyError):
    """Motion refused because an e-stop or error was seen and :meth:`ElfinArm.reset` has not run."""

    def __init__(self, device: str, command: str, reason: str):
        self.command, self.reason = command, reason
        super().__init__(
            f"{device}: {command} refused, nothing sent: motion blocked since {reason}; "
            "clear the cause and call reset()"
        )
