"""The simulated bench: the MuJoCo phantom, in-process twins, and protocol-level device simulators.

:mod:`sim.phantom` and :mod:`sim.world` hold the physics; :mod:`sim.twins` the in-process twins of the
four devices; :mod:`sim.devices` the simulators that the real drivers talk to over a pty, TCP or Modbus.
"""

__all__: list[str] = []
