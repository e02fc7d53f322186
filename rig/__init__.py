"""The bench layer: recorder, sessions, safety and the ``rig`` command line."""

__version__ = "0.1.0"
__all__ = ["__version__"]
