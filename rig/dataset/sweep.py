"""Parameter sweeps: ``--sweep young_pa=2e5,4e5,8e5 --sweep texture_seed=0,1`` records the product.

Each combination of swept values turns every environment of the plan into a derived one (its
phantom parameters overridden, its own calibration, organ mask and natural-motion baseline) named
``<env>__<key>-<value>__...``; every session of the plan is recorded once per combination under
that environment, keeping its seed, so the combinations differ only in the swept parameters.

>>> sw = parse_sweep("young_pa=2e5,4e5")
>>> sw.key, sw.values, sw.texts
('young_pa', (200000.0, 400000.0), ('2e5', '4e5'))
>>> [name for name, _ in combinations([sw, parse_sweep("texture_seed=0,1")])][:2]
['young_pa-2e5__texture_seed-0', 'young_pa-2e5__texture_seed-1']
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

from rig.errors import UserError

__all__ = ["Sweep", "apply_sweeps", "combinations", "parse_sweep", "sweepable_keys"]

_NAME = re.compile(r"[A-Za-z0-9_.+-]+")


def sweepable_keys() -> tuple[str, ...]:
    """The phantom parameters a sweep may vary (scalar PhantomConfig fields, not the image size)."""
    from sim.phantom import PhantomConfig

    skip = {"width", "height", "extra", "cellcount", "camera_pos_m", "camera_xyaxes"}
    return tuple(f.name for f in dataclasses.fields(PhantomConfig) if f.name not in skip)


@dataclass(frozen=True)
class Sweep:
    """One swept phantom parameter: its key, the values and their text as given (for names)."""

    key: str
    values: tuple[Any, ...]
    texts: tuple[str, ...]


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_sweep(text: str) -> Sweep:
    """``key=v1,v2,...`` → :class:`Sweep` (a key of :func:`sweepable_keys`, distinct values)."""
    key, sep, values = text.partition("=")
    key = key.strip()
    if not sep or not key or not values.strip():
        raise UserError(f"--sweep {text!r}: expected KEY=V1,V2,... e.g. young_pa=2e5,4e5,8e5")
    keys = sweepable_keys()
    if key not in keys:
        raise UserError(f"--sweep {key}: not a phantom parameter; expected one of {list(keys)}")
    texts = tuple(v.strip() for v in values.split(","))
    bad = [t for t in texts if not _NAME.fullmatch(t)]
    if bad:
        raise UserError(f"--sweep {key}: values must be numbers or names, got {bad}")
    if len(set(texts)) != len(texts):
        raise UserError(f"--sweep {key}: repeated values in {list(texts)}")
    return Sweep(key=key, values=tuple(_value(t) for t in texts), texts=texts)


def combinations(sweeps: Sequence[Sweep]) -> list[tuple[str, dict[str, Any]]]:
    """(label, {key: value}) of every combination, in the order the sweeps and values were given."""
    keys = [s.key for s in sweeps]
    if len(set(keys)) != len(keys):
        raise UserError(f"--sweep: each key once, got {keys}")
    out = []
    for combo in itertools.product(*(range(len(s.values)) for s in sweeps)):
        label = "__".join(f"{s.key}-{s.texts[i]}" for s, i in zip(sweeps, combo, strict=True))
        out.append((label, {s.key: s.values[i] for s, i in zip(sweeps, combo, strict=True)}))
    return out


def apply_sweeps(
    plan: Sequence[Any], environments: Mapping[str, Any], sweeps: Sequence[Sweep]
) -> tuple[list[Any], dict[str, Any]]:
    """The plan recorded once per combination, and the environments it uses (derived ones for a sweep).

    Without sweeps: the plan itself and its environments, in first-use order.
    """
    from rig.dataset.plan import Environment

    used = list(dict.fromkeys(s.environment for s in plan))
    if not sweeps:
        return list(plan), {name: environments[name] for name in used}
    specs: list[Any] = []
    envs: dict[str, Any] = {}
    for label, values in combinations(sweeps):
        for spec in plan:
            base = environments[spec.environment]
            name = f"{base.name}__{label}"
            if name not in envs:
                text = ", ".join(f"{k} = {v}" for k, v in values.items())
                envs[name] = Environment(name=name, description=f"{base.description}; swept: {text}",
                                         phantom={**base.phantom, **values}, depth_scale=base.depth_scale,
                                         base=base.name, sweep=dict(values))  # fmt: skip
            rest = spec.name[len(base.name) :] if spec.name.startswith(base.name) else f"_{spec.name}"
            specs.append(replace(spec, name=f"{name}{rest}", environment=name))
    for env in envs.values():  # each combination must be a valid phantom
        from sim.phantom import PhantomConfig

        try:
            PhantomConfig(**env.phantom)
        except (TypeError, ValueError) as exc:
            raise UserError(f"--sweep: {env.name}: {exc}") from exc
    return specs, envs
