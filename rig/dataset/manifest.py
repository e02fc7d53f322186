"""``manifest.json`` of a dataset: written whole and renamed (after every finished session), read for ``--resume``.

The manifest has two parts. Everything but ``execution`` is the dataset's *result*: a function of
the plan and its seeds, identical whichever workers recorded it (:func:`result_view`, which also
drops each session's ``file_sha256``: the file's bytes hold the recorder's closing time stamps and
the folder it was written to; ``content_sha256`` is the placement-free hash). ``execution`` says
how it was computed: mode, workers, scheduler, dashboard, Dask versions, start time, wall time,
which sessions this run recorded or kept, and each task's wall time, worker, host and pid.
"""

from __future__ import annotations

import json
from typing import Any

from rig.errors import UserError
from rig.execution.storage import Storage

__all__ = ["DATASET_FORMAT", "DATASET_VERSION", "read_manifest", "result_view", "write_manifest"]

DATASET_FORMAT = "surgebench-dataset"
DATASET_VERSION = 1
#: per-session fields that depend on where or when the session was written (see the module docstring)
PLACEMENT_SESSION_FIELDS = ("file_sha256",)


def write_manifest(storage: Storage, doc: dict[str, Any]) -> str:
    """Write ``manifest.json`` (temporary name, then rename); its path."""
    storage.write_bytes("manifest.json", (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode("utf-8"))
    return storage.path("manifest.json")


def read_manifest(storage: Storage) -> dict[str, Any] | None:
    """The manifest already in ``storage`` (None when there is none); a broken one is a user error."""
    if not storage.exists("manifest.json"):
        return None
    try:
        doc = json.loads(storage.read_bytes("manifest.json"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(
            f"{storage.path('manifest.json')}: not a JSON manifest ({exc}); move it away to start over"
        ) from exc
    if doc.get("format") != DATASET_FORMAT or doc.get("version") != DATASET_VERSION:
        raise UserError(
            f"{storage.path('manifest.json')}: not a {DATASET_FORMAT} version {DATASET_VERSION} manifest"
        )
    return doc


def result_view(doc: dict[str, Any]) -> dict[str, Any]:
    """The manifest without how it was computed: equal for any worker count, placement or resume."""
    out = {k: v for k, v in doc.items() if k != "execution"}
    out["sessions"] = [
        {k: v for k, v in s.items() if k not in PLACEMENT_SESSION_FIELDS} for s in doc["sessions"]
    ]
    return out
