"""``rig sessions``: list recorded sessions with protocol, parameters, duration and quality; filter them."""

import json
import subprocess
import sys

import pytest

from drivers.base import WrenchSample
from rig.cli.run import main as cli_main
from rig.errors import UserError
from rig.protocol.files import parse_protocol
from rig.protocol.run import run_protocol
from rig.record.recorder import Recorder, TimeAnchor
from rig.session.catalogue import filter_sessions, format_table, parse_where, read_entry, scan_sessions

TINY = {"protocol": {"name": "tiny", "experiment": "force_scale", "lead_in_s": 0.1, "rest_s": 0.05},
        "motion": {"hover_mm": 1.0}, "defaults": {"lock_s": 0.05}}  # fmt: skip
FAST = {"cellcount": (4, 4, 1)}


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    root = tmp_path_factory.mktemp("sessions")
    (root / "exvivo").mkdir()
    one = parse_protocol({**TINY, "trials": [{"force_n": 2.0}]}, source="tiny.toml")
    two = parse_protocol(
        {
            **TINY,
            "protocol": {**TINY["protocol"], "name": "tiny_pumped"},
            "pumping": {"enabled": True},
            "trials": [{"depth_mm": 1.0}],
        },
        source="tiny_pumped.toml",
    )
    baseline = parse_protocol(
        {
            "protocol": {"name": "natural_motion", "experiment": "natural_motion", "lead_in_s": 0.3},
            "pumping": {"enabled": True},
        },
        source="nm.toml",
    )
    run_protocol(
        one, None, root, seed=0, camera=False, phantom_overrides=FAST, tags={"environment": "phantom"}
    )
    run_protocol(
        two, None, root, seed=1, camera=False, phantom_overrides=FAST, tags={"environment": "phantom"}
    )
    run_protocol(
        baseline,
        None,
        root / "exvivo",
        seed=2,
        camera=False,
        tags={"environment": "exvivo"},
        phantom_overrides={**FAST, "young_pa": 1.2e6, "texture_style": "exvivo"},
    )
    # a session that `rig doctor` has judged (a quality record), written with the recorder directly
    with Recorder(
        root / "judged.mcap",
        metadata={"protocol": {"name": "manual"}, "quality": {"verdict": "fail"}},
        anchor=TimeAnchor(monotonic_ns=0, utc_ns=0),
    ) as rec:
        for k in range(11):
            rec.write_sample(
                "ft",
                WrenchSample(
                    t_device_ns=k,
                    t_host_ns=k * 100_000_000,
                    seq=k,
                    force_n=(0.0, 0.0, 1.0),
                    torque_nm=(0.0, 0.0, 0.0),
                ),
            )
    (root / "garbage.mcap").write_bytes(b"not an mcap file at all")
    return root


def test_lists_every_session_with_protocol_parameters_duration_and_quality(sessions):
    entries = {e.path.name: e for e in scan_sessions(sessions)}
    assert set(entries) == {
        "tiny_s0_001.mcap",
        "tiny_pumped_s1_001.mcap",
        "natural_motion_s2_001.mcap",
        "judged.mcap",
        "garbage.mcap",
    }
    tiny = entries["tiny_s0_001.mcap"]
    assert (tiny.protocol, tiny.experiment, tiny.status, tiny.quality) == (
        "tiny",
        "force_scale",
        "completed",
        None,
    )
    assert tiny.parameters["trials.0.force_n"] == 2.0 and tiny.parameters["seed"] == 0
    assert tiny.summary == "1 trials, force 2 N, 1 point, pump off"
    assert 0.5 < tiny.duration_s < 10.0
    assert entries["natural_motion_s2_001.mcap"].duration_s == pytest.approx(0.5, abs=0.25)
    judged = entries["judged.mcap"]
    assert judged.quality == "fail" and judged.duration_s == pytest.approx(1.0)
    assert entries["garbage.mcap"].status == "unreadable" and entries["garbage.mcap"].problem


@pytest.mark.parametrize(("protocol", "where", "names"), [
    ("tiny", [], {"tiny_s0_001.mcap"}),
    ("force_scale", [], {"tiny_s0_001.mcap", "tiny_pumped_s1_001.mcap"}),  # by experiment
    (None, ["pumping.enabled=true"], {"tiny_pumped_s1_001.mcap", "natural_motion_s2_001.mcap"}),
    (None, ["force_n=2"], {"tiny_s0_001.mcap"}),  # last dotted part matches any trial
    (None, ["trials.0.depth_mm=1.0"], {"tiny_pumped_s1_001.mcap"}),
    (None, ["tag.environment=exvivo"], {"natural_motion_s2_001.mcap"}),
    (None, ["phantom.young_pa=1200000"], {"natural_motion_s2_001.mcap"}),
    (None, ["seed=1", "status=completed"], {"tiny_pumped_s1_001.mcap"}),
    (None, ["quality=fail"], {"judged.mcap"}),
    ("tiny", ["seed=1"], set()),
])  # fmt: skip
def test_filters_by_protocol_and_parameters(sessions, protocol, where, names):
    found = filter_sessions(scan_sessions(sessions), protocol=protocol, where=parse_where(where))
    assert {e.path.name for e in found} == names


def test_bad_filter_is_a_user_error():
    with pytest.raises(UserError, match="expected KEY=VALUE"):
        parse_where(["force_n"])


def test_table_and_json_from_the_cli(sessions, capsys):
    assert cli_main(["sessions", str(sessions), "--protocol", "natural_motion"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:6] == ["session", "protocol", "status", "dur", "s", "quality"]
    assert (
        table[1].startswith("exvivo/natural_motion_s2_001.mcap") and "pump square 2 Hz 0.15 bar" in table[1]
    )
    assert cli_main(["sessions", str(sessions), "--json", "--where", "seed=0"]) == 0
    (entry,) = json.loads(capsys.readouterr().out)
    assert entry["protocol"] == "tiny" and entry["parameters"]["tag.environment"] == "phantom"
    assert format_table([]) == "no sessions"


def test_one_file_and_a_missing_directory(sessions, tmp_path):
    assert [e.protocol for e in scan_sessions(sessions / "judged.mcap")] == ["manual"]
    with pytest.raises(UserError, match="no such directory"):
        scan_sessions(tmp_path / "nowhere")


def test_a_truncated_session_is_listed_not_fatal(sessions, tmp_path):
    data = (sessions / "tiny_s0_001.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    entry = read_entry(tmp_path / "cut.mcap")
    assert entry.status in ("partial", "unreadable")


@pytest.mark.subprocess
def test_missing_directory_is_one_line_exit_2(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "rig.cli.run", "sessions", str(tmp_path / "nowhere")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and proc.stderr == f"error: {tmp_path / 'nowhere'}: no such directory\n"


def test_doctor_sidecar_verdict_is_listed(tmp_path):
    import json

    from rig.record.recorder import Recorder
    from rig.session.catalogue import read_entry

    path = tmp_path / "s.mcap"
    with Recorder(path, metadata={"protocol": {"name": "force_scale"}}):
        pass
    assert read_entry(path).quality is None
    (tmp_path / "s.mcap.quality.json").write_text(json.dumps({"verdict": "fail", "reasons": ["x"]}))
    assert read_entry(path).quality == "fail"


def test_the_catalogue_says_which_sessions_carry_depth_and_filters_on_it(tmp_path):
    from rig.record.sim_session import PokeSessionConfig, run_poke_session
    from sim.phantom import PhantomConfig

    for name, depth in (("rgbd.mcap", True), ("colour.mcap", False)):
        run_poke_session(tmp_path / name, PokeSessionConfig(seconds=0.3, poke=False, camera_depth=depth,
                                                            phantom=PhantomConfig(width=64, height=48)))  # fmt: skip
    entries = {e.path.name: e for e in scan_sessions(tmp_path)}
    assert entries["rgbd.mcap"].depth and not entries["colour.mcap"].depth
    assert [e.path.name for e in filter_sessions(entries.values(), where=parse_where(["depth=true"]))] == ["rgbd.mcap"]
    lines = format_table(sorted(entries.values(), key=lambda e: e.path.name), root=tmp_path).splitlines()
    assert lines[0].split()[6] == "depth" and lines[1].split()[5] == "-" and lines[2].split()[5] == "yes"
    assert entries["rgbd.mcap"].to_json()["depth"] is True
