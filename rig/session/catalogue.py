"""The session catalogue: find recorded sessions again by protocol, parameters and quality.

Reads only the summary and metadata of each ``.mcap`` (no messages), so listing a directory of
hundreds of sessions is quick. Parameters come from the ``parameters`` record the runner writes
(``trials.0.force_n``, ``pumping.enabled``, ``seed``, ``phantom.young_pa``, ``tag.environment``, ...),
the verdict from a ``quality`` record (written by ``rig doctor``) when there is one.

    rig sessions runs/ --protocol force_scale --where pumping.enabled=false --where force_n=4
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader

from rig.errors import UserError
from rig.record.messages import is_depth_topic

__all__ = ["SessionEntry", "filter_sessions", "format_table", "parse_where", "read_entry", "scan_sessions"]


@dataclass(frozen=True, kw_only=True)
class SessionEntry:
    """One session file as the catalogue sees it.

    :param status: the runner's verdict (completed, aborted, tripped, error), ``partial`` for a file
        that was never closed, ``unreadable`` when it could not be read at all (``problem`` says why).
    :param quality: the ``rig doctor`` verdict, or None when the session has not been checked.
    :param depth: the session carries a depth stream (``/camera/depth`` raw or PNG): an RGB-D estimate can use it.
    """

    path: Path
    protocol: str
    experiment: str
    summary: str
    status: str
    duration_s: float
    quality: str | None
    parameters: dict[str, Any] = field(default_factory=dict)
    problem: str = ""
    depth: bool = False

    def to_json(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "protocol": self.protocol,
            "experiment": self.experiment,
            "summary": self.summary,
            "status": self.status,
            "duration_s": round(self.duration_s, 3),
            "quality": self.quality,
            "parameters": self.parameters,
            "problem": self.problem,
            "depth": self.depth,
        }

    def match_keys(self) -> dict[str, Any]:
        """Everything a ``--where`` filter can look at."""
        return {
            **self.parameters,
            "protocol": self.protocol,
            "experiment": self.experiment,
            "status": self.status,
            "quality": self.quality,
            "depth": self.depth,
        }


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except (json.JSONDecodeError, TypeError):
        return text


def _verdict(record: dict[str, str] | None) -> str | None:
    if not record:
        return None
    for key in ("verdict", "status", "result"):
        if key in record:
            return str(_value(record[key]))
    if "ok" in record or "passed" in record:
        return "pass" if _value(record.get("ok", record.get("passed"))) in (True, "true") else "fail"
    return "?"


def read_entry(path: str | Path) -> SessionEntry:
    """Summarise one session file; never raises for a bad file (see ``status``/``problem``)."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except (McapError, struct.error, ValueError, EOFError, OSError, KeyError, AssertionError) as exc:
        return SessionEntry(
            path=p,
            protocol="?",
            experiment="?",
            summary="",
            status="unreadable",
            duration_s=0.0,
            quality=None,
            problem=(str(exc).strip().splitlines() or [type(exc).__name__])[0],
        )
    proto = metadata.get("protocol", {})
    result = metadata.get("session_result", {})
    duration = 0.0
    if summary is not None and summary.statistics is not None:
        st = summary.statistics
        duration = max(0, st.message_end_time - st.message_start_time) / 1e9
    if "session_s" in result:
        duration = float(_value(result["session_s"]))
    status = (
        str(_value(result["status"])) if "status" in result else ("partial" if summary is None else "unknown")
    )
    return SessionEntry(
        path=p, protocol=proto.get("name", "?"), experiment=proto.get("experiment", "?"),
        summary=proto.get("summary", ""), status=status, duration_s=duration,
        quality=_verdict(metadata.get("quality")) or _sidecar_verdict(p),
        parameters={k: _value(v) for k, v in metadata.get("parameters", {}).items()},
        depth=summary is not None and any(is_depth_topic(c.topic) for c in summary.channels.values()),
    )  # fmt: skip


def _sidecar_verdict(path: Path) -> str | None:
    """The verdict `rig doctor --save` wrote beside the session (``<file>.quality.json``), if any."""
    import json

    sidecar = path.with_name(path.name + ".quality.json")
    try:
        return str(json.loads(sidecar.read_text())["verdict"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def scan_sessions(directory: str | Path, *, recursive: bool = True) -> list[SessionEntry]:
    """Every ``.mcap`` under ``directory``, sorted by path."""
    d = Path(directory)
    if not d.exists():
        raise UserError(f"{d}: no such directory")
    if d.is_file():
        return [read_entry(d)]
    files = sorted(d.rglob("*.mcap") if recursive else d.glob("*.mcap"))
    return [read_entry(f) for f in files]


def parse_where(items: Sequence[str]) -> list[tuple[str, Any]]:
    """``KEY=VALUE`` filters; the value is read as JSON when it can be (``4``, ``true``), else as text."""
    out = []
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UserError(f"--where {item!r}: expected KEY=VALUE, e.g. pumping.enabled=true or force_n=4")
        out.append((key.strip(), _value(value.strip())))
    return out


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b or str(a).lower() == str(b).lower()
    if isinstance(a, int | float) and isinstance(b, int | float):
        return abs(float(a) - float(b)) <= 1e-9 * max(1.0, abs(float(a)))
    if isinstance(a, list):
        return any(_equal(v, b) for v in a) or a == b
    return str(a) == str(b)


def _matches(entry: SessionEntry, key: str, value: Any) -> bool:
    keys = entry.match_keys()
    if key in keys:
        return _equal(keys[key], value)
    suffix = f".{key}"
    return any(_equal(v, value) for k, v in keys.items() if k.endswith(suffix))


def filter_sessions(
    entries: Iterable[SessionEntry], *, protocol: str | None = None, where: Sequence[tuple[str, Any]] = ()
) -> list[SessionEntry]:
    """Sessions of ``protocol`` (name or experiment) matching every ``(key, value)``.

    A key matches a parameter exactly or as its last dotted part: ``force_n=4`` matches a session
    with any trial at 4 N.
    """
    out = []
    for e in entries:
        if protocol is not None and protocol not in (e.protocol, e.experiment):
            continue
        if all(_matches(e, k, v) for k, v in where):
            out.append(e)
    return out


def format_table(entries: Sequence[SessionEntry], *, root: Path | None = None) -> str:
    """A fixed-width table for the terminal."""
    if not entries:
        return "no sessions"
    rows = []
    for e in entries:
        name = (
            str(e.path.relative_to(root)) if root is not None and e.path.is_relative_to(root) else str(e.path)
        )
        seed = e.parameters.get("seed", "")
        rows.append(
            (
                name,
                e.protocol,
                e.status,
                f"{e.duration_s:.1f}",
                e.quality or "-",
                "yes" if e.depth else "-",
                str(seed),
                e.summary or e.problem,
            )
        )
    head = ("session", "protocol", "status", "dur s", "quality", "depth", "seed", "parameters")
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head) - 1)]
    lines = [
        "  ".join(c.ljust(w) for c, w in zip(r[:-1], widths, strict=True)) + "  " + r[-1]
        for r in [head, *rows]
    ]
    return "\n".join(lines)
