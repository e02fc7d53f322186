"""The bench layer: recorder, sessions, safety and the ``rig`` command line."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("surgebench")  # one source of truth: pyproject.toml
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "unknown (not installed)"

__all__ = ["__version__"]
