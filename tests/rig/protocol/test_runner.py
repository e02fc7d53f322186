"""The session runner end to end in sim: every shipped protocol from the CLI, checked against the file;
force pushes reach their target within 10 %; pause, abort and Ctrl-C leave a retracted, vented bench and
a readable file; runs are deterministic and work on a stiffer "ex-vivo-like" phantom too.
"""

import json
import signal
import subprocess
import sys

import numpy as np
import pytest
from protocol_testkit import read_session, run_full_shipped, write_fast_bench

from rig.bench_config import load_bench_config
from rig.cli.run import main as cli_main
from rig.protocol.files import load_protocol, parse_protocol, shipped_protocols
from rig.protocol.run import run_protocol
from rig.protocol.runner import SessionRunner
from rig.protocol.spec import PushMode
from rig.session.inspect import inspect_session

CONTACT_Z = 180.0  # flange height at first contact with the rest surface (25 mm slab top + 155 mm tool)
HOME = (0.0, 0.0, 185.0)


@pytest.fixture(scope="module")
def fast_bench(tmp_path_factory):
    return write_fast_bench(tmp_path_factory.mktemp("bench"))


def expected_phases(protocol):
    names = ["rest"]
    for _, _, t in protocol.iter_trials():
        names += (
            ["approach", "push", "lock"] + (["shear"] if t.shear else []) + ["release", "retract", "rest"]
        )
    return names


def check_session_matches_protocol(path, protocol):
    """Phases, forces and pressure in the file agree with what the protocol asked for."""
    s = read_session(path)
    assert s.metadata["protocol"]["name"] == protocol.name
    assert s.metadata["session_result"]["status"] == "completed"
    assert json.loads(s.metadata["protocol"]["mapping"]) == protocol.to_mapping()
    windows = s.phase_windows()
    assert [w[0] for w in windows] == expected_phases(protocol)

    # pressure: the waveform while pumping, nothing otherwise, vented at the end
    if protocol.pumping.enabled:
        high = s.setpoint[s.setpoint[:, 1] > 0]
        assert set(np.round(s.setpoint[:, 1], 6)) == {0.0, protocol.pumping.amplitude_bar}
        periods = np.diff(high[:, 0])
        assert np.abs(periods - 1 / protocol.pumping.freq_hz).max() < 0.011  # edges land on control ticks
        assert s.pressure[:, 1].max() == pytest.approx(protocol.pumping.amplitude_bar, abs=0.01)
    else:
        assert (s.setpoint[:, 1] == 0).all() and s.pressure[:, 1].max() < 1e-3
    assert s.setpoint[-1, 1] == 0.0 and s.pressure[-1, 1] < 0.01

    trials = [t for _, _, t in protocol.iter_trials()]
    locks = [(t0, t1) for name, t0, t1 in windows if name == "lock"]
    assert len(locks) == len(trials)
    lock_forces = []
    for trial, (t0, t1) in zip(trials, locks, strict=True):
        fz = s.fz_between(t0, t1)
        z = s.pose[(s.pose[:, 0] >= t0) & (s.pose[:, 0] < t1), 3]
        x, y = trial.point_mm
        assert np.abs(s.pose[(s.pose[:, 0] >= t0) & (s.pose[:, 0] < t1), 1:3] - (x, y)).max() < 0.5
        if trial.push_mode is PushMode.FORCE:
            assert abs(fz.mean() - trial.force_n) <= 0.10 * trial.force_n, (trial, fz.mean())
        else:
            assert np.abs(z - (CONTACT_Z - trial.depth_mm)).max() < 0.2
        lock_forces.append(fz.mean())
    depth_trials = [
        (t.depth_mm, f) for t, f in zip(trials, lock_forces, strict=True) if t.depth_mm is not None
    ]
    if len(depth_trials) > 1:  # deeper pushes load the phantom more
        assert [f for _, f in sorted(depth_trials)] == sorted(f for _, f in depth_trials)

    strokes = [(t0, t1) for name, t0, t1 in windows if name == "shear"]
    for trial, (t0, t1) in zip([t for t in trials if t.shear], strokes, strict=True):
        inside = (s.pose[:, 0] >= t0) & (s.pose[:, 0] < t1)
        moved = s.pose[inside][-1, 1:3] - s.pose[inside][0, 1:3]
        direction = np.radians(trial.shear.direction_deg)
        assert moved == pytest.approx(
            trial.shear.length_mm * np.array([np.cos(direction), np.sin(direction)]), abs=1.0
        )
        w = s.wrench[(s.wrench[:, 0] >= t0) & (s.wrench[:, 0] < t1)]
        assert w[:, 3].mean() == pytest.approx(trial.force_n, rel=0.3)  # normal force held by the loop
        drag = w[:, 1:3].mean(axis=0) @ np.array([np.cos(direction), np.sin(direction)])
        assert drag < -0.3  # friction opposes the stroke

    if not trials:  # natural motion: no contact at all, the tool stays parked
        assert np.abs(s.wrench[:, 3]).max() < 0.2
        assert np.abs(s.pose[:, 1:4] - HOME).max() < 0.1
    final = s.pose[-1, 1:4]
    assert final == pytest.approx(HOME, abs=0.1)
    return s


@pytest.mark.parametrize("name", shipped_protocols())
def test_shipped_protocol_runs_end_to_end_from_the_cli(tmp_path, fast_bench, name, capsys):
    rc = cli_main(["run", name, "--quick", "--config", str(fast_bench), "--out", str(tmp_path), "--seed", "3",
                   "--quiet"])  # fmt: skip
    assert rc == 0
    (path,) = tmp_path.glob("*.mcap")
    assert path.name == f"{name}_s3_001.mcap" and str(path) in capsys.readouterr().out
    s = check_session_matches_protocol(path, load_protocol(name).quick())
    assert (
        s.metadata["parameters"]["seed"] == "3"
        and s.metadata["parameters"]["phantom.cellcount"] == "[6, 6, 2]"
    )


@pytest.mark.slow
def test_every_full_shipped_protocol_on_the_default_bench(tmp_path):
    """Each shipped protocol at full length on the default bench, two at a time (one process per core)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    names = shipped_protocols()
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        results = list(pool.map(run_full_shipped, names, [str(tmp_path / n) for n in names]))
    assert [r[0] for r in results] == names
    for name, path, ok, settled in results:
        assert ok, name
        check_session_matches_protocol(path, load_protocol(name))
        assert all(settled), name


def test_protocol_bench_and_calibration_files_are_attached(tmp_path, fast_bench):
    (tmp_path / "calib").mkdir()
    (tmp_path / "calib" / "intrinsics.json").write_text('{"K": [1, 0, 0]}', encoding="utf-8")
    bench = tmp_path / "bench.toml"
    bench.write_text(
        fast_bench.read_text().replace('name = "fast-sim"', 'name = "fast-sim"\ncalibration = "calib"')
    )
    result = run_protocol(load_protocol("natural_motion").quick(), bench, tmp_path, camera=False)
    assert set(inspect_session(result.path).attachments) == {
        "protocol.toml",
        "bench.toml",
        "calibration/intrinsics.json",
    }


def test_camera_frames_are_recorded_at_their_rate(tmp_path):
    bench = tmp_path / "bench.toml"
    write_fast_bench(tmp_path, '[devices.camera]\ntype = "sim"\nfps = 30.0\n')
    text = bench.read_text().replace(
        "cellcount = [6, 6, 2] }", "cellcount = [4, 4, 1], width = 64, height = 48 }"
    )
    bench.write_text(text)
    result = run_protocol(load_protocol("natural_motion").quick(), bench, tmp_path)
    info = {t.topic: t for t in inspect_session(result.path).topics}
    assert info["/camera/color"].rate_hz == pytest.approx(30.0, rel=0.02)
    assert info["/camera/color"].count == pytest.approx(30 * result.session_s, abs=2)


TINY = {"protocol": {"name": "tiny", "lead_in_s": 0.2, "rest_s": 0.1},
        "motion": {"hover_mm": 2.0}, "trials": [{"force_n": 3.0, "lock_s": 0.3}]}  # fmt: skip


def test_same_seed_same_session_and_the_seed_is_the_noise(tmp_path):
    protocol = parse_protocol(TINY, source="tiny.toml")
    runs = [run_protocol(protocol, None, tmp_path, seed=seed, camera=False, phantom_overrides={"cellcount": [4, 4, 1]})
            for seed in (5, 5, 6)]  # fmt: skip
    a, b, c = (read_session(r.path).wrench for r in runs)
    assert np.array_equal(a, b)
    assert a.shape == c.shape and not np.array_equal(a[:, 3], c[:, 3])
    assert [r.path.name for r in runs] == ["tiny_s5_001.mcap", "tiny_s5_002.mcap", "tiny_s6_001.mcap"]


def test_exvivo_like_phantom_and_tags_are_recorded(tmp_path):
    protocol = parse_protocol(TINY, source="tiny.toml")
    exvivo = {"young_pa": 1.2e6, "texture_style": "exvivo", "texture_seed": 7, "cellcount": (4, 4, 1)}
    result = run_protocol(
        protocol,
        None,
        tmp_path,
        camera=False,
        phantom_overrides=exvivo,
        tags={"environment": "exvivo", "dataset": "small"},
        name="ev",
    )
    (push,) = result.pushes
    assert push.settled and abs(push.lock_force_n - 3.0) <= 0.3
    params = read_session(result.path).metadata["parameters"]
    assert params["phantom.young_pa"] == "1200000.0" and params["phantom.texture_style"] == "exvivo"
    assert params["tag.environment"] == "exvivo" and params["trials.0.force_n"] == "3.0"
    assert result.counts["/ft/wrench"] > 0 and result.dropped == {}


def test_pause_holds_at_the_next_phase_boundary(tmp_path):
    protocol = parse_protocol(TINY, source="tiny.toml")
    seen = {}

    def progress(p):
        if p.phase == "lock" and not p.paused and "holding_since" not in seen:
            runner.pause()  # honoured at the end of the lock
        if p.holding:
            seen.setdefault("holding_since", p.t_s)
            if p.t_s >= seen["holding_since"] + 0.8:
                runner.resume()

    runner = SessionRunner(protocol, load_bench_config(), tmp_path, camera=False, progress=progress,
                           phantom_overrides={"cellcount": (4, 4, 1)})  # fmt: skip
    with runner:
        result = runner.run()
    assert result.ok
    s = read_session(result.path)
    t_pause, t_resume = s.first("pause")[0], s.first("resume")[0]
    lock = next(w for w in s.phase_windows() if w[0] == "lock")
    release = next(w for w in s.phase_windows() if w[0] == "release")
    assert lock[2] - lock[1] - (t_resume - t_pause) == pytest.approx(
        0.3, abs=0.011
    )  # the lock itself is 0.3 s
    assert t_resume - t_pause >= 0.7 and release[1] == pytest.approx(t_resume, abs=1e-6)
    assert s.first("pause")[3] == "before release"


def test_abort_mid_push_retracts_vents_and_closes(tmp_path):
    protocol = load_protocol("breathing_noise", overrides=["motion.push_speed_mm_s=1"]).quick()

    def progress(p):
        if p.phase == "push" and p.fz_n > 2.0:
            runner.request_abort("test abort")

    runner = SessionRunner(protocol, load_bench_config(), tmp_path, camera=False, progress=progress,
                           phantom_overrides={"cellcount": (4, 4, 1)})  # fmt: skip
    with runner:
        result = runner.run()
    assert result.status == "aborted"
    assert [p.name for p in result.phases][-3:] == ["push", "release", "retract"]
    check_aborted_file(result.path)


def test_a_bare_ctrl_c_aborts_safely_then_reaches_the_caller(tmp_path):
    """With no signal handler (a script, a dataset) the session stops like an abort and the caller stops too."""
    protocol = load_protocol("breathing_noise", overrides=["motion.push_speed_mm_s=1"]).quick()

    def progress(p):
        if p.phase == "push" and p.fz_n > 2.0:
            raise KeyboardInterrupt  # what Python's default SIGINT handler raises

    runner = SessionRunner(protocol, load_bench_config(), tmp_path, camera=False, progress=progress,
                           phantom_overrides={"cellcount": (4, 4, 1)})  # fmt: skip
    with pytest.raises(KeyboardInterrupt), runner:
        runner.run()
    assert runner.result is not None and runner.result.status == "aborted"
    check_aborted_file(runner.result.path)


def check_aborted_file(path):
    s = read_session(path)  # readable with the stock reader
    assert s.metadata["session_result"]["status"] == "aborted"
    t_abort = s.first("abort")[0]
    push = [w for w in s.phase_windows() if w[0] == "push"][-1]
    assert push[1] < t_abort <= push[2]
    assert s.fz_between(push[1], t_abort).max() > 1.0  # it was in contact when aborted
    assert s.pose[-1, 1:4] == pytest.approx(HOME, abs=0.1)  # retracted
    assert not s.state[-1][1]  # not moving
    assert s.setpoint[-1, 1] == 0.0 and s.pressure[-1, 1] < 0.01  # vented
    assert not [p for t, p in s.setpoint if t > t_abort and p > 0]


@pytest.mark.subprocess
def test_ctrl_c_mid_push_leaves_arm_retracted_regulator_vented_and_a_readable_file(tmp_path, fast_bench):
    cmd = [
        sys.executable,
        "-m",
        "rig.cli.run",
        "run",
        "breathing_noise",
        "--quick",
        "--config",
        str(fast_bench),
        "--out",
        str(tmp_path),
        "--set",
        "motion.push_speed_mm_s=1",
        "--set",
        "trials.0.depth_mm=3",
        "--no-camera",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    try:
        for line in proc.stderr:  # one line per phase and per second of session time
            lines.append(line)
            if " push " in line and float(line.split("Fz")[1].split("N")[0]) > 1.0:
                break  # in contact
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, "".join(lines) + err
    assert "aborted" in out
    (path,) = tmp_path.glob("*.mcap")
    check_aborted_file(path)
    assert "retract" in err


@pytest.mark.parametrize(
    ("trial", "pumping"),
    [({"depth_mm": 1.0, "lock_s": 0.3}, True), ({"force_n": 3.0, "lock_s": 0.3}, False)],
    ids=["depth", "force"],
)
def test_real_time_path_with_the_elfin_driver_on_its_controller_simulator(tmp_path, trial, pumping):
    """Mixed bench: the real Elfin TCP driver against its simulator, other roles on sim twins paced in real time.

    The Elfin refuses a move while moving, so force control falls back to one short move per finished step.
    """
    from sim.devices.elfin import ElfinSimConfig, ElfinSimulator

    holder = {}

    def flange_sink(pose):
        if holder.get("world") is not None:
            holder["world"].set_flange(pose)

    with ElfinSimulator(ElfinSimConfig(powered=True), flange_sink=flange_sink) as controller:
        host, port = controller.address
        bench = tmp_path / "bench.toml"
        bench.write_text(
            f"""
[devices.ft]
type = "sim"
[devices.arm]
type = "elfin"
host = "{host}"
port = {port}
[devices.regulator]
type = "sim"
[limits]  # real time on a shared machine: allow 2 s of scheduler silence (trips are tested elsewhere)
stale_ft_s = 2.0
stale_arm_s = 2.0
watchdog_s = 2.0
stale_pressure_s = 2.0
[sim]
phantom = {{ cellcount = [4, 4, 1] }}
""",
            encoding="utf-8",
        )
        protocol = parse_protocol({"protocol": {"name": "tinyreal", "lead_in_s": 0.3, "rest_s": 0.1},
                                   "pumping": {"enabled": pumping}, "motion": {"hover_mm": 2.0},
                                   "trials": [trial]}, source="tinyreal.toml")  # fmt: skip
        runner = SessionRunner(protocol, load_bench_config(bench), tmp_path, sim=False)
        with runner:
            holder["world"] = runner.world
            result = runner.run()
    assert result.status == "completed" and result.backend == "mixed", result.trip
    s = read_session(result.path)
    assert [w[0] for w in s.phase_windows()] == expected_phases(protocol)
    lock = next(w for w in s.phase_windows() if w[0] == "lock")
    fz = s.fz_between(lock[1], lock[2])
    if "depth_mm" in trial:
        z = s.pose[(s.pose[:, 0] >= lock[1]) & (s.pose[:, 0] < lock[2]), 3]
        assert np.abs(z - (CONTACT_Z - 1.0)).max() < 0.2 and fz.mean() > 1.0
        assert s.pressure[:, 1].max() == pytest.approx(0.15, abs=0.01)
    else:
        assert abs(fz.mean() - 3.0) <= 0.3
    assert s.pressure[-1, 1] < 0.01
    assert s.pose[-1, 1:4] == pytest.approx(HOME, abs=0.1)


@pytest.mark.parametrize("part", ["sim world pacer", "recorder writer"])
def test_a_ctrl_c_before_a_worker_thread_starts_leaves_the_stop_path_working(part, tmp_path, monkeypatch):
    """A Ctrl-C between creating a thread and starting it must reach the caller, not become a RuntimeError."""
    import threading

    from rig.record.recorder import Recorder, TimeAnchor
    from sim.phantom import PhantomConfig
    from sim.world import SimWorld

    real_start = threading.Thread.start

    def interrupted(self):
        raise KeyboardInterrupt

    if part == "sim world pacer":
        thing = SimWorld(PhantomConfig(cellcount=(4, 4, 1)), render=False)
        begin, end = thing.start_paced, thing.stop_paced
    else:
        thing = Recorder(tmp_path / "s.mcap", anchor=TimeAnchor(monotonic_ns=0, utc_ns=0))
        begin, end = thing.open, thing.close
    monkeypatch.setattr(threading.Thread, "start", interrupted)
    with pytest.raises(KeyboardInterrupt):
        begin()
    monkeypatch.setattr(threading.Thread, "start", real_start)
    end()  # before drivers.threads.join_started: "cannot join thread before it is started"
    if part == "recorder writer":
        assert inspect_session(tmp_path / "s.mcap") is not None  # the file is finished and readable


def test_a_force_push_that_never_settles_is_reported_naming_the_trial(tmp_path, fast_bench, capsys):
    """The session goes on (its data is recorded), but the CLI says which trial missed its force."""
    toml = tmp_path / "never_settles.toml"
    toml.write_text('[protocol]\nname = "never_settles"\nlead_in_s = 0.2\nrest_s = 0.1\n[motion]\nhover_mm = 2.0\n'
                    "[force_control]\nsettle_s = 1.0\ntimeout_s = 0.4\n"  # can never hold 1 s within 0.4 s
                    "[[trials]]\nforce_n = 3.0\nlock_s = 0.2\n", encoding="utf-8")  # fmt: skip
    assert cli_main(["run", str(toml), "--config", str(fast_bench), "--out", str(tmp_path), "--no-camera", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "warning: trial 0: the force never settled at 3 N" in err and err.count("warning: trial") == 1
    ok = run_protocol(parse_protocol(TINY, source="tiny.toml"), fast_bench, tmp_path / "ok", camera=False)
    assert ok.unsettled == () and all(p.settled for p in ok.pushes)
