"""The whole time path against sim truth: twins with offset, drift, latency and jitter → file → capture times."""

import json

import numpy as np
import pytest

from rig.cli.main import main
from rig.record.sim_session import PokeSessionConfig, run_poke_session
from rig.session.doctor import diagnose
from rig.session.reader import SessionReader
from sim.phantom import PhantomConfig
from sim.timing import TimingModel

SMALL = PhantomConfig(width=160, height=120, cellcount=(6, 6, 2))
TIMING = {
    "camera": TimingModel(offset_s=12.5, drift_ppm=80.0, latency_s=0.030, jitter_s=0.004, seed=1),
    "ft": TimingModel(offset_s=-3.2, drift_ppm=-100.0, latency_s=0.002, jitter_s=0.001, seed=2),
    "arm": TimingModel(
        offset_s=7.0, drift_ppm=100.0, latency_s=0.001, jitter_s=0.002, jitter="halfnormal", seed=3
    ),
    "regulator": TimingModel(
        offset_s=1.7, drift_ppm=-60.0, latency_s=0.004, jitter_s=0.003, jitter="uniform", seed=4
    ),
}


@pytest.fixture(scope="module")
def synced(tmp_path_factory):
    path = tmp_path_factory.mktemp("sync") / "s.mcap"
    summary = run_poke_session(path, PokeSessionConfig(seconds=8, phantom=SMALL, timing=TIMING))
    return path, summary


@pytest.fixture(scope="module")
def faulty(tmp_path_factory):
    path = tmp_path_factory.mktemp("faulty") / "f.mcap"
    timing = {
        "ft": TimingModel(offset_s=2.0, jitter_s=0.001, drop_burst_at_s=3.0, drop_burst_s=0.2, seed=5),
        "camera": TimingModel(offset_s=5.0, jitter_s=0.002, reset_at_s=4.0, seed=6),
        # a rate swinging by ±600 ppm every 6 s: no fit of a 6 s session can follow it
        "arm": TimingModel(offset_s=1.0, jitter_s=0.0005, wander_ppm=600.0, wander_period_s=6.0, seed=8),
    }
    run_poke_session(path, PokeSessionConfig(seconds=6, phantom=SMALL, timing=timing))
    return path


def _truth(summary, device):
    return {seq: summary.anchor.to_utc(t) for seq, t in summary.truth[device]}


def test_recovered_capture_times_match_truth_within_half_a_millisecond(synced):
    path, summary = synced
    reader = SessionReader(path)
    for device, topic in (("ft", "/ft/wrench"), ("arm", "/arm/state"), ("regulator", "/regulator/pressure")):
        s = reader.stream(topic)
        truth = _truth(summary, device)
        err = np.abs(s.t_capture_ns - np.array([truth[int(k)] for k in s.seq]))
        assert np.percentile(err, 99) < 0.5e6, (device, np.percentile(err, 99))
        # the receive time alone would be off by the latency plus jitter
        naive = np.abs(s.t_log_ns - np.array([truth[int(k)] for k in s.seq]))
        assert np.median(naive) > 1e6
    cap, seq = reader.frame_times()
    truth = _truth(summary, "camera")
    err = np.abs(cap - np.array([truth[int(k)] for k in seq]))
    assert np.percentile(err, 99) < 0.5e6


def test_alignment_gives_wrench_at_frame_times_with_provenance(synced):
    path, _ = synced
    reader = SessionReader(path)
    t_frames, _ = reader.frame_times()
    aligned = reader.align(
        t_frames, {"wrench": "/ft/wrench", "pressure": "/regulator/pressure"}, max_gap_s=0.05
    )
    w = aligned.values["wrench"]
    assert w.shape == (t_frames.size, 6)
    assert np.nanmax(w[:, 2]) > 5.0  # the poke is visible at frame times
    prov = aligned.provenance["wrench"]
    assert prov["topic"] == "/ft/wrench" and prov["fits"] and prov["left_index"].shape == t_frames.shape
    # the F/T clock ran 100 ppm slow, so host time advances 100 ppm faster than device time
    assert abs(prov["fits"][0]["drift"] - 100e-6) < 5e-6
    # reproducible from the raw file alone: a second reader gives the same numbers
    again = SessionReader(path).align(t_frames, {"wrench": "/ft/wrench"}, max_gap_s=0.05)
    np.testing.assert_array_equal(again.values["wrench"], w)


def test_alignment_marks_gaps_instead_of_inventing_values(faulty):
    reader = SessionReader(faulty)
    t_frames, _ = reader.frame_times()
    aligned = reader.align(t_frames, {"wrench": "/ft/wrench"}, max_gap_s=0.05)
    s = reader.stream("/ft/wrench")
    gap_start = s.t_capture_ns[0] + 2.95e9
    inside = (t_frames > gap_start + 0.1e9) & (t_frames < gap_start + 0.2e9)
    assert inside.any() and np.all(np.isnan(aligned.values["wrench"][inside]))
    assert aligned.provenance["wrench"]["n_gaps"] >= inside.sum()


def test_doctor_passes_a_clean_session_and_flags_drops_and_a_clock_reset(synced, faulty, capsys):
    path, _ = synced
    clean = diagnose(path)
    assert clean.verdict == "pass", clean.reasons
    assert all(q.drift_change_ppm == 0.0 and q.clock_unexplained_ms < 0.5 for q in clean.streams)
    assert "Δrate ppm" in clean.to_text()
    report = diagnose(faulty)
    assert report.verdict == "fail"
    text = " ".join(report.reasons)
    assert "/ft/wrench: 60 samples lost in 1 gaps" in text
    assert "/camera/color: device clock reset or jumped 1 time(s)" in text
    assert "/arm/state: receive delays sit" in text and "no clock model explains" in text
    assert not any(
        r.startswith(("/ft/wrench: receive delays", "/camera/color: receive delays")) for r in report.reasons
    )
    assert main(["doctor", str(faulty), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["verdict"] == "fail" and out["streams"]


def test_doctor_thresholds_file_is_validated(tmp_path, synced, capsys):
    bad = tmp_path / "t.toml"
    bad.write_text("max_drop_fractoin = 0.1\n")
    assert main(["doctor", str(synced[0]), "--thresholds", str(bad)]) == 2
    assert "unknown key 'max_drop_fractoin'" in capsys.readouterr().err
