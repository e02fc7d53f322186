"""The bench config: which device backs each role, the safety limits, geometry and calibration.

A TOML file (``rig/bench_default.toml`` runs everything in sim)::

    [devices.arm]
    type = "elfin"            # a DRIVER_TYPES name, or "sim"
    host = "192.168.0.10"     # every other key goes to that driver's config class

Real driver classes are imported only when a role uses them, so a missing SDK never breaks the sim
path. Errors are one line naming the file, the key and what was expected.

>>> bench = load_bench_config()
>>> bench.all_sim, bench.devices["ft"].type, bench.limits.max_force_n
(True, 'sim', 30.0)
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from rig.bench_geometry import BenchGeometry
from rig.driver_registry import DriverType
from rig.errors import UserError
from rig.protocol.safety import SafetyLimits
from rig.toml_reader import ProtocolError, TableReader

__all__ = [
    "DRIVER_TYPES",
    "ROLES",
    "BenchConfig",
    "BenchConfigError",
    "BenchGeometry",
    "DeviceSpec",
    "DriverType",
    "load_bench_config",
    "parse_bench_config",
]

#: bench roles; ``camera`` may be left out (or ``type = "none"``)
ROLES: tuple[str, ...] = ("ft", "arm", "regulator", "camera")
REQUIRED_ROLES: tuple[str, ...] = ("ft", "arm", "regulator")


class BenchConfigError(ProtocolError):
    """A bench config file is invalid; the message names the file, the key and what was expected."""




#: type name → where its classes are; the factory in :mod:`rig.protocol.runner` reads it
DRIVER_TYPES: dict[str, DriverType] = {
    d.name: d
    for d in (
        DriverType(
            name="sri_m8128",
            roles=("ft",),
            module="drivers.sri.driver",
            config_class="SriConfig",
            driver_class="SriFtSensor",
        ),
        DriverType(
            name="elfin",
            roles=("arm",),
            module="drivers.elfin.driver",
            config_class="ElfinConfig",
            driver_class="ElfinArm",
        ),
        DriverType(
            name="modbus_regulator",
            roles=("regulator",),
            module="drivers.regulator.driver",
            config_class="RegulatorConfig",
            driver_class="ModbusRegulator",
            name_in_config=True,
        ),
        DriverType(
            name="realsense",
            roles=("camera",),
            module="drivers.camera.realsense",
            config_class="RealSenseConfig",
            driver_class="RealSenseCamera",
        ),
        DriverType(
            name="v4l2",
            roles=("camera",),
            module="drivers.camera.v4l2",
            config_class="V4L2Config",
            driver_class="V4L2Camera",
        ),
        DriverType(
            name="oak",
            roles=("camera",),
            module="drivers.camera.oak",
            config_class="OakConfig",
            driver_class="OakCamera",
        ),
    )
}

#: keys a ``type = "sim"`` role accepts (they go to the sim twin)
SIM_OPTIONS: dict[str, dict[str, type]] = {
    "ft": {"rate_hz": float, "noise_n": float},
    "arm": {"rate_hz": float, "servo": bool},
    "regulator": {"rate_hz": float},
    "camera": {"fps": float, "realism": str, "realism_seed": int, "depth": bool},
}


@dataclass(frozen=True, kw_only=True)
class DeviceSpec:
    """One role: ``type`` ("sim" or a DRIVER_TYPES name), its options and the driver config built from them."""

    role: str
    type: str
    options: dict[str, Any] = field(default_factory=dict)
    config: Any = None

    @property
    def is_sim(self) -> bool:
        return self.type == "sim"


@dataclass(frozen=True, kw_only=True)
class BenchConfig:
    """The whole bench.

    :param control_rate_hz: rate of the control loop and of the safety checks.
    :param max_speed_mm_s, max_acc_mm_s2: motion limits for every arm command.
    :param calibration: calibration bundle (file or directory) attached to each session, or None.
    :param phantom: PhantomConfig overrides for the sim (``cellcount``, ``young_pa``, ``width``, ...).
    """

    name: str = "bench"
    control_rate_hz: float = 100.0
    devices: dict[str, DeviceSpec] = field(default_factory=dict)
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    max_speed_mm_s: float = 100.0
    max_acc_mm_s2: float = 1000.0
    geometry: BenchGeometry = field(default_factory=BenchGeometry)
    calibration: Path | None = None
    phantom: dict[str, Any] = field(default_factory=dict)
    source: str = "<bench>"
    source_text: str | None = field(default=None, repr=False, compare=False)

    @property
    def all_sim(self) -> bool:
        return all(spec.is_sim for spec in self.devices.values())

    @property
    def any_sim(self) -> bool:
        return any(spec.is_sim for spec in self.devices.values())

    def simulated(self) -> BenchConfig:
        """The same bench with every role on its sim twin (``rig run --sim``)."""
        devices = {
            role: DeviceSpec(role=role, type="sim", options=_sim_defaults(role, spec))
            for role, spec in self.devices.items()
        }
        return replace(self, devices=devices)

    def phantom_config(self, overrides: Mapping[str, Any] | None = None) -> Any:
        """The sim's :class:`sim.phantom.PhantomConfig`: the ``[sim] phantom`` table, then ``overrides``."""
        from sim.phantom import PhantomConfig

        values = {
            k: tuple(v) if isinstance(v, list) else v
            for k, v in {**self.phantom, **(overrides or {})}.items()
        }
        try:
            return PhantomConfig(**values)
        except (TypeError, ValueError) as exc:
            raise UserError(f"{self.source}: sim.phantom: expected PhantomConfig fields ({exc})") from None

    def motion_limits(self) -> Any:
        """The :class:`drivers.limits.MotionLimits` every arm command is checked against."""
        from drivers.limits import MotionLimits

        return MotionLimits(
            workspace_min_mm=self.limits.workspace_min_mm,
            workspace_max_mm=self.limits.workspace_max_mm,
            max_speed_mm_s=self.max_speed_mm_s,
            max_acc_mm_s2=self.max_acc_mm_s2,
        )

    def to_mapping(self) -> dict[str, Any]:
        """Plain data for the session metadata."""
        return {
            "name": self.name, "control_rate_hz": self.control_rate_hz, "source": self.source,
            "devices": {r: {"type": s.type, **s.options} for r, s in self.devices.items()},
            "limits": dict(self.limits.__dict__), "max_speed_mm_s": self.max_speed_mm_s,
            "max_acc_mm_s2": self.max_acc_mm_s2, "geometry": dict(self.geometry.__dict__),
            "calibration": str(self.calibration) if self.calibration else None, "phantom": dict(self.phantom),
        }  # fmt: skip


def build_devices(bench: BenchConfig, world: Any, *, seed: int = 0, camera: bool = True) -> dict[str, Any]:
    """The device of every role: the fault-capable sim twin on ``world``, or the registered driver.

    :param world: the :class:`sim.world.SimWorld` behind the sim roles (None when there is none).
    :param seed: seed of the sim F/T noise; ``camera``: False leaves the camera role out.
    """
    devices: dict[str, Any] = {}
    for role, spec in bench.devices.items():
        if role == "camera" and not camera:
            continue
        if not spec.is_sim:
            devices[role] = DRIVER_TYPES[spec.type].make_device(spec.config, role=role)
            continue
        from sim.faults import FaultableArm, FaultableForceTorque, FaultableRegulator
        from sim.twins import SimCamera

        o = spec.options
        if role == "ft":
            devices[role] = FaultableForceTorque(world, name=role, rate_hz=o.get("rate_hz", 300.0),
                                                 noise_n=o.get("noise_n", 0.01), seed=seed)  # fmt: skip
        elif role == "arm":
            mount = bench.geometry.arm_mount()
            devices[role] = FaultableArm(
                world, name=role, rate_hz=o.get("rate_hz", 100.0), limits=bench.motion_limits(),
                servo=bool(o.get("servo", True)), **({"mount": mount} if mount is not None else {}),
            )
        elif role == "regulator":
            devices[role] = FaultableRegulator(world, name=role, rate_hz=o.get("rate_hz", 50.0),
                                               max_pressure_bar=bench.limits.max_pressure_bar)  # fmt: skip
        else:
            from sim.camera_realism import camera_realism

            devices[role] = SimCamera(world, name=role, fps=o.get("fps", 30.0),
                                      realism=camera_realism(o.get("realism", "clean")),
                                      seed=int(o.get("realism_seed", seed)), depth=bool(o.get("depth", True)))  # fmt: skip
    return devices


def _sim_defaults(role: str, spec: DeviceSpec) -> dict[str, Any]:
    """Keep the sim options of a role (rates) when a real role is switched to sim."""
    allowed = SIM_OPTIONS[role]
    return {k: v for k, v in spec.options.items() if k in allowed} if spec.is_sim else {}


_LIMIT_KEYS = [
    "max_force_n",
    "max_torque_nm",
    "max_pressure_bar",
    "workspace_min_mm",
    "workspace_max_mm",
    "stale_ft_s",
    "stale_arm_s",
    "stale_pressure_s",
    "watchdog_s",
    "max_speed_mm_s",
    "max_acc_mm_s2",
]


def parse_bench_config(
    data: Mapping[str, Any], *, source: str = "<bench>", base_dir: Path | None = None, text: str | None = None
) -> BenchConfig:
    """Build a :class:`BenchConfig` from TOML data; errors name ``source`` and the key."""
    try:
        return _parse(data, source=source, base_dir=base_dir, text=text)
    except ProtocolError as exc:
        raise BenchConfigError(exc.source, exc.key, exc.expected, exc.got) from None


def _parse(data: Mapping[str, Any], *, source: str, base_dir: Path | None, text: str | None) -> BenchConfig:
    top = TableReader(source, "", data, ["bench", "devices", "limits", "geometry", "sim"])
    head = top.table("bench", ["name", "control_rate_hz", "calibration"])
    values: dict[str, Any] = {"source": source, "source_text": text}
    if head.has("name"):
        values["name"] = head.string("name")
    rate = head.number("control_rate_hz", 100.0)
    if not 1.0 <= rate <= 1000.0:
        raise head.error("control_rate_hz", "a rate in [1, 1000] Hz", rate)
    values["control_rate_hz"] = rate
    calibration = head.string("calibration", "")
    if calibration:
        path = Path(calibration) if base_dir is None else (base_dir / calibration)
        if not path.exists():
            raise head.error("calibration", "an existing calibration file or directory", calibration)
        values["calibration"] = path

    devices_table = top.table("devices", list(ROLES))
    devices: dict[str, DeviceSpec] = {}
    for role in ROLES:
        if not devices_table.has(role):
            if role in REQUIRED_ROLES:
                raise devices_table.error(
                    role, f'a [devices.{role}] table with type = "sim" or a driver type'
                )
            continue
        raw = devices_table.data[role]
        if not isinstance(raw, Mapping):
            raise devices_table.error(role, "a table", raw)
        spec = _parse_device(source, role, raw)
        if spec is not None:
            devices[role] = spec
    values["devices"] = devices

    lim = top.table("limits", _LIMIT_KEYS)
    limit_values: dict[str, Any] = {}
    for key in _LIMIT_KEYS:
        if not lim.has(key):
            continue
        if key.startswith("workspace"):
            limit_values[key] = lim.numbers(key, 3, what="[x, y, z] in mm")
        elif key in ("max_speed_mm_s", "max_acc_mm_s2"):
            value = lim.number(key)
            if not value > 0:
                raise lim.error(key, "a number > 0", value)
            values[key] = value
        else:
            limit_values[key] = lim.number(key)
    try:
        values["limits"] = SafetyLimits(**limit_values)
    except ValueError as exc:
        key, _, rest = str(exc).partition(": ")
        expected = rest.removeprefix("expected ").rsplit(", got ", 1)[0]
        raise ProtocolError(source, key, expected, limit_values.get(key.rsplit(".", 1)[-1])) from None

    geo = top.table("geometry", ["surface_z_mm", "tool_length_mm", "home_pose", "contact_region_mm", "arm_model",
                                 "arm_base_pose", "arm_flange_rpy_deg", "reach_margins"])
    gv: dict[str, Any] = {}
    for key in ("surface_z_mm", "tool_length_mm"):
        if geo.has(key):
            gv[key] = geo.number(key)
    if geo.has("home_pose"):
        gv["home_pose"] = geo.numbers("home_pose", 6, what="[x, y, z, rx, ry, rz] in mm and deg")
    if geo.has("contact_region_mm"):
        region = geo.numbers("contact_region_mm", 4, what="[x_min, x_max, y_min, y_max] in mm")
        if region[0] >= region[1] or region[2] >= region[3]:
            raise geo.error("contact_region_mm", "x_min < x_max and y_min < y_max", list(region))
        gv["contact_region_mm"] = region
    if geo.has("arm_model"):
        gv["arm_model"] = geo.string("arm_model", choices=["elfin3", "none"])
    if geo.has("arm_base_pose"):
        gv["arm_base_pose"] = geo.numbers("arm_base_pose", 6, what="[x, y, z, rx, ry, rz] in mm and deg")
    if geo.has("arm_flange_rpy_deg"):
        gv["arm_flange_rpy_deg"] = geo.numbers("arm_flange_rpy_deg", 3, what="[rx, ry, rz] in deg")
    if geo.has("reach_margins"):
        keys = ["joint_limit_deg", "wrist_deg", "elbow_deg", "shoulder_mm"]
        m = geo.table("reach_margins", keys)
        margins = []
        for key in keys:
            if m.has(key):
                value = m.number(key)
                if value < 0:
                    raise m.error(key, "a margin >= 0", value)
                margins.append((key, value))
        gv["reach_margins"] = tuple(margins)
    values["geometry"] = geometry = BenchGeometry(**gv)
    home = geometry.home_pose
    for v, lo, hi, axis in zip(
        home[:3], values["limits"].workspace_min_mm, values["limits"].workspace_max_mm, "xyz", strict=True
    ):
        if not lo <= v <= hi:
            raise geo.error(
                "home_pose", f"a pose inside the workspace ({axis} in [{lo:g}, {hi:g}] mm)", list(home)
            )

    sim = top.table("sim", ["phantom"])
    phantom = sim.data.get("phantom", {})
    if not isinstance(phantom, Mapping):
        raise sim.error("phantom", "a table of PhantomConfig overrides", phantom)
    values["phantom"] = dict(phantom)
    return BenchConfig(**values)


def _parse_device(source: str, role: str, raw: Mapping[str, Any]) -> DeviceSpec | None:
    prefix = f"devices.{role}."
    kind = raw.get("type")
    choices = ["sim", "none", *sorted(n for n, d in DRIVER_TYPES.items() if role in d.roles)]
    if kind not in choices or (kind == "none" and role in REQUIRED_ROLES):
        allowed = [c for c in choices if c != "none" or role not in REQUIRED_ROLES]
        raise ProtocolError(source, f"{prefix}type", f"one of {allowed}", kind)
    options = {k: v for k, v in raw.items() if k != "type"}
    if kind == "none":
        return None
    if kind == "sim":
        allowed_keys = SIM_OPTIONS[role]
        t = TableReader(source, prefix, options, list(allowed_keys))
        for key in options:
            if allowed_keys[key] is bool:
                t.boolean(key)
                continue
            if key == "realism":
                from sim.camera_realism import REALISM_PRESETS

                t.string(key, choices=list(REALISM_PRESETS))
                continue
            if key == "realism_seed":
                if not isinstance(options[key], int) or isinstance(options[key], bool) or options[key] < 0:
                    raise t.error(key, "an integer >= 0", options[key])
                continue
            value = t.number(key)
            if not value > 0:
                raise t.error(key, "a number > 0", value)
        return DeviceSpec(role=role, type="sim", options=dict(options))
    driver = DRIVER_TYPES[kind]
    try:
        config = driver.make_config(options, role=role)
    except UserError as exc:
        raise ProtocolError(source, f"{prefix}type", f"an importable driver ({exc})", kind) from None
    except (TypeError, ValueError) as exc:
        raise ProtocolError(
            source, prefix.rstrip("."), f"valid {driver.config_class} options ({_first_line(exc)})", options
        ) from None
    return DeviceSpec(role=role, type=kind, options=dict(options), config=config)


def _first_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__


def load_bench_config(path: str | Path | None = None) -> BenchConfig:
    """Load a bench TOML file; None loads the shipped all-sim default (``rig/bench_default.toml``)."""
    if path is None:
        text = resources.files("rig").joinpath("bench_default.toml").read_text(encoding="utf-8")
        source, base_dir = "bench_default.toml", None
    else:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise UserError(f"{p}: cannot read the bench config ({exc.strerror or exc})") from None
        source, base_dir = p.name, p.parent
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BenchConfigError(source, "<toml>", "valid TOML", str(exc)) from None
    return parse_bench_config(data, source=source, base_dir=base_dir, text=text)
