"""Files where the workers are: a local or shared-filesystem folder, or an fsspec URL (``s3://``, ``memory://``).

A :class:`Storage` is a dataset or report root. Files are written whole under a temporary name and
renamed when complete (``os.replace`` on a local folder, ``fs.mv`` elsewhere), so a reader, a killed
worker or a Ctrl-C never leaves a half-written file under a final name. A task that needs files
on a worker without the root mounted :meth:`fetch`-es them into a local folder first.

>>> import tempfile
>>> s = Storage.at(tempfile.mkdtemp())
>>> s.write_bytes("a/b.txt", b"hi"); s.read_bytes("a/b.txt"), s.exists("a/b.txt"), s.is_local
(b'hi', True, True)
"""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["TMP_PREFIX", "Storage"]

#: temporary names start with this (".tmp-<token>-<name>"); :meth:`Storage.remove_temporaries` finds them
TMP_PREFIX = ".tmp-"


@dataclass(frozen=True)
class Storage:
    """A root folder: a local path (or ``file://`` URL), or any fsspec URL.

    :param url: what the user gave (kept for messages and manifests).
    :param root: the root as the filesystem sees it (a local absolute path, or the URL's path part).
    :param fs: the fsspec filesystem, or None for a local folder (plain ``os`` calls).
    """

    url: str
    root: str
    fs: Any = None

    @classmethod
    def at(cls, url: str | os.PathLike[str]) -> Storage:
        """The storage of a path or URL (``file://`` and plain paths are local)."""
        text = os.fspath(url)
        if "://" not in text or text.startswith("file://"):
            path = text[len("file://") :] if text.startswith("file://") else text
            return cls(url=text, root=str(Path(path).absolute()))
        import fsspec

        fs, root = fsspec.core.url_to_fs(text)
        return cls(url=text, root=root.rstrip("/"), fs=fs)

    @property
    def is_local(self) -> bool:
        """True for a folder of this machine's filesystem (a shared mount counts)."""
        return self.fs is None

    def path(self, rel: str = "") -> str:
        """The full path of ``rel`` under the root (a local path, or the path within the filesystem)."""
        return f"{self.root}/{rel}" if rel else self.root

    def local_path(self, rel: str = "") -> Path:
        """``rel`` as a local Path (local storage only)."""
        if not self.is_local:
            raise ValueError(f"{self.url}: not a local folder")
        return Path(self.path(rel))

    def exists(self, rel: str) -> bool:
        return os.path.exists(self.path(rel)) if self.is_local else bool(self.fs.exists(self.path(rel)))

    def read_bytes(self, rel: str) -> bytes:
        if self.is_local:
            return Path(self.path(rel)).read_bytes()
        return bytes(self.fs.cat_file(self.path(rel)))

    def write_bytes(self, rel: str, data: bytes) -> None:
        """Write a whole file: temporary name, then rename."""
        tmp = self._tmp_name(rel)
        if self.is_local:
            Path(tmp).parent.mkdir(parents=True, exist_ok=True)
            Path(tmp).write_bytes(data)
            os.replace(tmp, self.path(rel))
        else:
            self.fs.pipe_file(tmp, data)
            self.fs.mv(tmp, self.path(rel))

    def put_file(self, local: str | Path, rel: str) -> None:
        """Copy (local storage: move) a finished local file to ``rel``: temporary name, then rename."""
        final = self.path(rel)
        if self.is_local:
            Path(final).parent.mkdir(parents=True, exist_ok=True)
            if os.stat(local).st_dev == os.stat(Path(final).parent).st_dev:
                os.replace(local, final)
                return
            tmp = self._tmp_name(rel)
            shutil.copyfile(local, tmp)
            os.replace(tmp, final)
            return
        tmp = self._tmp_name(rel)
        self.fs.put_file(str(local), tmp)
        self.fs.mv(tmp, final)

    def put_tree(self, local: str | Path, rel: str = "") -> None:
        """Copy every file under a local folder to ``rel`` (one :meth:`put_file` each)."""
        base = Path(local)
        for f in sorted(p for p in base.rglob("*") if p.is_file()):
            sub = f.relative_to(base).as_posix()
            self.put_file(f, f"{rel}/{sub}" if rel else sub)

    def fetch(self, rels: Iterable[str], into: str | Path) -> Path:
        """The files ``rels`` as a local folder: the root itself when local, else copies under ``into``."""
        if self.is_local:
            return Path(self.root)
        dest = Path(into)
        for rel in rels:
            target = dest / rel
            if not target.exists():
                target.parent.mkdir(parents=True, exist_ok=True)
                self.fs.get_file(self.path(rel), str(target))
        return dest

    def sha256(self, rel: str) -> str:
        """sha256 of a file's bytes (hex), read in blocks."""
        import hashlib

        h = hashlib.sha256()
        with open(self.path(rel), "rb") if self.is_local else self.fs.open(self.path(rel), "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        return h.hexdigest()

    def remove(self, rel: str) -> None:
        if self.is_local:
            p = Path(self.path(rel))
            shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)
        elif self.fs.exists(self.path(rel)):
            self.fs.rm(self.path(rel), recursive=True)

    def remove_temporaries(self, folders: Iterable[str]) -> list[str]:
        """Delete what interrupted writers left (names starting with :data:`TMP_PREFIX`) in ``folders``."""
        gone = []
        for folder in folders:
            base = self.path(folder)
            if self.is_local:
                names = os.listdir(base) if os.path.isdir(base) else []
            else:
                names = (
                    [p.rstrip("/").rsplit("/", 1)[-1] for p in self.fs.ls(base, detail=False)]
                    if self.fs.exists(base)
                    else []
                )
            for name in names:
                if name.startswith(TMP_PREFIX):
                    rel = f"{folder}/{name}" if folder else name
                    self.remove(rel)
                    gone.append(rel)
        return gone

    def _tmp_name(self, rel: str) -> str:
        head, _, name = rel.rpartition("/")
        tmp = f"{TMP_PREFIX}{uuid.uuid4().hex[:8]}-{name}"
        return self.path(f"{head}/{tmp}" if head else tmp)
