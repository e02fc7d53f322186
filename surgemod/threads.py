"""Limit the BLAS thread pools of numpy and scipy at run time (their bundled OpenBLAS builds).

Why: on a small shared machine (2 cores, other processes busy) OpenBLAS's thread hand-offs made an
800 × 20 SVD take 0.28 s instead of 0.25 ms, and the estimator does many small SVD/QR calls.
OPENBLAS_NUM_THREADS only works before numpy loads; this works at any time. When a library or
symbol is not found (another BLAS, another wheel layout) nothing changes and `set_blas_threads`
returns an empty list.
"""

from __future__ import annotations

import ctypes
import glob
import os
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["set_blas_threads", "get_blas_threads", "blas_threads"]

# (wheel library folder, file pattern, getter symbol, setter symbol)
_LIBS = (
    (
        "numpy",
        "libscipy_openblas64_*.so*",
        "scipy_openblas_get_num_threads64_",
        "scipy_openblas_set_num_threads64_",
    ),
    ("scipy", "libscipy_openblas-*.so*", "scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
)


def _handles() -> list[tuple[str, ctypes.CDLL, str, str]]:
    out = []
    for pkg, pattern, get, set_ in _LIBS:
        try:
            mod = __import__(pkg)
        except ImportError:  # pragma: no cover - both are dependencies
            continue
        libdir = os.path.join(os.path.dirname(os.path.dirname(mod.__file__)), f"{pkg}.libs")
        for path in glob.glob(os.path.join(libdir, pattern)):
            try:
                lib = ctypes.CDLL(path)
                getattr(lib, get), getattr(lib, set_)
            except (OSError, AttributeError):
                continue
            out.append((pkg, lib, get, set_))
    return out


def get_blas_threads() -> dict[str, int]:
    """Current thread count of each bundled OpenBLAS found, keyed by package."""
    return {pkg: int(getattr(lib, get)()) for pkg, lib, get, _ in _handles()}


def set_blas_threads(n: int | dict[str, int]) -> list[str]:
    """Set the thread count (one number, or per package); returns the packages it applied to."""
    done = []
    for pkg, lib, _, set_ in _handles():
        value = n.get(pkg) if isinstance(n, dict) else n
        if value is None:
            continue
        fn = getattr(lib, set_)
        fn.argtypes = [ctypes.c_int]
        fn(int(value))
        done.append(pkg)
    return done


@contextmanager
def blas_threads(n: int) -> Iterator[list[str]]:
    """Run a block with `n` BLAS threads, then restore the previous counts."""
    before = get_blas_threads()
    try:
        yield set_blas_threads(n)
    finally:
        set_blas_threads(before)
