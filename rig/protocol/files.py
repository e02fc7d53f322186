"""Reading protocol files: TOML into a validated :class:`~rig.protocol.spec.Protocol`, the shipped set, overrides.

>>> p = load_protocol("force_scale")
>>> p.experiment.value, len(p.trials), p.trials[0].push_mode.value
('force_scale', 4, 'force')
>>> p.quick().trials[0].lock_s
0.5
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

from rig.errors import UserError
from rig.protocol.spec import Experiment, ForceControl, Hold, Motion, Protocol, Pumping, Shear, Trial
from rig.toml_reader import (
    FieldError,
    ProtocolError,
    TableReader,
    field_names,
    read_flat,
)

__all__ = ["apply_overrides", "load_protocol", "parse_protocol", "shipped_protocols"]


_TRIAL_KEYS = ["point_mm", "force_n", "depth_mm", "lock_s", "hold", "shear"]


def _read_trial(t: TableReader, defaults: Mapping[str, Any]) -> Trial:
    merged = {**defaults, **t.data}
    t = TableReader(t.source, t.prefix, merged, _TRIAL_KEYS)
    values: dict[str, Any] = {}
    if t.has("point_mm"):
        values["point_mm"] = t.numbers("point_mm", 2, what="[x, y] in mm")
    for key in ("force_n", "depth_mm", "lock_s"):
        if t.has(key):
            values[key] = t.number(key)
    if t.has("hold"):
        values["hold"] = t.string("hold", choices=[m.value for m in Hold])
    if t.has("shear"):
        s = t.table("shear", field_names(Shear))
        if not s.has("length_mm"):
            raise s.error("length_mm", "the stroke length in mm")
        values["shear"] = s.build(Shear, read_flat(s, Shear))
    return t.build(Trial, values)


def parse_protocol(
    data: Mapping[str, Any], *, source: str = "<protocol>", text: str | None = None
) -> Protocol:
    """Build a :class:`Protocol` from TOML data; raises :class:`ProtocolError` naming ``source`` and the key."""
    top = TableReader(
        source, "", data, ["protocol", "pumping", "motion", "force_control", "defaults", "trials"]
    )
    head = top.table("protocol", ["name", "experiment", "description", "lead_in_s", "rest_s", "repetitions"])
    if not head.has("name"):
        raise head.error("name", "the protocol's name")
    values: dict[str, Any] = {"name": head.string("name")}
    for key, reader in (
        ("experiment", lambda k: head.string(k, choices=[m.value for m in Experiment])),
        ("description", head.string),
        ("lead_in_s", head.number),
        ("rest_s", head.number),
        ("repetitions", head.integer),
    ):
        if head.has(key):
            values[key] = reader(key)
    for key, cls in (("pumping", Pumping), ("motion", Motion), ("force_control", ForceControl)):
        sub = top.table(key, field_names(cls))
        values[key] = sub.build(cls, read_flat(sub, cls))
    defaults = top.table("defaults", _TRIAL_KEYS).data
    raw_trials = data.get("trials", [])
    if not isinstance(raw_trials, list):
        raise top.error("trials", "an array of tables [[trials]]", raw_trials)
    values["trials"] = tuple(
        _read_trial(TableReader(source, f"trials[{i}].", raw, _TRIAL_KEYS), defaults)
        for i, raw in enumerate(raw_trials)
    )
    try:
        return Protocol(**values, source=source, source_text=text)
    except FieldError as exc:
        raise ProtocolError(source, exc.key, exc.expected, exc.got) from None


def shipped_protocols() -> list[str]:
    """Names of the protocols that ship with the package (``rig/protocol/shipped/*.toml``)."""
    return sorted(
        p.name[:-5] for p in resources.files("rig.protocol.shipped").iterdir() if p.name.endswith(".toml")
    )


def load_protocol(name_or_path: str | Path, overrides: Sequence[str] = ()) -> Protocol:
    """Load a shipped protocol by name or a TOML file by path, applying ``key=value`` overrides."""
    text, source = _read_source(name_or_path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProtocolError(source, "<toml>", "valid TOML", str(exc)) from None
    if overrides:
        data = apply_overrides(data, overrides, source=source)
    return parse_protocol(data, source=source, text=text)


def _read_source(name_or_path: str | Path) -> tuple[str, str]:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists() or "/" in str(name_or_path):
        try:
            return path.read_text(encoding="utf-8"), path.name
        except OSError as exc:
            raise UserError(f"{path}: cannot read the protocol ({exc.strerror or exc})") from None
    name = str(name_or_path)
    if name not in shipped_protocols():
        raise UserError(
            f"{name}: no such protocol file or shipped protocol (shipped: {', '.join(shipped_protocols())})"
        )
    return resources.files("rig.protocol.shipped").joinpath(f"{name}.toml").read_text(
        encoding="utf-8"
    ), f"{name}.toml"


def apply_overrides(
    data: Mapping[str, Any], overrides: Sequence[str], *, source: str = "<protocol>"
) -> dict[str, Any]:
    """A deep copy of ``data`` with each ``dotted.key=value`` set (value parsed as TOML, else a string).

    List items are addressed by index: ``trials.0.force_n=3``. Setting ``force_n`` on a trial removes
    its ``depth_mm`` and vice versa, so a push can switch mode.
    """
    out: dict[str, Any] = json.loads(json.dumps(data))
    for item in overrides:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ProtocolError(source, item, "an override KEY=VALUE", item)
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        node: Any = out
        parts = key.split(".")
        for i, part in enumerate(parts[:-1]):
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise ProtocolError(source, ".".join(parts[: i + 1]), f"an index below {len(node)}", part)
                node = node[int(part)]
            else:
                node = node.setdefault(part, {})
            if not isinstance(node, dict | list):
                raise ProtocolError(source, ".".join(parts[: i + 1]), "a table", node)
        last = parts[-1]
        if isinstance(node, list):
            raise ProtocolError(source, key, "a key inside a table", last)
        node[last] = value
        if last in ("force_n", "depth_mm") and len(parts) > 1:
            node.pop("depth_mm" if last == "force_n" else "force_n", None)
    return out
