"""Bench configs: the default runs entirely in sim, real drivers load lazily, bad files fail in one line."""

import subprocess
import sys

import pytest

from drivers.elfin.driver import ElfinConfig
from rig.bench_config import DRIVER_TYPES, BenchConfigError, build_devices, load_bench_config
from rig.errors import UserError
from sim.camera_realism import camera_realism


def test_default_bench_is_all_sim():
    bench = load_bench_config()
    assert bench.all_sim and set(bench.devices) == {"ft", "arm", "regulator", "camera"}
    assert bench.geometry.contact_flange_z_mm == 180.0 and bench.control_rate_hz == 100.0
    assert bench.limits.max_pressure_bar == 0.5 and bench.motion_limits().max_speed_mm_s == 100.0


def test_real_driver_roles_build_their_driver_config(tmp_path):
    path = tmp_path / "bench.toml"
    path.write_text(
        """
[devices.ft]
type = "sim"
[devices.arm]
type = "elfin"
host = "192.168.0.10"
reply_timeout_s = 0.5
[devices.regulator]
type = "sim"
[devices.camera]
type = "none"
""",
        encoding="utf-8",
    )
    bench = load_bench_config(path)
    arm = bench.devices["arm"]
    assert isinstance(arm.config, ElfinConfig) and arm.config.host == "192.168.0.10"
    assert not bench.all_sim and bench.any_sim and "camera" not in bench.devices
    sim = bench.simulated()
    assert sim.all_sim and sim.devices["arm"].options == {}


def test_every_registered_driver_resolves_to_its_role_class():
    from drivers.base import Arm, Camera, ForceTorqueSensor, PressureRegulator

    roles = {"ft": ForceTorqueSensor, "arm": Arm, "regulator": PressureRegulator, "camera": Camera}
    for driver in DRIVER_TYPES.values():
        _, cls = driver.classes()
        assert all(issubclass(cls, roles[role]) for role in driver.roles), driver.name


def test_a_real_bench_builds_every_driver_without_touching_hardware(tmp_path):
    path = tmp_path / "bench.toml"
    path.write_text(
        """
[devices.ft]
type = "sri_m8128"
url = "tcp://192.168.0.108:4008"
[devices.arm]
type = "elfin"
host = "192.168.0.10"
[devices.regulator]
type = "modbus_regulator"
url = "tcp://192.168.0.20:502"
profile = "festo_pgva"
max_pressure_bar = 0.5
[devices.camera]
type = "v4l2"
device = "/dev/video0"
""",
        encoding="utf-8",
    )
    bench = load_bench_config(path)
    assert not bench.any_sim
    devices = build_devices(bench, None)
    assert {role: type(dev).__name__ for role, dev in devices.items()} == {
        "ft": "SriFtSensor",
        "arm": "ElfinArm",
        "regulator": "ModbusRegulator",
        "camera": "V4L2Camera",
    }
    assert [dev.name for dev in devices.values()] == ["ft", "arm", "regulator", "camera"]


def test_registry_imports_nothing_until_used():
    missing = DRIVER_TYPES["elfin"].__class__(
        name="ghost", roles=("arm",), module="drivers.no_such_driver", config_class="C", driver_class="D"
    )
    with pytest.raises(UserError, match="needs drivers.no_such_driver, which cannot be imported"):
        missing.classes()
    assert {"elfin", "modbus_regulator", "realsense", "v4l2", "oak", "sri_m8128"} <= set(DRIVER_TYPES)


BASE = """
[bench]
control_rate_hz = 100.0
[devices.ft]
type = "sim"
[devices.arm]
type = "sim"
[devices.regulator]
type = "sim"
[limits]
max_force_n = 30.0
[geometry]
surface_z_mm = 25.0
"""


@pytest.mark.parametrize(("change", "key", "expected"), [
    (('[devices.arm]\ntype = "sim"', '[devices.arm]\ntype = "kuka"'), "devices.arm.type", "one of ['sim', 'elfin']"),
    (('[devices.arm]\ntype = "sim"', '[devices.arm]\ntype = "none"'), "devices.arm.type", "one of ['sim', 'elfin']"),
    (('[devices.arm]\ntype = "sim"\n', ""), "devices.arm", "a [devices.arm] table"),
    (('[devices.ft]\ntype = "sim"', '[devices.ft]\ntype = "sim"\nrate = 3'), "devices.ft.rate", "known keys"),
    (('[devices.ft]\ntype = "sim"', '[devices.ft]\ntype = "sim"\nrate_hz = -3'), "devices.ft.rate_hz", "> 0"),
    (("max_force_n = 30.0", "max_force_n = -1.0"), "limits.max_force_n", "a number > 0"),
    (("max_force_n = 30.0", "max_force = 1.0"), "limits.max_force", "known keys"),
    (("max_force_n = 30.0", "workspace_min_mm = [0, 0]"), "limits.workspace_min_mm", "an array of 3 numbers"),
    (("max_force_n = 30.0", "workspace_min_mm = [0, 0, 300]"), "limits.workspace_min_mm", "each below"),
    (("max_force_n = 30.0", "stale_ft_s = -0.1"), "limits.stale_ft_s", ">= 0 (0 = off)"),
    (("control_rate_hz = 100.0", "control_rate_hz = 5000.0"), "bench.control_rate_hz", "[1, 1000] Hz"),
    (("control_rate_hz = 100.0", "calibration = 'nowhere.json'"), "bench.calibration", "an existing calibration"),
    (("surface_z_mm = 25.0", "home_pose = [0, 0, 400, 0, 0, 0]"), "geometry.home_pose", "inside the workspace"),
    (("surface_z_mm = 25.0", "contact_region_mm = [10, 0, 0, 10]"), "geometry.contact_region_mm", "x_min < x_max"),
    (('[devices.arm]\ntype = "sim"', '[devices.arm]\ntype = "elfin"\nhost = "h"\nport = 99999'), "devices.arm",
     "valid ElfinConfig options (port must be an int in 1..65535"),
    (('[devices.arm]\ntype = "sim"', '[devices.arm]\ntype = "elfin"'), "devices.arm", "valid ElfinConfig options"),
    (("[geometry]", "[geometri]"), "geometri", "known keys"),
    (("surface_z_mm = 25.0", 'arm_model = "ur5"'), "geometry.arm_model", "one of"),
    (("surface_z_mm = 25.0", "arm_base_pose = [0, 0, 0]"), "geometry.arm_base_pose", "[x, y, z, rx, ry, rz]"),
    (("surface_z_mm = 25.0", "reach_margins = { wrist_deg = -1 }"), "geometry.reach_margins.wrist_deg", ">= 0"),
    (('[devices.arm]\ntype = "sim"', '[devices.arm]\ntype = "sim"\nservo = 1'), "devices.arm.servo", "true or false"),
    (("[limits]", '[devices.camera]\ntype = "sim"\nrealism = "cinematic"\n[limits]'), "devices.camera.realism",
     "one of"),
    (("[limits]", '[devices.camera]\ntype = "sim"\nrealism_seed = -2\n[limits]'), "devices.camera.realism_seed",
     "an integer >= 0"),
])  # fmt: skip
def test_bad_bench_config_is_one_line_naming_file_key_and_expectation(tmp_path, change, key, expected):
    path = tmp_path / "mybench.toml"
    old, new = change
    assert old in BASE
    path.write_text(BASE.replace(old, new, 1), encoding="utf-8")
    with pytest.raises(BenchConfigError) as exc:
        load_bench_config(path)
    message = str(exc.value)
    assert message.startswith(f"mybench.toml: {key}: expected"), message
    assert expected in message and "\n" not in message


def test_the_sim_camera_takes_its_realism_preset_and_seed_from_the_bench(tmp_path):
    from sim.world import SimWorld

    path = tmp_path / "bench.toml"
    path.write_text(BASE + '[devices.camera]\ntype = "sim"\nrealism = "realistic"\nrealism_seed = 9\n', encoding="utf-8")
    bench = load_bench_config(path)
    world = SimWorld(bench.phantom_config({"cellcount": (4, 4, 1), "width": 96, "height": 64}))
    try:
        cam = build_devices(bench, world, seed=1)["camera"]
        assert cam.realism == camera_realism("realistic") and cam.dist_coeffs[0] == cam.realism.k1 != 0
        frames = []
        cam.subscribe(frames.append)
        cam.connect(), cam.start()
        world.run_for(0.2)
        cam.stop()
        assert frames and frames[-1].meta["D"] == [float(d) for d in cam.dist_coeffs]
        assert build_devices(load_bench_config(None), world)["camera"].realism.is_clean  # the default bench
    finally:
        world.close()


def test_calibration_bundle_path_is_resolved_next_to_the_config(tmp_path):
    (tmp_path / "calib.json").write_text("{}", encoding="utf-8")
    path = tmp_path / "bench.toml"
    path.write_text(BASE.replace("control_rate_hz = 100.0", "calibration = 'calib.json'"), encoding="utf-8")
    assert load_bench_config(path).calibration == tmp_path / "calib.json"


@pytest.mark.subprocess
def test_cli_reports_a_bad_bench_config_in_one_line_with_exit_2(tmp_path):
    path = tmp_path / "mybench.toml"
    path.write_text(BASE.replace("max_force_n = 30.0", "max_force_n = 'lots'"), encoding="utf-8")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "rig.cli.run",
            "run",
            "force_scale",
            "--config",
            str(path),
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr == "error: mybench.toml: limits.max_force_n: expected a number, got 'lots'\n"


def test_the_sim_camera_view_and_an_inclusion_come_from_the_sim_phantom_table(tmp_path):
    from sim.views import CAMERA_VIEWS

    path = tmp_path / "bench.toml"
    path.write_text(BASE + '[sim]\nphantom = { view = "oblique", inclusion_mm = [10, 10, 12] }\n', encoding="utf-8")
    cfg = load_bench_config(path).phantom_config()
    assert cfg.camera_pos_m == CAMERA_VIEWS["oblique"]["camera_pos_m"] and cfg.inclusion_mm == (10.0, 10.0, 12.0)
    path.write_text(BASE + '[sim]\nphantom = { view = "sideways" }\n', encoding="utf-8")
    with pytest.raises(UserError, match=r"sim\.phantom: .*view: expected one of oblique, overhead, got 'sideways'"):
        load_bench_config(path).phantom_config()
