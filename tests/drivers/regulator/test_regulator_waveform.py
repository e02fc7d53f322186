"""Waveforms: values and change times are pure, integer-indexed (no drift), and validated."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.regulator.waveform import SineWave, SquareWave, TableWave, load_table_csv


def test_square_defaults_are_2hz_015bar_half_duty() -> None:
    wave = SquareWave()
    assert (wave.freq_hz, wave.amplitude_bar, wave.duty, wave.offset_bar) == (2.0, 0.15, 0.5, 0.0)
    changes = wave.changes(0.0, 10.0)
    assert len(changes) == 40
    assert [c.t_s for c in changes[:4]] == [0.0, 0.25, 0.5, 0.75]
    assert [c.pressure_bar for c in changes[:4]] == [0.15, 0.0, 0.15, 0.0]
    # far from the start the times are still exact multiples (k × period), not accumulated sums
    late = wave.changes(3600.0, 3600.6)
    assert [c.t_s for c in late] == [3600.0, 3600.25, 3600.5]


def test_square_duty_offset_and_windows_join_without_gaps() -> None:
    wave = SquareWave(freq_hz=1.0, amplitude_bar=0.1, duty=0.2, offset_bar=0.05)
    assert wave.value(0.1) == pytest.approx(0.15) and wave.value(0.5) == pytest.approx(0.05)
    assert (wave.min_bar, wave.max_bar) == (pytest.approx(0.05), pytest.approx(0.15))
    whole = wave.changes(0.0, 5.0)
    pieces = [c for k in range(5) for c in wave.changes(float(k), float(k + 1))]
    assert whole == pieces
    assert [c.t_s for c in whole[:3]] == [0.0, pytest.approx(0.2), 1.0]


def test_square_values_agree_with_changes() -> None:
    wave = SquareWave(freq_hz=3.0, duty=0.3)
    for change in wave.changes(0.0, 2.0):
        assert wave.value(change.t_s + 1e-6) == change.pressure_bar


def test_sine_spans_offset_to_offset_plus_amplitude_on_a_grid() -> None:
    wave = SineWave(freq_hz=2.0, amplitude_bar=0.15, offset_bar=0.01, update_rate_hz=40.0)
    changes = wave.changes(0.0, 1.0)
    assert len(changes) == 40
    assert changes[0] == (0.0, pytest.approx(0.01))
    assert changes[5] == (0.125, pytest.approx(0.01 + 0.075))
    assert changes[10] == (0.25, pytest.approx(0.16))
    values = np.array([wave.value(t) for t in np.linspace(0, 1, 1001)])
    assert values.min() >= 0.01 - 1e-12 and values.max() <= 0.16 + 1e-12


def test_table_step_and_period() -> None:
    wave = TableWave(times_s=(0.0, 0.1, 0.3), pressures_bar=(0.0, 0.1, 0.05), period_s=0.5)
    assert [wave.value(t) for t in (0.05, 0.15, 0.35, 0.55, 0.65)] == [0.0, 0.1, 0.05, 0.0, 0.1]
    assert [c.t_s for c in wave.changes(0.0, 1.0)] == [
        0.0,
        0.1,
        0.3,
        0.5,
        pytest.approx(0.6),
        pytest.approx(0.8),
    ]
    once = TableWave(times_s=(0.0, 0.2), pressures_bar=(0.1, 0.0))
    assert once.value(10.0) == 0.0 and once.changes(0.5, 10.0) == []


def test_table_linear_wraps_to_the_first_point() -> None:
    wave = TableWave(
        times_s=(0.0, 0.5), pressures_bar=(0.0, 0.1), period_s=1.0, interpolation="linear", update_rate_hz=4
    )
    assert [c.pressure_bar for c in wave.changes(0.0, 1.0)] == [
        pytest.approx(v) for v in (0.0, 0.05, 0.1, 0.05)
    ]


def test_table_csv(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text("t_s,pressure_bar\n0,0.0\n0.1,0.12\n# comment\n0.4,0.0\n")
    wave = load_table_csv(path, period_s=0.5)
    assert wave.times_s == (0.0, 0.1, 0.4) and wave.pressures_bar == (0.0, 0.12, 0.0)
    path.write_text("0,0\n0.1,abc\n")
    with pytest.raises(ValueError, match="t.csv:2: expected two numbers"):
        load_table_csv(path)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: SquareWave(freq_hz=0.0), "SquareWave.freq_hz: expected a finite number > 0, got 0.0"),
        (lambda: SquareWave(duty=1.0), "SquareWave.duty: expected a fraction in"),
        (lambda: SineWave(update_rate_hz=-1.0), "SineWave.update_rate_hz"),
        (lambda: TableWave(times_s=(0.1,), pressures_bar=(0.0,)), "first time to be 0"),
        (lambda: TableWave(times_s=(0.0, 0.0), pressures_bar=(0.0, 0.1)), "strictly increasing"),
        (lambda: TableWave(times_s=(0.0, 0.5), pressures_bar=(0.0, 0.1), period_s=0.4), "period longer than"),
        (lambda: TableWave(times_s=(0.0,), pressures_bar=()), "as many pressures as times"),
    ],
)
def test_bad_waveforms_name_the_field(make, match: str) -> None:  # noqa: ANN001
    with pytest.raises(ValueError, match=match):
        make()
