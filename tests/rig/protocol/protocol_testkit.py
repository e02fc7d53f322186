"""Helpers for the protocol, safety and runner tests: a fast sim bench and a session-file reader."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

#: a small, fast all-sim bench: 6×6×2 phantom, no camera
FAST_BENCH = """
[bench]
name = "fast-sim"
control_rate_hz = 100.0

[devices.ft]
type = "sim"
[devices.arm]
type = "sim"
[devices.regulator]
type = "sim"

[sim]
phantom = { cellcount = [6, 6, 2] }
"""


def write_fast_bench(directory: Path, extra: str = "") -> Path:
    """Write FAST_BENCH (plus ``extra`` TOML lines) to ``directory/bench.toml``."""
    path = directory / "bench.toml"
    path.write_text(FAST_BENCH + extra, encoding="utf-8")
    return path


@dataclass
class SessionFile:
    """The streams of one session file, times in session seconds (host time of the sim run)."""

    metadata: dict[str, dict[str, str]]
    events: list[tuple[float, str, str, str]] = field(default_factory=list)  # t, source, kind, detail
    wrench: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))  # t, fx, fy, fz, tx, ty, tz
    pose: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # t, x, y, z (mm)
    state: list[tuple[float, bool, bool, bool]] = field(default_factory=list)  # t, moving, error, estop
    pressure: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # t, bar
    setpoint: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # t, bar
    commands: list[tuple[float, str]] = field(default_factory=list)
    topics: set[str] = field(default_factory=set)

    def phases(self) -> list[tuple[float, str]]:
        return [(t, d) for t, _, k, d in self.events if k == "phase"]

    def phase_windows(self) -> list[tuple[str, float, float]]:
        """(name, start, end) of every phase; the last one ends at the session_end event."""
        ph = self.phases()
        end = next(t for t, _, k, _ in self.events if k == "session_end")
        return [(n, t, ph[i + 1][0] if i + 1 < len(ph) else end) for i, (t, n) in enumerate(ph)]

    def first(self, kind: str) -> tuple[float, str, str, str]:
        return next(e for e in self.events if e[2] == kind)

    def fz_between(self, t0: float, t1: float) -> np.ndarray:
        w = self.wrench
        return w[(w[:, 0] >= t0) & (w[:, 0] < t1), 3]


def read_session(path: Path) -> SessionFile:
    """Read a session with the stock MCAP reader and the ROS 2 decoder."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        anchor = metadata["time_anchor"]
        offset = int(anchor["utc_ns"]) - int(anchor["monotonic_ns"])
        out = SessionFile(metadata=metadata)
        wrench, pose, pressure, setpoint = [], [], [], []
        for _, channel, message, msg in reader.iter_decoded_messages(log_time_order=True):
            t = (message.log_time - offset) / 1e9
            topic = channel.topic
            out.topics.add(topic)
            if topic == "/session/events":
                out.events.append((t, msg.source, msg.kind, msg.detail))
            elif topic == "/ft/wrench":
                f_, tq = msg.wrench.force, msg.wrench.torque
                wrench.append((t, f_.x, f_.y, f_.z, tq.x, tq.y, tq.z))
            elif topic == "/arm/pose":
                p = msg.pose.position
                pose.append((t, p.x * 1000.0, p.y * 1000.0, p.z * 1000.0))
            elif topic == "/arm/state":
                out.state.append((t, msg.moving, msg.error, msg.estop))
            elif topic == "/regulator/pressure":
                pressure.append((t, msg.fluid_pressure / 1e5))
            elif topic == "/regulator/setpoint":
                setpoint.append((t, msg.fluid_pressure / 1e5))
            elif topic == "/arm/command":
                out.commands.append((t, msg.command))
    out.wrench = np.array(wrench).reshape(-1, 7)
    out.pose = np.array(pose).reshape(-1, 4)
    out.pressure = np.array(pressure).reshape(-1, 2)
    out.setpoint = np.array(setpoint).reshape(-1, 2)
    return out


def run_full_shipped(name: str, out: str) -> tuple[str, str, bool, list[bool]]:
    """Run shipped protocol ``name`` at full length on the default bench, no camera (a process pool's task):
    (name, session path, ok, each push settled)."""
    from rig.protocol.run import run_protocol

    Path(out).mkdir(parents=True, exist_ok=True)
    result = run_protocol(name, None, Path(out), camera=False)
    return name, str(result.path), result.ok, [p.settled for p in result.pushes]
