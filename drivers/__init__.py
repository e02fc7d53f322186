"""Device drivers: one subpackage per device family, each a codec, a transport and a thin device class.

The shared pieces sit here: :mod:`drivers.base` (lifecycle and samples), :mod:`drivers.transport`,
:mod:`drivers.clock` and :mod:`drivers.limits` (motion limits checked before any command is sent).
"""

__all__: list[str] = []
