"""The paper's experiments as protocol files (package data); list them with ``rig.protocol.files.shipped_protocols()``."""

__all__: list[str] = []
