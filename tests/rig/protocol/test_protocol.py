"""Protocol files: the shipped set loads as the paper's experiments; bad files fail with one clear line."""

import subprocess
import sys

import pytest

from rig.bench_config import load_bench_config
from rig.errors import UserError
from rig.protocol.files import apply_overrides, load_protocol, parse_protocol, shipped_protocols
from rig.protocol.runner import SessionRunner
from rig.protocol.spec import Experiment, ProtocolError, PushMode, Trial


def test_the_papers_set_ships():
    assert shipped_protocols() == [
        "breathing_noise",
        "force_positioning",
        "force_scale",
        "natural_motion",
        "shear",
    ]
    for name in shipped_protocols():
        p = load_protocol(name)
        assert p.experiment.value == name and p.source == f"{name}.toml"
        assert parse_protocol(p.to_mapping(), source="again") == p  # the mapping round-trips


def test_natural_motion_pumps_without_contact():
    p = load_protocol("natural_motion")
    assert p.pumping.enabled and p.pumping.freq_hz == 2.0 and p.pumping.amplitude_bar == 0.15
    assert p.trials == () and p.lead_in_s >= 10.0


def test_force_scale_is_one_point_several_forces():
    p = load_protocol("force_scale")
    assert not p.pumping.enabled
    assert {t.point_mm for t in p.trials} == {(0.0, 0.0)}
    forces = [t.force_n for t in p.trials]
    assert all(t.push_mode is PushMode.FORCE for t in p.trials) and len(set(forces)) == len(forces) >= 3


def test_force_positioning_is_one_force_several_points():
    p = load_protocol("force_positioning")
    assert {t.force_n for t in p.trials} == {4.0}
    assert len({t.point_mm for t in p.trials}) == len(p.trials) >= 4


def test_shear_strokes_with_a_small_normal_force():
    p = load_protocol("shear")
    assert all(t.shear is not None and t.shear.length_mm >= 10 for t in p.trials)
    assert all(t.force_n is not None and t.force_n <= 2.0 for t in p.trials)
    assert p.trials[0].shear.end_point(p.trials[0].point_mm) == pytest.approx((10.0, 0.0))


def test_breathing_noise_pumps_and_pushes_one_point_at_several_depths():
    p = load_protocol("breathing_noise")
    assert p.pumping.enabled
    assert {t.point_mm for t in p.trials} == {(0.0, 0.0)}
    assert sorted(t.depth_mm for t in p.trials) == [1.0, 2.0, 3.0]


def test_quick_keeps_the_structure_and_shortens_it():
    p = load_protocol("force_scale")
    q = p.quick()
    assert q.experiment is Experiment.FORCE_SCALE and len(q.trials) == 2
    assert q.estimated_duration_s() < p.estimated_duration_s() / 2
    assert [t.force_n for t in q.trials] == [2.0, 4.0]


def test_overrides_reach_nested_keys_and_switch_push_mode():
    p = load_protocol(
        "force_scale",
        overrides=[
            "trials.1.depth_mm=2.5",
            "motion.push_speed_mm_s=2",
            "pumping.enabled=true",
            "protocol.repetitions=2",
        ],
    )
    assert p.trials[1].push_mode is PushMode.DEPTH and p.trials[1].depth_mm == 2.5
    assert p.motion.push_speed_mm_s == 2.0 and p.pumping.enabled and p.n_trials == 8
    data = apply_overrides({"a": {"b": 1}}, ["a.c=text with spaces", "a.b=[1, 2]"])
    assert data == {"a": {"b": [1, 2], "c": "text with spaces"}}


def test_trials_inherit_defaults():
    data = {
        "protocol": {"name": "x", "experiment": "force_scale"},
        "defaults": {"force_n": 3.0, "lock_s": 1.0},
        "trials": [{"point_mm": [1, 2]}, {"point_mm": [3, 4], "force_n": 5.0}],
    }
    p = parse_protocol(data, source="x.toml")
    assert [(t.point_mm, t.force_n, t.lock_s) for t in p.trials] == [
        ((1.0, 2.0), 3.0, 1.0),
        ((3.0, 4.0), 5.0, 1.0),
    ]


def test_trial_dataclass_checks_itself():
    with pytest.raises(ValueError, match="exactly one of force_n"):
        Trial(point_mm=(0, 0))
    with pytest.raises(ValueError, match="force_n: expected a number > 0"):
        Trial(force_n=-1.0)


GOOD = """
[protocol]
name = "bad"
experiment = "force_scale"
[pumping]
enabled = false
[[trials]]
point_mm = [0.0, 0.0]
force_n = 2.0
"""


@pytest.mark.parametrize(("change", "key", "expected"), [
    (("force_n = 2.0", "force_n = -2.0"), "trials[0].force_n", "a number > 0"),
    (("force_n = 2.0", "forse_n = 2.0"), "trials[0].forse_n", "one of the known keys"),
    (("force_n = 2.0", "force_n = 2.0\ndepth_mm = 1.0"), "trials[0].force_n", "exactly one of force_n"),
    (("force_n = 2.0", "force_n = 'two'"), "trials[0].force_n", "a number"),
    (("point_mm = [0.0, 0.0]", "point_mm = [0.0]"), "trials[0].point_mm", "an array of 2 numbers"),
    (("enabled = false", "enabled = true\nwaveform = 'triangle'"), "pumping.waveform", "one of ['square', 'sine']"),
    (("enabled = false", "enabled = true\nduty = 1.5"), "pumping.duty", "a fraction in (0, 1)"),
    (("enabled = false", "enabled = 'yes'"), "pumping.enabled", "true or false"),
    (('name = "bad"', 'title = "bad"'), "protocol.title", "one of the known keys"),
    (('name = "bad"\n', 'name = "bad"\nrepetitions = 0\n'), "protocol.repetitions", "an integer >= 1"),
    (('experiment = "force_scale"', 'experiment = "tickle"'), "protocol.experiment", "one of ["),
    (("[[trials]]\npoint_mm = [0.0, 0.0]\nforce_n = 2.0", ""), "trials", "at least one [[trials]] entry"),
    (("force_n = 2.0", "force_n = 2.0\nshear = { direction_deg = 0.0 }"), "trials[0].shear.length_mm",
     "the stroke length"),
    (("force_n = 2.0", "force_n = 2.0\nshear = { length_mm = -3.0 }"), "trials[0].shear.length_mm", "a number > 0"),
    (("force_n = 2.0", "depth_mm = 20.0"), "trials[0].depth_mm", "at most force_control.max_depth_mm"),
    (("force_n = 2.0", "force_n = 2.0\nhold = 'squeeze'"), "trials[0].hold", "one of ['position', 'force']"),
    (("[pumping]", "[pumpin]"), "pumpin", "one of the known keys"),
    (("[[trials]]", "[trials]"), "trials", "an array of tables"),
    (("enabled = false", "enabled = false\nfreq_hz = 0"), "pumping.freq_hz", "a number > 0"),
    (('name = "bad"', 'name = "bad'), "<toml>", "valid TOML"),
])  # fmt: skip
def test_bad_protocol_is_one_line_naming_file_key_and_expectation(tmp_path, change, key, expected):
    path = tmp_path / "bad.toml"
    old, new = change
    assert old in GOOD
    path.write_text(GOOD.replace(old, new, 1), encoding="utf-8")
    with pytest.raises(ProtocolError) as exc:
        load_protocol(path)
    message = str(exc.value)
    assert message.startswith(f"bad.toml: {key}: expected "), message
    assert expected in message and "\n" not in message


@pytest.mark.subprocess
def test_cli_reports_a_bad_protocol_in_one_line_with_exit_2(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace("force_n = 2.0", "force_n = -2.0"), encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, "-m", "rig.cli.run", "run", str(path), "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr == "error: bad.toml: trials[0].force_n: expected a number > 0, got -2.0\n"
    assert list(tmp_path.glob("*.mcap")) == []


def test_unknown_protocol_name_lists_the_shipped_ones():
    with pytest.raises(UserError, match="shipped: breathing_noise, force_positioning"):
        load_protocol("tickle")


@pytest.mark.parametrize(("overrides", "key", "expected"), [
    (["trials.0.point_mm=[50.0, 0.0]"], "trials[0].point_mm", "inside the bench's contact region"),
    (["trials.0.shear={ length_mm = 60.0 }"], "trials[0].shear", "inside the bench's contact region"),
    (["pumping.enabled=true", "pumping.amplitude_bar=0.8"], "pumping.amplitude_bar", "max_pressure_bar = 0.5"),
    (["motion.approach_speed_mm_s=500"], "motion.approach_speed_mm_s", "max_speed_mm_s = 100"),
    (["trials.0.force_n=28"], "trials[0].force_n", "below 80 % of the bench's max_force_n"),
])  # fmt: skip
def test_protocol_that_does_not_fit_the_bench_is_refused_before_anything_moves(
    tmp_path, overrides, key, expected
):
    protocol = load_protocol("force_scale", overrides=overrides)
    with pytest.raises(ProtocolError) as exc:
        SessionRunner(protocol, load_bench_config(), tmp_path)
    assert str(exc.value).startswith(f"force_scale.toml: {key}: expected ") and expected in str(exc.value)
    assert list(tmp_path.iterdir()) == []


def test_a_point_the_arm_cannot_reach_is_refused_naming_the_trial_and_the_point(tmp_path):
    # the arm's base 560 mm from the phantom: (0, 0) is within reach, (15, 0) is 4 mm past it
    text = load_bench_config().source_text or ""
    far = tmp_path / "far_bench.toml"
    moved = text.replace("arm_base_pose = [-400.0,", "arm_base_pose = [-560.0,")
    assert moved != text
    far.write_text(moved, encoding="utf-8")
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(ProtocolError) as exc:
        SessionRunner(load_protocol("force_positioning"), load_bench_config(far), out)
    message = str(exc.value)
    assert message.startswith("force_positioning.toml: trials[1].point_mm: expected a point the arm reaches")
    assert "out of reach (wrist centre 59" in message and message.endswith("got [15.0, 0.0]")
    assert list(out.iterdir()) == []  # refused before any device opened or file was written
    SessionRunner(load_protocol("force_positioning", overrides=["trials=[{ point_mm = [0.0, 0.0] }]"]),
                  load_bench_config(far), out)  # fmt: skip  # the reachable point alone passes
