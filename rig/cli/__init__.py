"""The ``rig`` command line: one module per command group, wired together in :mod:`rig.cli.main`."""

__all__: list[str] = []
