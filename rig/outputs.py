"""``--out`` paths, checked before any work starts: a folder is created (with parents), a file's folder too.

Used as argparse ``type=`` so a bad path is reported (one line, exit 2) before a session or an
estimate runs, not after it:

>>> import tempfile, pathlib
>>> root = pathlib.Path(tempfile.mkdtemp())
>>> out_dir(str(root / "sessions" / "today")).is_dir()
True
>>> out_file(str(root / "new" / "s.mcap")).parent.is_dir()
True
"""

from __future__ import annotations

import os
from pathlib import Path

from rig.errors import UserError

__all__ = ["out_dir", "out_file"]


def out_dir(value: str) -> Path:
    """The output folder ``value``, created with its parents if missing."""
    path = Path(value)
    if path.exists() and not path.is_dir():
        raise UserError(f"{path}: exists and is not a folder (--out names the output folder)")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{path}: cannot create the output folder ({exc.strerror or exc})") from None
    if not os.access(path, os.W_OK):
        raise UserError(f"{path}: output folder is not writable")
    return path


def out_file(value: str) -> Path:
    """The output file ``value``: not a folder, its folder created if missing and writable."""
    path = Path(value)
    if path.is_dir():
        raise UserError(f"{path}: is a folder (--out names the output file here)")
    out_dir(str(path.parent))
    return path
