"""The dataset's design: environments, session specs and the `small` / `paper` plans (what, not how).

Each scored session is one poking experiment of the paper (§Experiments) in a static (no pumping)
or pumping variant, with a force type (normal, shear) that picks its column in the paper's
per-environment tables. Protocol details are ``key=value`` overrides of the shipped protocols, so
every session is reproducible from the manifest alone. :mod:`rig.dataset.generate` records the plan.

>>> plan = dataset_plan("small")
>>> sorted({s.environment for s in plan}), [s.role for s in plan].count("modes")
(['exvivo', 'phantom'], 2)
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from rig.errors import UserError

__all__ = [
    "ENVIRONMENTS",
    "PAPER_ENVIRONMENTS",
    "SIZES",
    "DatasetConfig",
    "Environment",
    "SessionSpec",
    "dataset_plan",
    "load_spec_protocol",
]

SIZES: tuple[str, ...] = ("small", "paper")
Role = Literal["modes", "poke", "control"]
Variant = Literal["static", "pumping"]


@dataclass(frozen=True, kw_only=True)
class Environment:
    """One test platform: a phantom configuration (PhantomConfig overrides) and its depth scale.

    :param depth_scale: push depths (breathing noise) are multiplied by this, so a stiffer tissue
        sees comparable forces (the same depth would exceed the bench's force limit).
    :param base: for an environment derived by a sweep, the environment it was derived from;
        ``sweep``: the swept phantom parameters (see :mod:`rig.dataset.sweep`).
    """

    name: str
    description: str
    phantom: dict[str, Any] = field(default_factory=dict)
    depth_scale: float = 1.0
    base: str | None = None
    sweep: dict[str, Any] = field(default_factory=dict)


#: the paper's two platforms, a silicone phantom and an ex-vivo heart (here a stiffer, darker slab),
#: and a slab with a stiffer inclusion (issue 15's scene realism: tissue is not uniform)
ENVIRONMENTS: dict[str, Environment] = {
    "phantom": Environment(name="phantom", description="silicone-like slab (E = 0.4 MPa, silicone speckle)"),
    "exvivo": Environment(
        name="exvivo",
        description="ex-vivo-like slab (E = 1.2 MPa, dark tissue speckle, other texture seed)",
        phantom={"young_pa": 1.2e6, "texture_style": "exvivo", "texture_seed": 7},
        depth_scale=0.4,
    ),
    "inclusion": Environment(
        name="inclusion",
        description="silicone-like slab with a stiff nodule under (10, 10) mm, radius 12 mm (not in the paper)",
        phantom={"inclusion_mm": (10.0, 10.0, 12.0), "texture_seed": 3},
        depth_scale=0.8,
    ),
}
#: the environments a dataset records unless told otherwise: the paper's two platforms
PAPER_ENVIRONMENTS: tuple[str, ...] = ("phantom", "exvivo")


@dataclass(frozen=True, kw_only=True)
class SessionSpec:
    """One session of the dataset.

    :param role: "modes" (natural-motion baseline), "poke" (scored) or "control" (no contact).
    :param variant: "static" (no pumping) or "pumping"; ``force_type``: "normal" or "shear" (pokes).
    :param overrides: ``key=value`` protocol overrides (see :func:`rig.protocol.files.apply_overrides`).
    """

    name: str
    environment: str
    role: Role
    protocol: str
    experiment: str
    variant: Variant
    force_type: str | None = None
    overrides: tuple[str, ...] = ()
    seed: int = 0


@dataclass(frozen=True, kw_only=True)
class DatasetConfig:
    """What to generate.

    :param size: "small" (a handful of short sessions, minutes) or "paper" (15 pokes per environment).
    :param seed: base seed; session i gets ``seed * 1000 + i``.
    :param image_hw: rendered frame size (H, W), px.
    :param natural_s: length of each natural-motion baseline, s (K = 20 bins then span ≈ 0.15–3 Hz at 7 s).
    :param environments: which of :data:`ENVIRONMENTS` to record.
    :param sweeps: phantom parameters to sweep (:class:`rig.dataset.sweep.Sweep`): the plan is
        recorded once per combination of their values.
    :param realism: the simulated camera's preset (:data:`sim.camera_realism.REALISM_PRESETS`):
        "realistic" (noise, sway, lens, JPEG; the default) or "clean" (the renders as they are).
    :param view: where the camera stands (:data:`sim.views.CAMERA_VIEWS`): "overhead" (the bench
        camera, the default) or "oblique" (close, low, the tissue filling the frame).
    :param depth: record the camera's depth beside colour (``/camera/depth``, the default), or not: a
        dataset for the RGB-only estimator is then smaller and faster to record (one simulated session: 0.84
        against 0.68 sim s per wall s; the demo's 8 sessions on 2 workers: 0.89 against 0.82).
    """

    size: str = "small"
    seed: int = 0
    image_hw: tuple[int, int] = (240, 320)
    natural_s: float = 7.0
    environments: tuple[str, ...] = PAPER_ENVIRONMENTS
    sweeps: tuple[Any, ...] = ()
    realism: str = "realistic"
    view: str = "overhead"
    depth: bool = True

    def __post_init__(self) -> None:
        from sim.camera_realism import REALISM_PRESETS

        if self.realism not in REALISM_PRESETS:
            raise UserError(f"dataset realism: expected one of {', '.join(REALISM_PRESETS)}, got {self.realism!r}")
        from sim.views import CAMERA_VIEWS

        if self.view not in CAMERA_VIEWS:
            raise UserError(f"dataset view: expected one of {', '.join(sorted(CAMERA_VIEWS))}, got {self.view!r}")
        if self.size not in SIZES:
            raise UserError(f"dataset size: expected one of {list(SIZES)}, got {self.size!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise UserError(f"dataset seed: expected an integer >= 0, got {self.seed!r}")
        h, w = self.image_hw
        if not (64 <= h <= 2160 and 64 <= w <= 3840):
            raise UserError(
                f"dataset image_hw: expected (H, W) within 64..2160 × 64..3840 px, got {self.image_hw}"
            )
        if not 2.0 <= self.natural_s <= 120.0:
            raise UserError(f"dataset natural_s: expected 2..120 s, got {self.natural_s}")
        unknown = [e for e in self.environments if e not in ENVIRONMENTS]
        if unknown or not self.environments:
            raise UserError(
                f"dataset environments: expected some of {sorted(ENVIRONMENTS)}, got {list(self.environments)}"
            )


def _trials(points: Sequence[tuple[float, float]], **values: Any) -> list[str]:
    """Overrides that replace the protocol's trial list (and drop its [defaults]): one trial per point."""
    rows = []
    for x, y in points:
        keys = {"point_mm": [x, y], **values}
        rows.append("{" + ", ".join(f"{k} = {_toml(v)}" for k, v in keys.items()) + "}")
    return ["defaults={}", f"trials=[{', '.join(rows)}]"]


def _toml(v: Any) -> str:
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return json.dumps(v)


def _force_trials(forces: Sequence[float], point=(0.0, 0.0), lock_s: float = 2.0) -> list[str]:
    rows = [f"{{point_mm = {_toml(list(point))}, force_n = {f:g}, lock_s = {lock_s:g}}}" for f in forces]
    return [f"trials=[{', '.join(rows)}]"]


def _depth_trials(depths: Sequence[float], point=(0.0, 0.0), lock_s: float = 3.0) -> list[str]:
    rows = [f"{{point_mm = {_toml(list(point))}, depth_mm = {d:.3g}, lock_s = {lock_s:g}}}" for d in depths]
    return [f"trials=[{', '.join(rows)}]"]


def _shear_trials(point, direction_deg: float, force_n: float, length_mm: float = 20.0) -> list[str]:
    """A force-controlled push, then a stroke holding that force (static sessions)."""
    shear = {"direction_deg": direction_deg, "length_mm": length_mm, "speed_mm_s": 10.0}
    return _trials([point], force_n=force_n, lock_s=1.0, shear=shear)


def _depth_shear_trials(point, direction_deg: float, depth_mm: float, length_mm: float = 20.0) -> list[str]:
    """A push to a depth, then a stroke at that depth: with pumping a force loop cannot follow the 2 Hz
    surface (it loses contact every cycle), so pumped shear holds position, as breathing noise does."""
    shear = {"direction_deg": direction_deg, "length_mm": length_mm, "speed_mm_s": 10.0}
    return _trials([point], depth_mm=depth_mm, lock_s=1.0, shear=shear)


_PUMP = ["pumping.enabled=true"]
_SHORT = ["protocol.lead_in_s=1.5", "protocol.rest_s=1.5"]


def _pokes(env: Environment, size: str) -> list[tuple[str, str, Variant, str, list[str]]]:
    """(protocol, experiment, variant, force type, overrides) of every scored session of ``env``."""
    ds = env.depth_scale
    if size == "small":
        out = [
            ("force_scale", "force_scale", "static", "normal", _SHORT + _force_trials([3.0, 6.0], lock_s=1.0)),
            ("shear", "shear", "static", "shear", _SHORT + _shear_trials((-8.0, 0.0), 0.0, 1.5, 16.0)),
            ("breathing_noise", "breathing_noise", "pumping", "normal",
             _SHORT + _depth_trials([2.0 * ds, 3.0 * ds], lock_s=1.5)),
        ]  # fmt: skip
        if env.name == "phantom":
            out.append(
                (
                    "shear",
                    "shear",
                    "pumping",
                    "shear",
                    _SHORT + _PUMP + _depth_shear_trials((0.0, -8.0), 90.0, 1.5, 16.0),
                )
            )
        return out
    out = [
        ("force_scale", "force_scale", "static", "normal", []),
        ("force_scale", "force_scale", "static", "normal", _force_trials([1.0, 3.0, 5.0, 7.0], lock_s=3.0)),
        ("force_scale", "force_scale", "static", "normal", _force_trials([3.0, 6.0, 3.0, 6.0], point=(5.0, 5.0))),
        ("force_positioning", "force_positioning", "static", "normal", _trials([(0.0, 0.0), (15.0, 0.0)], force_n=4.0)),
        ("force_positioning", "force_positioning", "static", "normal", _trials([(0.0, 15.0), (-15.0, 0.0)], force_n=4.0)),
        ("force_positioning", "force_positioning", "static", "normal", _trials([(0.0, -15.0), (10.0, 10.0)], force_n=4.0)),
        ("shear", "shear", "static", "shear", _shear_trials((-10.0, 0.0), 0.0, 1.5)),
        ("shear", "shear", "static", "shear", _shear_trials((0.0, -10.0), 90.0, 1.5)),
        ("shear", "shear", "static", "shear", _shear_trials((-7.0, -7.0), 45.0, 2.0)),
        ("breathing_noise", "breathing_noise", "pumping", "normal", _depth_trials([1.0 * ds, 2.0 * ds, 3.0 * ds])),
        ("breathing_noise", "breathing_noise", "pumping", "normal", _depth_trials([1.5 * ds, 2.5 * ds])),
        ("breathing_noise", "breathing_noise", "pumping", "normal", _depth_trials([2.0 * ds, 3.0 * ds], point=(8.0, 0.0))),
    ]  # fmt: skip
    if env.name == "phantom":
        out += [
            ("shear", "shear", "pumping", "shear", _PUMP + _depth_shear_trials((-10.0, 0.0), 0.0, 1.5)),
            ("shear", "shear", "pumping", "shear", _PUMP + _depth_shear_trials((0.0, -10.0), 90.0, 1.5)),
            ("shear", "shear", "pumping", "shear", _PUMP + _depth_shear_trials((10.0, 0.0), 180.0, 2.0)),
        ]
    else:  # the ex-vivo table has no pumping shear column: more static sessions instead
        out += [
            ("force_scale", "force_scale", "static", "normal", _force_trials([2.0, 5.0, 8.0], point=(-5.0, 0.0))),
            ("force_positioning", "force_positioning", "static", "normal", _trials([(12.0, -12.0), (-12.0, 12.0)], force_n=4.0)),
            ("shear", "shear", "static", "shear", _shear_trials((10.0, 0.0), 180.0, 1.5)),
        ]  # fmt: skip
    return out


def dataset_plan(size: str = "small", *, seed: int = 0, natural_s: float = 7.0,
                 environments: Sequence[str] = PAPER_ENVIRONMENTS) -> list[SessionSpec]:  # fmt: skip
    """Every session of a dataset, in recording order (baseline first in each environment)."""
    specs: list[SessionSpec] = []

    def add(**kw: Any) -> None:
        specs.append(SessionSpec(seed=seed * 1000 + len(specs), **kw))

    for env_name in environments:
        env = ENVIRONMENTS[env_name]
        add(name=f"{env_name}_natural", environment=env_name, role="modes", protocol="natural_motion",
            experiment="natural_motion", variant="pumping", overrides=(f"protocol.lead_in_s={natural_s:g}",))  # fmt: skip
        for i, (proto, experiment, variant, force_type, overrides) in enumerate(_pokes(env, size), start=1):
            add(name=f"{env_name}_{i:02d}_{experiment}_{variant}", environment=env_name, role="poke",
                protocol=proto, experiment=experiment, variant=variant, force_type=force_type,
                overrides=tuple(overrides))  # fmt: skip
        if (
            size == "paper" or env_name == environments[0]
        ):  # no-contact controls: the estimate should stay flat
            control_s = 6.0 if size == "paper" else 4.0
            add(name=f"{env_name}_control_static", environment=env_name, role="control", protocol="natural_motion",
                experiment="control", variant="static",
                overrides=("pumping.enabled=false", f"protocol.lead_in_s={control_s:g}"))  # fmt: skip
            add(name=f"{env_name}_control_pumping", environment=env_name, role="control", protocol="natural_motion",
                experiment="control", variant="pumping", overrides=(f"protocol.lead_in_s={control_s:g}",))  # fmt: skip
    return specs


#: what a ``realistic`` dataset adds to a pumping protocol: beats that vary in rate (σ 5 %) and size
#: (σ 10 %), and a 0.25 Hz breathing swell of 0.03 bar, seeded per session (physiological motion is not
#: exactly periodic; :class:`drivers.regulator.physiological.PhysiologicalWave`)
REALISTIC_PUMPING: tuple[str, ...] = ("pumping.rate_jitter=0.05", "pumping.amplitude_jitter=0.1",
                                      "pumping.breathing_bar=0.03")  # fmt: skip


def load_spec_protocol(spec: SessionSpec, realism: str = "clean") -> Any:
    """The :class:`rig.protocol.spec.Protocol` of a session spec (shipped protocol + its overrides).

    With ``realism="realistic"`` a pumping protocol's wave varies from beat to beat and breathes.
    """
    from rig.protocol.files import load_protocol

    protocol = load_protocol(spec.protocol, overrides=list(spec.overrides))
    if realism == "realistic" and protocol.pumping.enabled:
        extra = [*REALISTIC_PUMPING, f"pumping.seed={spec.seed}"]
        protocol = load_protocol(spec.protocol, overrides=[*spec.overrides, *extra])
    return protocol
