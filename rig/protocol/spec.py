"""Poking protocols: TOML files describing a session, loaded into frozen dataclasses and validated.

A protocol is a lead-in rest followed by trials, repeated ``repetitions`` times. Each trial runs the
phases ``approach → push → lock → [shear] → release → retract → rest``: approach the hover pose above
the contact point, push to a depth below the rest surface or to a target force (closed loop on the
F/T reading), hold, optionally stroke along the surface, lift back to the hover height, return home
and rest. Pumping (the "heartbeat") runs for the whole session when enabled.

Every key, with its default (``[defaults]`` holds trial keys shared by all trials)::

    [protocol]       name = "x"  experiment = "custom"  description = ""  lead_in_s = 2.0  rest_s = 2.0  repetitions = 1
    [pumping]        enabled = false  waveform = "square"|"sine"  freq_hz = 2.0  amplitude_bar = 0.15  duty = 0.5  offset_bar = 0.0
    [motion]         approach_speed_mm_s = 20  push_speed_mm_s = 5  release_speed_mm_s = 5  retract_speed_mm_s = 20
                     acc_mm_s2 = 500  hover_mm = 5          # hover: tip clearance above the rest surface
    [force_control]  kp_mm_s_per_n = 2.0  ki_mm_s2_per_n = 1.0  tolerance = 0.05  settle_s = 0.3  timeout_s = 15
                     max_depth_mm = 8  contact_n = 0.2
    [[trials]]       point_mm = [x, y]  force_n = N | depth_mm = mm  lock_s = 2.0  hold = "position"|"force"
                     shear = { length_mm = 20, direction_deg = 0, speed_mm_s = 10, return_stroke = false }

Errors are one line naming the file, the key and what was expected::

    force_scale.toml: trials[1].force_n: expected a number > 0, got -2

Files are read by :mod:`rig.protocol.files` (``load_protocol``, ``shipped_protocols``).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields, replace
from enum import StrEnum
from typing import Any

from rig.toml_reader import (
    FieldError,
    ProtocolError,
    check_non_negative,
    check_positive,
    parse_enum,
)

__all__ = [
    "Experiment", "FieldError", "ForceControl", "Hold", "Motion", "Protocol", "ProtocolError", "PushMode",
    "Pumping", "Shear", "Trial", "WaveformKind",
]  # fmt: skip


class Experiment(StrEnum):
    """Which of the paper's experiments a protocol implements (§Experiments)."""

    NATURAL_MOTION = "natural_motion"
    FORCE_SCALE = "force_scale"
    SHEAR = "shear"
    FORCE_POSITIONING = "force_positioning"
    BREATHING_NOISE = "breathing_noise"
    CUSTOM = "custom"


class WaveformKind(StrEnum):
    """Shape of the pumping pressure."""

    SQUARE = "square"
    SINE = "sine"


class PushMode(StrEnum):
    """How a push ends: at a depth below the rest surface, or when the F/T reads the target force."""

    DEPTH = "depth"
    FORCE = "force"


class Hold(StrEnum):
    """What the lock phase keeps constant: the tool position, or the force (closed loop)."""

    POSITION = "position"
    FORCE = "force"


def _plain(obj: Any) -> Any:
    """Dataclasses, enums and tuples as TOML-like plain data; None fields are left out."""
    if isinstance(obj, StrEnum):
        return obj.value
    if isinstance(obj, tuple):
        return [_plain(v) for v in obj]
    if hasattr(obj, "__dataclass_fields__"):
        return {f.name: _plain(getattr(obj, f.name)) for f in fields(obj) if getattr(obj, f.name) is not None}
    return obj


@dataclass(frozen=True, kw_only=True)
class Pumping:
    """The pressure waveform driving the phantom's chamber (paper: 2 Hz square wave, 0.15 bar).

    ``amplitude_bar`` is peak to peak: the pressure spans [offset, offset + amplitude]. Physiological
    variability (:class:`drivers.regulator.physiological.PhysiologicalWave`): ``rate_jitter`` and
    ``amplitude_jitter`` (σ, relative, per beat) and a breathing swell of ``breathing_bar`` at
    ``breathing_hz``, drawn from ``seed``; all 0 (the default): the exact periodic wave.
    """

    enabled: bool = False
    waveform: WaveformKind = WaveformKind.SQUARE
    freq_hz: float = 2.0
    amplitude_bar: float = 0.15
    duty: float = 0.5
    offset_bar: float = 0.0
    rate_jitter: float = 0.0
    amplitude_jitter: float = 0.0
    breathing_hz: float = 0.25
    breathing_bar: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "waveform", parse_enum("pumping.", "waveform", WaveformKind, self.waveform))
        check_positive("pumping.", freq_hz=self.freq_hz)
        check_non_negative("pumping.", amplitude_bar=self.amplitude_bar, offset_bar=self.offset_bar)
        if not 0.0 < self.duty < 1.0:
            raise FieldError("pumping.duty", "a fraction in (0, 1)", self.duty)
        if isinstance(self.seed, bool) or not (isinstance(self.seed, int | float) and float(self.seed).is_integer()
                                                and self.seed >= 0):  # fmt: skip
            raise FieldError("pumping.seed", "an integer >= 0", self.seed)
        object.__setattr__(self, "seed", int(self.seed))
        check_positive("pumping.", breathing_hz=self.breathing_hz)
        check_non_negative("pumping.", breathing_bar=self.breathing_bar)
        for name in ("rate_jitter", "amplitude_jitter"):
            if not 0.0 <= getattr(self, name) < 0.3:
                raise FieldError(f"pumping.{name}", "a relative σ in [0, 0.3)", getattr(self, name))

    @property
    def physiological(self) -> bool:
        """True when the wave varies from beat to beat or breathes (not exactly periodic)."""
        return bool(self.rate_jitter or self.amplitude_jitter or self.breathing_bar)

    @property
    def max_bar(self) -> float:
        """Highest setpoint the waveform asks for (0 when pumping is off)."""
        return float(self.make_waveform().max_bar) if self.enabled else 0.0

    def make_waveform(self) -> Any:
        """The :mod:`drivers.regulator.waveform` object that schedules the setpoints."""
        from drivers.regulator.waveform import SineWave, SquareWave

        if self.physiological:
            from drivers.regulator.physiological import PhysiologicalWave

            return PhysiologicalWave(
                freq_hz=self.freq_hz, amplitude_bar=self.amplitude_bar, duty=self.duty, offset_bar=self.offset_bar,
                shape="sine" if self.waveform is WaveformKind.SINE else "square", rate_jitter=self.rate_jitter,
                amplitude_jitter=self.amplitude_jitter, breathing_hz=self.breathing_hz,
                breathing_bar=self.breathing_bar, seed=self.seed,
            )  # fmt: skip

        if self.waveform is WaveformKind.SINE:
            return SineWave(
                freq_hz=self.freq_hz, amplitude_bar=self.amplitude_bar, offset_bar=self.offset_bar
            )
        return SquareWave(
            freq_hz=self.freq_hz, amplitude_bar=self.amplitude_bar, duty=self.duty, offset_bar=self.offset_bar
        )


@dataclass(frozen=True, kw_only=True)
class Motion:
    """Speeds (mm/s), acceleration (mm/s²) and the hover clearance above the rest surface (mm)."""

    approach_speed_mm_s: float = 20.0
    push_speed_mm_s: float = 5.0
    release_speed_mm_s: float = 5.0
    retract_speed_mm_s: float = 20.0
    acc_mm_s2: float = 500.0
    hover_mm: float = 5.0

    def __post_init__(self) -> None:
        check_positive("motion.", **{f.name: getattr(self, f.name) for f in fields(self)})


@dataclass(frozen=True, kw_only=True)
class ForceControl:
    """The PI admittance loop on Fz used by force pushes, force holds and force-mode shear strokes.

    Each control period the tool moves down at ``v = kp·e + ki·∫e`` (e = target − Fz, N), clamped to
    the push speed; the integral only runs in contact and unsaturated (no wind-up in free air).

    :param tolerance: a push is done once |Fz − target| ≤ tolerance × target for ``settle_s``.
    :param timeout_s: give up on settling after this long (recorded as a ``push_timeout`` event).
    :param max_depth_mm: the loop never goes deeper than this below the rest surface.
    :param contact_n: Fz above which the tool counts as in contact.
    """

    kp_mm_s_per_n: float = 2.0
    ki_mm_s2_per_n: float = 1.0
    tolerance: float = 0.05
    settle_s: float = 0.3
    timeout_s: float = 15.0
    max_depth_mm: float = 8.0
    contact_n: float = 0.2

    def __post_init__(self) -> None:
        check_positive(
            "force_control.",
            kp_mm_s_per_n=self.kp_mm_s_per_n,
            timeout_s=self.timeout_s,
            max_depth_mm=self.max_depth_mm,
            contact_n=self.contact_n,
        )
        check_non_negative("force_control.", ki_mm_s2_per_n=self.ki_mm_s2_per_n, settle_s=self.settle_s)
        if not 0.0 < self.tolerance < 1.0:
            raise FieldError("force_control.tolerance", "a fraction in (0, 1)", self.tolerance)


@dataclass(frozen=True, kw_only=True)
class Shear:
    """A stroke along the surface from the contact point, keeping the push's force (or depth).

    :param direction_deg: stroke direction in the base xy plane, 0 = +x, 90 = +y.
    :param return_stroke: stroke back to the contact point afterwards.
    """

    length_mm: float
    direction_deg: float = 0.0
    speed_mm_s: float = 10.0
    return_stroke: bool = False

    def __post_init__(self) -> None:
        check_positive("shear.", length_mm=self.length_mm, speed_mm_s=self.speed_mm_s)
        if not math.isfinite(self.direction_deg):
            raise FieldError("shear.direction_deg", "a finite angle in degrees", self.direction_deg)

    def end_point(self, start_mm: tuple[float, float]) -> tuple[float, float]:
        """Where the stroke ends (x, y mm)."""
        a = math.radians(self.direction_deg)
        return (start_mm[0] + self.length_mm * math.cos(a), start_mm[1] + self.length_mm * math.sin(a))


@dataclass(frozen=True, kw_only=True)
class Trial:
    """One poke: where (x, y mm, base frame), how hard (exactly one of force_n, depth_mm), how long."""

    point_mm: tuple[float, float] = (0.0, 0.0)
    force_n: float | None = None
    depth_mm: float | None = None
    lock_s: float = 2.0
    hold: Hold = Hold.POSITION
    shear: Shear | None = None

    def __post_init__(self) -> None:
        if len(self.point_mm) != 2 or not all(
            isinstance(v, int | float) and math.isfinite(v) for v in self.point_mm
        ):
            raise FieldError("point_mm", "[x, y] in mm", list(self.point_mm))
        object.__setattr__(self, "point_mm", (float(self.point_mm[0]), float(self.point_mm[1])))
        if (self.force_n is None) == (self.depth_mm is None):
            raise FieldError(
                "force_n",
                "exactly one of force_n (N) or depth_mm (mm)",
                {"force_n": self.force_n, "depth_mm": self.depth_mm},
            )
        if self.force_n is not None:
            check_positive("", force_n=self.force_n)
        if self.depth_mm is not None:
            check_positive("", depth_mm=self.depth_mm)
        check_non_negative("", lock_s=self.lock_s)
        object.__setattr__(self, "hold", parse_enum("", "hold", Hold, self.hold))
        if self.hold is Hold.FORCE and self.force_n is None:
            raise FieldError(
                "hold", "'position' for a depth push (hold = 'force' needs force_n)", self.hold.value
            )

    def to_mapping(self) -> dict[str, Any]:
        """The trial as plain TOML-like data (unset targets left out)."""
        return _plain(self)

    @property
    def push_mode(self) -> PushMode:
        return PushMode.FORCE if self.force_n is not None else PushMode.DEPTH

    @property
    def target(self) -> float:
        """The push target: N for force pushes, mm for depth pushes."""
        return float(self.force_n if self.force_n is not None else self.depth_mm)  # type: ignore[arg-type]


@dataclass(frozen=True, kw_only=True)
class Protocol:
    """A whole session: lead-in rest, trials × repetitions, pumping, motion and control settings.

    :param lead_in_s: rest at the start (the whole session for a natural-motion baseline).
    :param rest_s: rest after each trial.
    :param source: the file it came from (for messages); ``source_text`` its TOML text.
    """

    name: str
    experiment: Experiment = Experiment.CUSTOM
    description: str = ""
    lead_in_s: float = 2.0
    rest_s: float = 2.0
    repetitions: int = 1
    pumping: Pumping = field(default_factory=Pumping)
    motion: Motion = field(default_factory=Motion)
    force_control: ForceControl = field(default_factory=ForceControl)
    trials: tuple[Trial, ...] = ()
    source: str = field(default="<protocol>", compare=False)
    source_text: str | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip() or "/" in self.name:
            raise FieldError("protocol.name", "a non-empty name without '/'", self.name)
        object.__setattr__(
            self, "experiment", parse_enum("protocol.", "experiment", Experiment, self.experiment)
        )
        check_non_negative("protocol.", lead_in_s=self.lead_in_s, rest_s=self.rest_s)
        if (
            not isinstance(self.repetitions, int)
            or isinstance(self.repetitions, bool)
            or self.repetitions < 1
        ):
            raise FieldError("protocol.repetitions", "an integer >= 1", self.repetitions)
        object.__setattr__(self, "trials", tuple(self.trials))
        if (
            self.experiment is not Experiment.NATURAL_MOTION
            and self.experiment is not Experiment.CUSTOM
            and not self.trials
        ):
            raise FieldError(
                "trials", f"at least one [[trials]] entry for experiment {self.experiment.value!r}", []
            )
        for i, trial in enumerate(self.trials):
            if trial.force_n is not None and trial.force_n <= self.force_control.contact_n:
                raise FieldError(
                    f"trials[{i}].force_n",
                    f"above force_control.contact_n = {self.force_control.contact_n} N",
                    trial.force_n,
                )
            if trial.depth_mm is not None and trial.depth_mm > self.force_control.max_depth_mm:
                raise FieldError(
                    f"trials[{i}].depth_mm",
                    f"at most force_control.max_depth_mm = {self.force_control.max_depth_mm} mm",
                    trial.depth_mm,
                )

    # ------------------------------------------------------------------ use
    def iter_trials(self) -> Iterator[tuple[int, int, Trial]]:
        """(running index, repetition, trial) in execution order."""
        n = 0
        for rep in range(self.repetitions):
            for trial in self.trials:
                yield n, rep, trial
                n += 1

    @property
    def n_trials(self) -> int:
        return self.repetitions * len(self.trials)

    def estimated_duration_s(self) -> float:
        """A rough session length for progress display (motion at nominal speeds, 1.5 s per force push)."""
        m = self.motion
        total = self.lead_in_s
        for _, _, t in self.iter_trials():
            push = (
                1.5 + m.hover_mm / m.push_speed_mm_s
                if t.force_n is not None
                else (m.hover_mm + float(t.depth_mm or 0)) / m.push_speed_mm_s
            )
            stroke = (
                0.0
                if t.shear is None
                else t.shear.length_mm / t.shear.speed_mm_s * (2 if t.shear.return_stroke else 1)
            )
            release = (m.hover_mm + 3.0) / m.release_speed_mm_s
            approach = 2.0 * math.hypot(*t.point_mm) / m.approach_speed_mm_s
            total += approach + push + t.lock_s + stroke + release + self.rest_s
        return total

    def quick(self) -> Protocol:
        """A short version for tests and demos: at most two trials, one repetition, short rests and holds."""
        trials = tuple(
            replace(
                t,
                lock_s=min(t.lock_s, 0.5),
                shear=None if t.shear is None else replace(t.shear, length_mm=min(t.shear.length_mm, 10.0)),
            )
            for t in self.trials[:2]
        )
        return replace(
            self,
            lead_in_s=min(self.lead_in_s, 1.0 if not trials else 0.5),
            rest_s=min(self.rest_s, 0.3),
            repetitions=1,
            trials=trials,
            description=f"{self.description} (quick)".strip(),
        )

    def to_mapping(self) -> dict[str, Any]:
        """The protocol as plain TOML-like data (what :func:`parse_protocol` reads back)."""
        head = {k: _plain(getattr(self, k)) for k in ("name", "experiment", "description", "lead_in_s", "rest_s",
                                                        "repetitions")}  # fmt: skip
        return {"protocol": head, "pumping": _plain(self.pumping), "motion": _plain(self.motion),
                "force_control": _plain(self.force_control), "trials": [t.to_mapping() for t in self.trials]}  # fmt: skip

    def parameters(self) -> dict[str, Any]:
        """Flat ``dotted.key → value`` view (``trials.0.force_n``), for metadata and catalogue filters."""
        flat: dict[str, Any] = {}

        def walk(prefix: str, obj: Any) -> None:
            if isinstance(obj, Mapping):
                for k, v in obj.items():
                    walk(f"{prefix}{k}." if prefix or k != "protocol" else "", v)
            elif isinstance(obj, list) and obj and all(isinstance(v, Mapping) for v in obj):
                for i, v in enumerate(obj):
                    walk(f"{prefix}{i}.", v)
            else:
                flat[prefix.rstrip(".")] = obj

        walk("", self.to_mapping())
        return flat

    def summary(self) -> str:
        """One short line: trials, targets, points, pumping."""
        forces = sorted({t.force_n for t in self.trials if t.force_n is not None})
        depths = sorted({t.depth_mm for t in self.trials if t.depth_mm is not None})
        points = list(dict.fromkeys(t.point_mm for t in self.trials))
        parts = [f"{self.n_trials} trials"] if self.trials else [f"{self.lead_in_s:g} s rest"]
        if forces:
            parts.append("force " + ",".join(f"{f:g}" for f in forces) + " N")
        if depths:
            parts.append("depth " + ",".join(f"{d:g}" for d in depths) + " mm")
        if points:
            parts.append(f"{len(points)} point{'s' if len(points) > 1 else ''}")
        if any(t.shear for t in self.trials):
            parts.append("shear")
        p = self.pumping
        parts.append(
            f"pump {p.waveform.value} {p.freq_hz:g} Hz {p.amplitude_bar:g} bar" if p.enabled else "pump off"
        )
        return ", ".join(parts)
