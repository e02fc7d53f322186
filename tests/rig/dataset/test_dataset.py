"""The simulated dataset generator: the paper's design, seeds, calibration from the known camera, manifest."""

from __future__ import annotations

import argparse
import json
from collections import Counter

import cv2
import numpy as np
import pytest

from calibration.bundle import CalibrationBundle, project_forces
from rig.cli.dataset import add_parser
from rig.dataset import (
    ENVIRONMENTS,
    DatasetConfig,
    SessionSpec,
    dataset_plan,
    generate_dataset,
    make_calibration_bundle,
    organ_polygon_px,
)
from rig.dataset.plan import load_spec_protocol
from rig.errors import UserError
from rig.session.reader import SessionReader


def test_paper_plan_has_the_papers_design() -> None:
    plan = dataset_plan("paper", seed=3)
    for env, columns in (("phantom", {("static", "normal"), ("static", "shear"), ("pumping", "normal"),
                                      ("pumping", "shear")}),
                         ("exvivo", {("static", "normal"), ("static", "shear"), ("pumping", "normal")})):  # fmt: skip
        mine = [s for s in plan if s.environment == env]
        pokes = [s for s in mine if s.role == "poke"]
        assert len(pokes) == 15
        assert {(s.variant, s.force_type) for s in pokes} == columns  # the paper's table columns
        assert {s.experiment for s in pokes} == {
            "force_scale",
            "shear",
            "force_positioning",
            "breathing_noise",
        }
        assert [s.role for s in mine].count("modes") == 1 and mine[0].role == "modes"
        assert {s.variant for s in mine if s.role == "control"} == {"static", "pumping"}
    seeds = [s.seed for s in plan]
    assert len(set(seeds)) == len(seeds) and seeds[0] == 3000
    assert len({s.name for s in plan}) == len(plan)


@pytest.mark.parametrize("size", ["small", "paper"])
def test_every_planned_protocol_loads_with_its_pumping(size: str) -> None:
    for spec in dataset_plan(size):
        protocol = load_spec_protocol(spec)  # every override parses and validates
        assert protocol.pumping.enabled == (spec.variant == "pumping"), spec.name
        if spec.role == "poke":
            assert protocol.trials and all(t.force_n or t.depth_mm for t in protocol.trials)
            assert (spec.force_type == "shear") == any(t.shear is not None for t in protocol.trials)
    assert Counter(s.environment for s in dataset_plan("small") if s.role == "poke") == {
        "phantom": 4,
        "exvivo": 3,
    }


def test_config_errors_name_the_field() -> None:
    with pytest.raises(UserError, match="size.*'huge'"):
        DatasetConfig(size="huge")
    with pytest.raises(UserError, match="seed"):
        DatasetConfig(seed=-1)
    with pytest.raises(UserError, match="environments.*mars"):
        DatasetConfig(environments=("mars",))
    with pytest.raises(UserError, match="view: expected one of oblique, overhead, got 'sideways'"):
        DatasetConfig(view="sideways")


def test_bundle_from_the_known_camera_projects_like_the_phantom() -> None:
    from sim.phantom import Phantom, PhantomConfig

    ph = Phantom(PhantomConfig(width=320, height=240), render=False)
    try:
        bundle = CalibrationBundle.from_bytes(make_calibration_bundle(ph).to_bytes())  # hash round trip
        tip = np.array([0.005, -0.01, 0.025])
        expected = ph.project_world(tip)[0]
        poly = organ_polygon_px(ph)
    finally:
        ph.close()
    from surgemod.evaluation.groundtruth import CameraModel

    np.testing.assert_allclose(CameraModel.from_bundle(bundle).project(tip)[0], expected, atol=1e-6)  # px
    # the sim sensor reads the tissue's push on the tool (+z when pushing down); negate → force on the tissue,
    # which points down in the world and so down in the image: v (up) < 0
    # (on the image's centre column a vertical force has no u; off it, perspective gives it some)
    centre = np.array([0.0, -0.01, 0.025])
    uv = project_forces(bundle, np.array([[0.0, 0.0, 4.0]]), R_base_tool=np.eye(3), contact_base_m=centre).uv
    assert uv[0, 1] < 0 and abs(uv[0, 0]) < 1e-9 * abs(uv[0, 1])
    assert poly.shape == (4, 2) and np.all((poly > 0) & (poly < [320, 240]))


def test_generate_records_sessions_manifest_and_environment_files(tmp_path) -> None:
    specs = [
        SessionSpec(name="phantom_natural", environment="phantom", role="modes", protocol="natural_motion",
                    experiment="natural_motion", variant="pumping", overrides=("protocol.lead_in_s=1",), seed=11),
        SessionSpec(name="phantom_01_force_scale_static", environment="phantom", role="poke", protocol="force_scale",
                    experiment="force_scale", variant="static", force_type="normal", seed=12,
                    overrides=("protocol.lead_in_s=0.5", "protocol.rest_s=0.3", "defaults={}",
                               "trials=[{point_mm = [5.0, 0.0], force_n = 2.0, lock_s = 0.3}]")),
    ]  # fmt: skip
    lines: list[str] = []
    cfg = DatasetConfig(size="small", seed=4, image_hw=(96, 128), natural_s=2.0, environments=("phantom",))
    result = generate_dataset(tmp_path, cfg, specs=specs, log=lines.append)
    assert result.ok and len(lines) == 2
    doc = json.loads(result.manifest.read_text())
    assert (
        doc["format"] == "surgebench-dataset"
        and doc["complete"]
        and doc["seed"] == 4
        and doc["image_hw"] == [96, 128]
    )
    env = doc["environments"]["phantom"]
    assert env["modes_session"] == "phantom_natural" and "known camera" in env["calibration_source"]
    assert (tmp_path / env["organ_mask"]).is_file()
    bundle = CalibrationBundle.load(tmp_path / env["calibration"])
    assert bundle.sha256 == env["calibration_sha256"] and bundle.intrinsics.image_size == (128, 96)
    poke = doc["sessions"][1]
    assert poke["seed"] == 12 and poke["contact_points_mm"] == [[5.0, 0.0]] and poke["variant"] == "static"
    assert poke["overrides"][-1].startswith("trials=") and poke["status"] == "completed"
    assert doc["tool"]["radius_m"] == 0.005 and doc["tool"]["tip_tool_m"][2] == pytest.approx(-0.155)
    reader = SessionReader(tmp_path / poke["file"])
    assert reader.attachments["calibration/calibration.json"] == (tmp_path / env["calibration"]).read_bytes()
    params = reader.metadata["parameters"]
    assert (
        params["seed"] == "12"
        and params["tag.environment"] == "phantom"
        and params["tag.variant"] == "static"
    )
    assert params["phantom.width"] == "128"
    assert doc["camera_depth"] is True and "/camera/depth" in reader.topics  # depth by default


def test_the_oblique_view_and_the_inclusion_reach_the_sessions_bundle_and_mask(tmp_path) -> None:
    """(Recorded without depth, which also shows ``depth=False`` reaching the camera and the manifest.)"""
    from sim.phantom import Phantom, PhantomConfig

    spec = SessionSpec(name="inclusion_natural", environment="inclusion", role="modes", protocol="natural_motion",
                       experiment="natural_motion", variant="pumping", overrides=("protocol.lead_in_s=0.5",), seed=3)  # fmt: skip
    cfg = DatasetConfig(image_hw=(96, 128), environments=("inclusion",), view="oblique", realism="clean",
                        depth=False)  # fmt: skip
    result = generate_dataset(tmp_path, cfg, specs=[spec], log=lambda _: None)
    assert result.ok
    doc = json.loads(result.manifest.read_text())
    env = doc["environments"]["inclusion"]
    assert doc["camera_view"] == "oblique" and env["phantom"]["view"] == "oblique"
    assert env["phantom"]["inclusion_mm"] == [10.0, 10.0, 12.0]
    ph = Phantom(PhantomConfig(view="oblique", width=128, height=96), render=False)
    rot, pos = ph.camera_pose_world()
    ph.close()
    bundle = CalibrationBundle.load(tmp_path / env["calibration"])
    np.testing.assert_allclose(bundle.extrinsics.T_base_cam[:3, 3], pos, atol=1e-9)
    np.testing.assert_allclose(bundle.extrinsics.T_base_cam[:3, :3], rot, atol=1e-9)
    mask = cv2.imread(str(tmp_path / env["organ_mask"]), cv2.IMREAD_GRAYSCALE)
    assert (mask > 0).mean() > 0.5  # the tissue fills most of an oblique frame
    reader = SessionReader(tmp_path / doc["sessions"][0]["file"])
    assert reader.metadata["parameters"]["phantom.view"] == "oblique"
    assert doc["camera_depth"] is False and "/camera/color" in reader.topics
    assert not [t for t in reader.topics if t.startswith("/camera/depth")]


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="rig")
    add_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(argv)


def test_cli_dry_run_lists_sessions_and_refuses_without_sim(tmp_path, capsys) -> None:
    args = _parse(["dataset", "--sim", "--out", str(tmp_path), "--size", "paper", "--seed", "2", "--dry-run"])
    assert args.func(args) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == len(dataset_plan("paper")) and "seed 2000" in out[0]
    args = _parse(["dataset", "--out", str(tmp_path)])
    with pytest.raises(UserError, match="--sim"):
        args.func(args)
    with pytest.raises(SystemExit):
        _parse(["dataset", "--sim", "--out", str(tmp_path), "--image-size", "big"])
    assert set(ENVIRONMENTS) == {"phantom", "exvivo", "inclusion"}
    args = _parse(["dataset", "--sim", "--out", str(tmp_path), "--environments", "phantom,inclusion", "--dry-run"])
    assert args.func(args) == 0
    out = capsys.readouterr().out.splitlines()
    assert {line.split("_")[0] for line in out} == {"phantom", "inclusion"}  # no ex-vivo session
    with pytest.raises(SystemExit):
        _parse(["dataset", "--sim", "--out", str(tmp_path), "--environments", "phantom,mars"])


def test_a_depth_session_is_asked_for_again_when_the_simulated_depth_model_changes(monkeypatch) -> None:
    """``--resume`` keeps a file only when its request hash matches: a session with depth names the simulator's
    depth model (an older one stepped the depth by whole pixels as the mount swayed), a colour-only one does not."""
    from rig.dataset import generate
    from rig.dataset.digest import spec_sha256

    spec = dataset_plan(DatasetConfig(size="small"))[0]
    env = ENVIRONMENTS[spec.environment]
    now = spec_sha256(generate._request(spec, env, env.phantom, "realistic"))
    colour_only = spec_sha256(generate._request(spec, env, env.phantom, "realistic", depth=False))
    monkeypatch.setattr(generate, "DEPTH_MODEL", generate.DEPTH_MODEL - 1)
    assert spec_sha256(generate._request(spec, env, env.phantom, "realistic")) != now
    assert spec_sha256(generate._request(spec, env, env.phantom, "realistic", depth=False)) == colour_only
