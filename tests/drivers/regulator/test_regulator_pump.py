"""The pump scheduler against the pymodbus regulator simulator: edge timing, spectrum, drift, venting.

The timing assertions compare the recorded write time of each setpoint (the stamp the regulator
emits, which is what the recorder stores) with the scheduler's own absolute deadline. The timing runs
serve the simulator from a child process, like a separate device: in-process, its server threads
would compete with the scheduler for the GIL.
"""

from __future__ import annotations

import random
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.base import PressureSample, SafetyError, Sample
from drivers.clock import MONOTONIC
from drivers.regulator.driver import ModbusRegulator, RegulatorConfig, RegulatorModbusError
from drivers.regulator.pump import Pump, PumpReport, dominant_frequency_hz
from drivers.regulator.waveform import SineWave, SquareWave
from sim.devices.regulator import RegulatorSim, RegulatorSimProcess

PROFILES = ["alicat_pc", "festo_pgva", "generic"]
EDGE_TOLERANCE_NS = 5_000_000


def regulator(url: str, profile: str, **options: object) -> ModbusRegulator:
    options.setdefault("max_pressure_bar", 0.2)
    return ModbusRegulator(RegulatorConfig(url=url, profile=profile, **options))  # type: ignore[arg-type]


def steal_ticks() -> int:
    """Clock ticks the hypervisor gave this VM's CPUs to someone else (``steal`` in /proc/stat; 0 if unknown)."""
    try:
        return int(Path("/proc/stat").read_text().split("\n", 1)[0].split()[8])
    except (OSError, IndexError, ValueError):
        return 0


def late_edges(report: PumpReport) -> list[tuple[int, float, float, float]]:
    """(index, offset ms, bus wait ms, wake ms) of every write more than 5 ms off its deadline."""
    off = np.asarray(report.offsets_ns)
    return [
        (int(i), off[i] / 1e6, report.bus_wait_ns[i] / 1e6, report.wake_ns[i] / 1e6)
        for i in np.flatnonzero(np.abs(off) > EDGE_TOLERANCE_NS)
    ]


def pump_square_timed(profile: str, transport: str, seconds: float) -> tuple[PumpReport, list[Sample]]:
    """:func:`pump_square`, run a second time only if a late edge coincided with hypervisor steal time.

    A VM whose CPU is taken away by the host cannot keep any deadline, so such a run says nothing
    about the scheduler; a late edge without steal time fails at once.
    """
    before = steal_ticks()
    report, samples = pump_square(profile, transport, seconds)
    stolen = steal_ticks() - before
    if late_edges(report) and stolen > 0:
        print(
            f"late edges {late_edges(report)} with {stolen} steal ticks (the host paused this VM): run again"
        )
        report, samples = pump_square(profile, transport, seconds)
    return report, samples


def pump_square(profile: str, transport: str, seconds: float) -> tuple[PumpReport, list[Sample]]:
    """Pump the default square wave for ``seconds``; returns the report and every emitted sample."""
    with RegulatorSimProcess(profile, transport=transport, time_constant_s=0.03) as sim:  # type: ignore[arg-type]
        reg = regulator(sim.url, profile)
        samples: list[Sample] = []
        reg.subscribe(samples.append)
        with reg:
            reg.start()
            pump = Pump(reg, SquareWave(), duration_s=seconds)
            pump.start()
            report = pump.wait(timeout_s=seconds + 20.0)
            last = [s for s in samples if isinstance(s, PressureSample) and s.kind == "setpoint"][-1]
            assert last.pressure_bar == 0.0 and last.t_host_ns >= report.start_ns + seconds * 1e9  # it vented
    return report, samples


def check_square_run(
    report: PumpReport, samples: list[Sample], seconds: float, peak_tolerance_hz: float
) -> np.ndarray:
    changes = SquareWave().changes(0.0, seconds)
    setpoints = [s for s in samples if isinstance(s, PressureSample) and s.kind == "setpoint"]
    assert len(setpoints) >= len(changes)
    scheduled = setpoints[: len(changes)]
    assert [s.pressure_bar for s in scheduled] == [c.pressure_bar for c in changes]
    ideal = np.array([report.start_ns + round(c.t_s * 1e9) for c in changes])
    offsets = np.array([s.t_host_ns for s in scheduled]) - ideal
    assert tuple(offsets) == report.offsets_ns and tuple(ideal) == report.deadlines_ns
    late = late_edges(report)
    assert not late, f"late edges (index, offset ms, bus wait ms, wake ms): {late}"
    assert report.skipped == 0
    measured = [s for s in samples if isinstance(s, PressureSample) and s.kind == "measured"]
    t = np.array([s.t_host_ns for s in measured])
    p = np.array([s.pressure_bar for s in measured])
    inside = (t >= report.start_ns) & (t <= report.start_ns + round(seconds * 1e9))
    peak = dominant_frequency_hz(t[inside], p[inside])
    assert peak is not None and abs(peak - 2.0) <= peak_tolerance_hz, f"spectrum peak {peak} Hz"
    assert p.max() <= 0.2  # never above the configured maximum
    return offsets


def jitter_line(label: str, offsets: np.ndarray) -> str:
    a = np.abs(offsets) / 1e6
    return f"{label}: n={a.size} |offset| p50={np.percentile(a, 50):.3f} ms p99={np.percentile(a, 99):.3f} ms max={a.max():.3f} ms"


@pytest.mark.subprocess
@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("transport", ["tcp", "rtu"])
def test_short_square_wave_edges_and_spectrum(profile: str, transport: str) -> None:
    report, samples = pump_square_timed(profile, transport, seconds=2.0)
    offsets = check_square_run(report, samples, 2.0, peak_tolerance_hz=0.1)
    print(jitter_line(f"{profile}/{transport} 2 s", offsets))


@pytest.mark.slow
@pytest.mark.subprocess
@pytest.mark.parametrize(("transport", "profile"), [("tcp", PROFILES[0]), ("rtu", PROFILES[-1])])
def test_10s_square_wave_edges_within_5ms_and_spectrum_peaks_at_2hz(profile: str, transport: str) -> None:
    """Sustained timing, once per transport (every profile × transport runs the 2 s wave above)."""
    report, samples = pump_square_timed(profile, transport, seconds=10.0)
    offsets = check_square_run(report, samples, 10.0, peak_tolerance_hz=0.05)
    assert len(offsets) == 40
    print(jitter_line(f"{profile}/{transport} 10 s", offsets), f"peak={report.measured_peak_hz:.3f} Hz")


class OversleepingClock:
    """The monotonic clock, but every sleep overshoots by a seeded random 0-3 ms."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)

    def now_ns(self) -> int:
        return MONOTONIC.now_ns()

    def sleep_until_ns(self, t_ns: int) -> None:
        MONOTONIC.sleep_until_ns(t_ns + self.rng.randrange(0, 3_000_000))


def test_deadlines_are_absolute_so_lateness_does_not_accumulate() -> None:
    with RegulatorSim("festo_pgva") as sim:
        with regulator(sim.url, "festo_pgva", poll_rate_hz=0.0) as reg:
            wave = SquareWave(freq_hz=10.0)  # 20 edges in 1 s
            pump = Pump(reg, wave, OversleepingClock(seed=7), duration_s=1.0)
            pump.start()
            report = pump.wait(timeout_s=10.0)
    expected = [report.start_ns + round(c.t_s * 1e9) for c in wave.changes(0.0, 1.0)]
    assert list(report.deadlines_ns) == expected
    offsets = np.array(report.offsets_ns)
    # each write is late by one oversleep (< 3 ms + the write itself), never by the sum of earlier ones
    assert offsets.min() >= 0 and offsets.max() < EDGE_TOLERANCE_NS
    assert abs(np.polyfit(np.arange(offsets.size), offsets, 1)[0]) < 100_000  # no trend (< 0.1 ms per edge)


def test_stop_vents_and_reports() -> None:
    with RegulatorSim("alicat_pc") as sim, regulator(sim.url, "alicat_pc") as reg:
        pump = Pump(reg, SquareWave())
        pump.start()
        deadline = time.monotonic() + 5.0
        while not sim.writes or sim.setpoint_bar == 0.0:
            assert time.monotonic() < deadline
            time.sleep(0.005)
        report = pump.stop()
        assert not pump.running and pump.error is None
        assert sim.setpoint_bar == 0.0 and sim.mode == "vent"
        assert report.writes >= 1


def test_an_error_stops_the_pump_and_vents() -> None:
    with RegulatorSim("festo_pgva") as sim, regulator(sim.url, "festo_pgva") as reg:
        reg.start()
        pump = Pump(reg, SquareWave(), duration_s=5.0)
        pump.start()
        deadline = time.monotonic() + 5.0
        while sim.setpoint_bar == 0.0:
            assert time.monotonic() < deadline
            time.sleep(0.005)
        sim.inject(
            "exception", functions=(6,), exception_code=4, count=1
        )  # the next write fails, the vent not
        with pytest.raises(RegulatorModbusError, match="FC06 write of setpoint"):
            pump.wait(timeout_s=5.0)
        assert sim.setpoint_bar == 0.0


def test_waveform_above_the_maximum_is_refused_before_anything_is_sent() -> None:
    with RegulatorSim("festo_pgva") as sim, regulator(sim.url, "festo_pgva", max_pressure_bar=0.1) as reg:
        written = len(sim.writes)
        with pytest.raises(SafetyError, match="waveform peak 0.15 bar is above max_pressure_bar = 0.1 bar"):
            Pump(reg, SquareWave()).start()
        assert len(sim.writes) == written


def test_sine_writes_on_its_grid() -> None:
    with RegulatorSim("generic") as sim, regulator(sim.url, "generic") as reg:
        reg.start()
        wave = SineWave(update_rate_hz=50.0)
        pump = Pump(reg, wave, duration_s=0.5)
        pump.start()
        report = pump.wait(timeout_s=10.0)
    assert report.writes == 25
    assert np.all(np.abs(report.offsets_ns) <= EDGE_TOLERANCE_NS)


def test_an_hour_of_pumping_keeps_a_bounded_history(monkeypatch: pytest.MonkeyPatch) -> None:
    """The report counts every write and sample but keeps only the last ones (the soak's memory)."""
    import drivers.regulator.pump as pump_module

    monkeypatch.setattr(pump_module, "HISTORY_WRITES", 10)
    monkeypatch.setattr(pump_module, "HISTORY_SAMPLES", 5)  # 0.5 s of ~48 Hz reads: far more, on a slow machine too
    with RegulatorSim("generic") as sim, regulator(sim.url, "generic") as reg:
        reg.start()
        pump = Pump(reg, SineWave(update_rate_hz=50.0), duration_s=0.5)
        pump.start()
        report = pump.wait(timeout_s=10.0)
    assert report.writes == 25 and len(report.offsets_ns) == len(report.deadlines_ns) == 10
    assert report.deadlines_ns == tuple(sorted(report.deadlines_ns))  # the last ten, in order
    assert report.measured_samples > 5 and "(last 10)" in report.summary()


def test_dominant_frequency_of_a_synthetic_irregular_signal() -> None:
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.015, 0.025, size=500))
    v = np.where((t * 2.0) % 1.0 < 0.5, 0.15, 0.0) + rng.normal(0, 0.005, t.size)
    assert dominant_frequency_hz((t * 1e9).astype(np.int64), v) == pytest.approx(2.0, abs=0.02)
    assert dominant_frequency_hz(np.arange(5), np.zeros(5)) is None
