"""The calibration bundle: identical bytes on round trip, hash checks, pre-run check, MCAP attachment."""

import datetime as dt
import json

import numpy as np
import pytest

from calibration.bundle import (
    MEDIA_TYPE,
    CalibrationBundle,
    attachment,
    check_bundle,
    load_or_new,
    project_forces,
)
from calibration.errors import BundleIntegrityError, MissingBundleError, StaleBundleError
from calibration.ft_payload import fit_payload, payload_pose_sequence
from calibration.handeye import calibrate_handeye_views, pose_to_matrix
from calibration.projection import AxisMap, ProjectionConfig

T0 = "2025-05-01T09:30:00Z"
NOW = dt.datetime(2025, 5, 3, 9, 30, tzinfo=dt.UTC)  # two days after T0


@pytest.fixture(scope="module")
def full_bundle(scene, intrinsics, handeye_views, center_pose):
    rot, force, torque = [], [], []
    for pose in payload_pose_sequence(center_pose):
        t = pose_to_matrix(pose)
        scene.set_tool_pose(t)
        f, tq = scene.wrench()
        rot.append(t[:3, :3])
        force.append(f)
        torque.append(tq)
    payload = fit_payload(np.array(rot), np.array(force), np.array(torque))
    return (
        CalibrationBundle.new(now=T0)
        .with_section("intrinsics", intrinsics, now=T0)
        .with_section("extrinsics", calibrate_handeye_views(handeye_views, intrinsics=intrinsics), now=T0)
        .with_section("ft_payload", payload, now=T0)
        .with_section("projection", ProjectionConfig(sensor_axes=AxisMap(axes=("+x", "-y", "-z"))), now=T0)
    )


def test_round_trip_is_byte_identical_and_the_hash_matches(full_bundle, tmp_path):
    data = full_bundle.to_bytes()
    back = CalibrationBundle.from_bytes(data)
    assert back.to_bytes() == data
    assert back.sha256 == full_bundle.sha256 == json.loads(data)["sha256"]
    path = full_bundle.save(tmp_path / "calib.json")
    assert path.read_bytes() == data
    loaded = CalibrationBundle.load(path)
    assert loaded.to_bytes() == data
    assert loaded.present == ("intrinsics", "extrinsics", "ft_payload", "projection")
    assert np.array_equal(loaded.extrinsics.T_base_cam, full_bundle.extrinsics.T_base_cam)
    assert loaded.intrinsics.fx == full_bundle.intrinsics.fx
    assert loaded.projection.sensor_axes.axes == ("+x", "-y", "-z")


def test_an_edited_file_is_refused(full_bundle, tmp_path):
    doc = json.loads(full_bundle.to_bytes())
    doc["sections"]["intrinsics"]["data"]["camera_matrix"][0][0] += 1.0
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(BundleIntegrityError, match="edited or corrupted"):
        CalibrationBundle.load(path)
    with pytest.raises(BundleIntegrityError, match="edited or corrupted"):
        check_bundle(path, override=True)  # never overridable


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (b"\xff\xfe", "not a JSON"),
        (b"[1, 2]", "not a surgebench-calibration"),
        (b'{"format": "surgebench-calibration", "version": 99}', "version 99"),
    ],
)
def test_unreadable_bundles(data, match):
    with pytest.raises(BundleIntegrityError, match=match):
        CalibrationBundle.from_bytes(data)


def test_check_passes_a_fresh_complete_bundle(full_bundle, tmp_path):
    path = full_bundle.save(tmp_path / "calib.json")
    check = check_bundle(path, max_age_days=7, now=NOW)
    assert check.ok and not check.overridden
    meta = check.metadata()
    assert meta["calibration_sha256"] == full_bundle.sha256 and meta["calibration_extrinsics_utc"] == T0


def test_check_refuses_a_stale_bundle_unless_overridden(full_bundle, tmp_path):
    path = full_bundle.save(tmp_path / "calib.json")
    with pytest.raises(
        StaleBundleError, match=r"intrinsics calibrated 2\.0 days ago \(limit 1 days\).*rig calibrate"
    ):
        check_bundle(path, max_age_days=1, now=NOW)
    check = check_bundle(path, max_age_days=1, now=NOW, override=True)
    assert not check.ok and check.overridden and len(check.problems) == 2
    assert "calibration_problems" in check.metadata()


def test_check_refuses_a_missing_bundle_or_section(intrinsics, tmp_path):
    missing = tmp_path / "nope.json"
    with pytest.raises(MissingBundleError, match="no calibration bundle at .*rig calibrate intrinsics"):
        check_bundle(missing)
    assert check_bundle(missing, override=True).bundle is None
    partial = (
        CalibrationBundle.new(now=T0).with_section("intrinsics", intrinsics, now=T0).save(tmp_path / "p.json")
    )
    with pytest.raises(MissingBundleError, match="no extrinsics section; run `rig calibrate extrinsics"):
        check_bundle(partial, now=NOW)
    assert check_bundle(partial, require=["intrinsics"], now=NOW).ok


def test_with_section_keeps_the_others_and_redates(full_bundle):
    later = "2025-06-01T00:00:00Z"
    updated = full_bundle.with_section("projection", ProjectionConfig(), now=later)
    assert updated.calibrated_utc["projection"] == later and updated.calibrated_utc["intrinsics"] == T0
    assert updated.created_utc == later and updated.sha256 != full_bundle.sha256
    with pytest.raises(ValueError, match="with_section"):
        full_bundle.with_section("intrinsics", ProjectionConfig())


def test_load_or_new(tmp_path):
    assert load_or_new(tmp_path / "none.json").present == ()


def test_session_attachment_reads_back_identical(full_bundle, tmp_path):
    """Recorded with the lead's recorder, read with the stock MCAP reader."""
    from mcap.reader import make_reader

    from rig.record.recorder import Recorder

    att = attachment(full_bundle)
    assert att.media_type == MEDIA_TYPE and att.name.startswith("calibration/bundle-")
    path = tmp_path / "session.mcap"
    with Recorder(path) as rec:
        rec.add_attachment(*att)
    with open(path, "rb") as fh:
        found = [a for a in make_reader(fh).iter_attachments() if a.name == att.name]
    assert len(found) == 1 and found[0].data == full_bundle.to_bytes()
    assert found[0].media_type == MEDIA_TYPE
    assert CalibrationBundle.from_bytes(found[0].data).sha256 == full_bundle.sha256


def test_project_forces_with_the_bundle(full_bundle, scene, intrinsics):
    from calibration.projection import contact_from_point, force_to_camera, image_force

    r_base_tool = pose_to_matrix((330.0, 20.0, 330.0, 150.0, 20.0, 10.0))[:3, :3]
    tip = np.array([0.33, 0.02, 0.33])
    forces = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    got = project_forces(full_bundle, forces, R_base_tool=r_base_tool, contact_base_m=tip)
    t_base_cam = full_bundle.extrinsics.T_base_cam
    px, depth = contact_from_point(
        tip, T_base_cam=t_base_cam, camera_matrix=intrinsics.camera_matrix, dist_coeffs=intrinsics.dist_coeffs
    )
    f_cam = force_to_camera(
        forces, T_base_cam=t_base_cam, R_base_tool=r_base_tool, config=full_bundle.projection
    )
    want = image_force(
        f_cam,
        contact_px=px,
        depth_m=depth,
        camera_matrix=intrinsics.camera_matrix,
        dist_coeffs=intrinsics.dist_coeffs,
    )
    assert np.allclose(got.uv, want.uv)
    with pytest.raises(MissingBundleError, match="needs the extrinsics, projection section"):
        project_forces(
            CalibrationBundle.new(now=T0).with_section("intrinsics", intrinsics, now=T0),
            forces,
            R_base_tool=r_base_tool,
            contact_base_m=tip,
        )
