"""Content hashes of dataset files: what ``--resume`` checks and what "the same answer anywhere" compares.

Two hashes per session file:

* ``file_sha256``: the bytes on disk. ``--resume`` keeps a session only when its file still has
  the hash the manifest recorded (so a truncated or replaced file is recorded again).
* ``content_sha256``: what the session holds, independent of where and when it was recorded: every
  message (topic, schema, encoding, log and publish time, sequence, bytes) in file order, every
  metadata record and every attachment's name, type and bytes, but **not** the attachments' own
  time stamps (the recorder stamps them with the wall clock when it closes the file) nor the
  calibration path inside the bench metadata (the folder the dataset was written to). Two
  recordings of a dataset agree on it whatever the worker count or placement, because every
  session's noise comes from its own seed and the simulated clock starts at a fixed epoch.

``spec_sha256`` hashes what was asked for (the session spec, the environment's phantom and the
generator version), so ``--resume`` reuses a file only for the same request.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

__all__ = ["content_sha256", "file_sha256", "spec_sha256"]

#: metadata fields that say where the dataset was written, not what it holds: (record, key, JSON field)
PLACEMENT_FIELDS: tuple[tuple[str, str, str], ...] = (("session", "bench", "calibration"),)


def file_sha256(path: str | Path) -> str:
    """sha256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def spec_sha256(doc: dict[str, Any]) -> str:
    """sha256 of a JSON-able request (sorted keys, so dict order does not matter)."""
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _metadata(name: str, fields: dict[str, str]) -> dict[str, str]:
    out = dict(fields)
    for record, key, sub in PLACEMENT_FIELDS:
        if name == record and key in out:
            try:
                value = json.loads(out[key])
            except json.JSONDecodeError:
                continue
            if isinstance(value, dict):
                value.pop(sub, None)
                out[key] = json.dumps(value, sort_keys=True)
    return out


def content_sha256(path: str | Path) -> str:
    """sha256 of an MCAP session's content, without the placement fields (see the module docstring)."""
    from mcap.reader import make_reader

    h = hashlib.sha256()

    def put(*parts: Any) -> None:
        for p in parts:
            b = p if isinstance(p, bytes) else str(p).encode()
            h.update(len(b).to_bytes(8, "little"))
            h.update(b)

    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            put(b"M", channel.topic, channel.message_encoding, schema.name if schema else "",
                schema.encoding if schema else "", message.log_time, message.publish_time, message.sequence,
                message.data)  # fmt: skip
        for meta in reader.iter_metadata():
            put(b"D", meta.name, json.dumps(_metadata(meta.name, meta.metadata), sort_keys=True))
        for att in reader.iter_attachments():
            put(b"A", att.name, att.media_type, att.data)
    return h.hexdigest()
