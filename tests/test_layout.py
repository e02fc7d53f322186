"""The tree reads as the architecture: one folder per device and per job, small modules, no old names.

These guard the layout the README's map describes: every package says what it is and lists its
public names, modules stay small enough to read, the module paths of the old flat layout are gone
from code and docs alike, and every estimator module is covered by the import-linter contract that
keeps it independent of the evaluation code.
"""

from __future__ import annotations

import ast
import subprocess
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("drivers", "sim", "rig", "calibration", "surgemod")
MAX_MODULE_LINES = 450  # house style: split a module as it passes ~400–500 lines, along named seams

#: dotted names of the flat layout before the job folders (drivers/sri_codec.py, rig/runner.py, ...)
OLD_MODULES = (
    "drivers.sri_codec", "drivers.sri_decoder", "drivers.elfin_codec", "drivers.elfin_dialects",
    "drivers.regulator_profile", "drivers.regulator_registers", "drivers.regulator_config",
    "drivers.regulator_profiles", "drivers.pump", "drivers.waveform", "drivers.camera_common",
    "drivers.camera_realsense", "drivers.camera_v4l2", "drivers.camera_oak", "drivers.camera_list",
    "sim.sri_sim", "sim.elfin_sim", "sim.elfin_fsm", "sim.regulator_sim", "sim.modbus_server",
    "sim.byte_ports", "rig.recorder", "rig.messages", "rig.image_codec", "rig.clockmodel", "rig.recover",
    "rig.sim_session", "rig.reader", "rig.inspect", "rig.doctor", "rig.catalogue", "rig.session_metadata",
    "rig.protocols", "rig.runner", "rig.session_motion", "rig.session_pump", "rig.safety", "rig.preflight",
    "rig.dataset_plan", "rig.cli_arm", "rig.cli_calibrate", "rig.cli_camera", "rig.cli_dataset",
    "rig.cli_ft", "rig.cli_regulator", "rig.cli_run", "rig.demo", "surgemod.groundtruth",
    "surgemod.metrics", "surgemod.eval_session", "surgemod.evaluate", "surgemod.report",
    "surgemod.report_figures",
)  # fmt: skip


def python_files() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def tracked_text_files() -> list[Path]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    suffixes = {".py", ".md", ".toml", ".sh", ".txt", ".json"}
    return [ROOT / f for f in out.split() if Path(f).suffix in suffixes or Path(f).name == "Makefile"]


def test_every_package_says_what_it_is_and_lists_its_names():
    for init in sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("__init__.py")):
        tree = ast.parse(init.read_text(encoding="utf-8"))
        doc = ast.get_docstring(tree)
        assert doc and doc.splitlines()[0].strip(), f"{init.relative_to(ROOT)}: no docstring line"
        names = [t.id for n in tree.body if isinstance(n, ast.Assign | ast.AnnAssign)
                 for t in (n.targets if isinstance(n, ast.Assign) else [n.target]) if isinstance(t, ast.Name)]  # fmt: skip
        assert "__all__" in names, f"{init.relative_to(ROOT)}: no __all__"


@pytest.mark.parametrize("package", ["drivers.sri", "drivers.elfin", "drivers.regulator", "drivers.camera",
                                     "sim.devices", "rig.record", "rig.session", "rig.protocol",
                                     "rig.dataset", "rig.live", "surgemod.evaluation"])  # fmt: skip
def test_job_packages_re_export_their_public_names(package):
    import importlib

    mod = importlib.import_module(package)
    assert len(mod.__all__) >= 2
    for name in mod.__all__:
        assert getattr(mod, name) is not None, f"{package}.{name}"


def test_no_module_is_too_long_to_read():
    long = {str(p.relative_to(ROOT)): n for p in python_files()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES}  # fmt: skip
    assert not long, f"modules over {MAX_MODULE_LINES} lines (split them along their seams): {long}"


def test_old_module_paths_are_gone_from_code_and_docs():
    dotted = {m: m.replace(".", "/") for m in OLD_MODULES}
    found = []
    for path in tracked_text_files():
        if path == Path(__file__).resolve() or not path.is_file():
            continue
        text = path.read_text(encoding="utf-8", errors="replace")
        for mod, slashed in dotted.items():
            for needle in (mod, slashed + ".py", slashed + "/"):
                i = text.find(needle)
                while i >= 0:
                    after = text[i + len(needle) : i + len(needle) + 1]
                    if not (after.isalnum() or after == "_") and (i == 0 or text[i - 1] not in "._/"):
                        found.append(f"{path.relative_to(ROOT)}: {needle}")
                        break
                    i = text.find(needle, i + 1)
    assert not found, found


def test_every_estimator_module_is_kept_apart_from_evaluation():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    contracts = {c["name"]: c for c in config["tool"]["importlinter"]["contracts"]}
    contract = contracts["The estimator never uses its evaluation"]
    assert contract["forbidden_modules"] == ["surgemod.evaluation"]
    estimator = {f"surgemod.{p.stem}" for p in (ROOT / "surgemod").glob("*.py")} - {
        "surgemod.__init__",
        "surgemod.cli",  # the command line registers `surgemod evaluate`
    }
    assert set(contract["source_modules"]) == estimator
