"""The driver registry: which config and driver classes a bench config's ``type = "..."`` names.

Drivers and their optional SDKs are imported only when a device of that type is built.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from rig.errors import UserError

__all__ = ["DriverType"]


@dataclass(frozen=True, kw_only=True)
class DriverType:
    """One entry of the driver registry: where its config and driver classes live.

    :param roles: roles this driver can fill.
    :param name_in_config: the driver takes its name from its config (``name`` key) instead of ``name=``.
    """

    name: str
    roles: tuple[str, ...]
    module: str
    config_class: str
    driver_class: str
    name_in_config: bool = False

    def classes(self) -> tuple[type, type]:
        """Import the module now and return (config class, driver class)."""
        try:
            module = importlib.import_module(self.module)
        except ImportError as exc:
            raise UserError(
                f"driver type {self.name!r} needs {self.module}, which cannot be imported ({exc})"
            ) from None
        try:
            return getattr(module, self.config_class), getattr(module, self.driver_class)
        except AttributeError as exc:
            raise UserError(f"driver type {self.name!r}: {self.module} has no {exc.name}") from None

    def make_config(self, options: Mapping[str, Any], *, role: str) -> Any:
        """The driver's config object from the TOML keys (``from_mapping`` when the class has one)."""
        config_cls, _ = self.classes()
        values = dict(options)
        if self.name_in_config:
            values.setdefault("name", role)
        builder: Callable[..., Any] = getattr(config_cls, "from_mapping", None) or (lambda d: config_cls(**d))
        return builder(values)

    def make_device(self, config: Any, *, role: str) -> Any:
        """Construct the driver for ``role``."""
        _, driver_cls = self.classes()
        return driver_cls(config) if self.name_in_config else driver_cls(config, name=role)
