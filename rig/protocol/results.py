"""What a protocol session reports: its phases, its result and the progress the terminal shows."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rig.protocol.motion import PushResult
from rig.protocol.safety import Trip

__all__ = ["PhaseRecord", "Progress", "SessionResult", "phase_records"]


@dataclass(frozen=True, kw_only=True)
class PhaseRecord:
    """One phase of a session: name, trial index (None outside trials), start and end in session seconds."""

    name: str
    trial: int | None
    t_start_s: float
    t_end_s: float


@dataclass(frozen=True, kw_only=True)
class SessionResult:
    """What a session did and where it is: ``status`` is completed, aborted, tripped or error."""

    path: Path
    protocol: str
    status: str
    trip: Trip | None
    phases: tuple[PhaseRecord, ...]
    pushes: tuple[PushResult, ...]
    backend: str
    seed: int
    session_s: float
    wall_s: float
    counts: dict[str, int]
    dropped: dict[str, int]

    @property
    def ok(self) -> bool:
        return self.status == "completed"

    @property
    def unsettled(self) -> tuple[PushResult, ...]:
        """Force pushes that never held their target within tolerance (the session went on; their data is
        in the file, but it is not the force the protocol asked for)."""
        return tuple(p for p in self.pushes if not p.settled)


@dataclass(frozen=True, kw_only=True)
class Progress:
    """What the terminal shows; ``paused``: a pause is requested, ``holding``: the session is holding for it."""

    phase: str
    trial: int | None
    n_trials: int
    t_s: float
    total_s: float
    fz_n: float
    pressure_bar: float
    paused: bool
    holding: bool = False


def phase_records(
    phases: list[tuple[str, int | None, int]], t0_ns: int, end_ns: int
) -> tuple[PhaseRecord, ...]:
    """Phases from their (name, trial, start ns) marks: each ends where the next starts, the last at ``end_ns``."""
    return tuple(
        PhaseRecord(
            name=n,
            trial=tr,
            t_start_s=(t - t0_ns) / 1e9,
            t_end_s=((phases[i + 1][2] if i + 1 < len(phases) else end_ns) - t0_ns) / 1e9,
        )
        for i, (n, tr, t) in enumerate(phases)
    )
