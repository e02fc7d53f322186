"""The simulated bench at protocol level: real drivers on real transports, physics from one phantom.

``ProtocolSimBench`` runs a paced :class:`~sim.world.SimWorld` and, around it, the three protocol
simulators: the SRI M8128 box on a pseudo-terminal (or TCP), the Elfin controller on loopback TCP
and a Modbus regulator (TCP or RTU on a pseudo-terminal). Their physics is the phantom's:

* the F/T box streams the phantom's raw flange wrench (tool weight included, so tare matters),
* the arm controller's flange trajectory drives the phantom's mocap flange; the welded tool's
  pose is what the controller reports back,
* the regulator's delivered pressure is the phantom chamber's setpoint.

The camera stays an in-process twin on the same world (there is no camera wire protocol to speak).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from drivers.heap import freeze_startup_heap
from sim.devices.elfin import ElfinSimConfig, ElfinSimulator
from sim.devices.regulator import RegulatorSim
from sim.devices.sri import SriSimulator
from sim.phantom import PhantomConfig
from sim.twins import SimCamera
from sim.world import SimWorld


@dataclass(frozen=True, kw_only=True)
class ProtocolSimBenchConfig:
    """What the protocol-level sim bench serves.

    :param phantom: phantom parameters (a coarse grid keeps the paced physics ahead of real time).
    :param ft_tcp: serve the F/T box on TCP (the M8128 Ethernet port) instead of a pseudo-terminal.
    :param regulator_profile: register profile the regulator simulator speaks.
    :param regulator_transport: ``tcp`` (Modbus TCP) or ``rtu`` (Modbus RTU on a pseudo-terminal).
    :param camera: also run the in-process camera twin on the same world.
    """

    phantom: PhantomConfig = field(default_factory=lambda: PhantomConfig(cellcount=(6, 6, 2)))
    ft_tcp: bool = False
    ft_noise_n: float = 0.01
    regulator_profile: str = "festo_pgva"
    regulator_transport: Literal["tcp", "rtu"] = "tcp"
    camera: bool = False
    fps: float = 30.0


class ProtocolSimBench:
    """Start with :meth:`start` (or ``with``); then connect real drivers to :attr:`ft_url`,
    :attr:`arm_host`/:attr:`arm_port` and :attr:`regulator_url`."""

    def __init__(self, config: ProtocolSimBenchConfig | None = None):
        self.config = cfg = config or ProtocolSimBenchConfig()
        self.world = SimWorld(cfg.phantom, render=cfg.camera)
        self.ft_sim = SriSimulator(wrench_source=self._wrench, tcp=cfg.ft_tcp, noise_n=cfg.ft_noise_n)
        self.arm_sim = ElfinSimulator(
            ElfinSimConfig(), flange_sink=self._flange, flange_source=self._tool_pose
        )
        self.regulator_sim = RegulatorSim(
            cfg.regulator_profile, transport=cfg.regulator_transport, pressure_sink=self._pressure
        )
        self.camera = SimCamera(self.world, fps=cfg.fps) if cfg.camera else None
        self._started = False

    # ------------------------------------------------------------------ physics hooks
    def _wrench(self, _t_s: float) -> tuple[float, float, float, float, float, float]:
        with self.world.lock:
            force, torque = self.world.phantom.ft_wrench(include_gravity=True)
        return (*map(float, force), *map(float, torque))  # type: ignore[return-value]

    def _flange(self, pose: tuple[float, ...]) -> None:
        self.world.set_flange(tuple(pose))

    def _tool_pose(self) -> tuple[float, ...]:
        with self.world.lock:
            return self.world.phantom.tool_pose()

    def _pressure(self, pressure_bar: float) -> None:
        with self.world.lock:
            self.world.phantom.set_pressure_pa(max(0.0, pressure_bar) * 1e5)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> ProtocolSimBench:
        freeze_startup_heap()  # the simulators answer in real time: their startup heap took 63-78 ms a full collection
        self.world.start_paced()
        self.ft_sim.start()
        self.arm_sim.start()
        self.regulator_sim.start()
        self._started = True
        return self

    def stop(self) -> None:
        if not self._started:
            return
        self._started = False
        for sim in (self.regulator_sim, self.arm_sim, self.ft_sim):
            try:
                sim.stop()
            except Exception:  # noqa: BLE001 - stop the rest regardless
                pass
        self.world.close()

    def __enter__(self) -> ProtocolSimBench:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ addresses
    @property
    def ft_url(self) -> str:
        return self.ft_sim.port_path

    @property
    def arm_host(self) -> str:
        return self.arm_sim.address[0]

    @property
    def arm_port(self) -> int:
        return int(self.arm_sim.address[1])

    @property
    def regulator_url(self) -> str:
        return self.regulator_sim.url
