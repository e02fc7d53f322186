"""Register profiles: shipped files load, numbering converts once, codecs match literal vectors, bad files say why."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.regulator.profile import (
    DataType,
    PressureUnit,
    ProfileError,
    ValueRegister,
    WordOrder,
    load_profile,
    pdu_address,
    shipped_profiles,
)

MINIMAL = """
name = "mini"
register_numbering = {numbering}
[setpoint]
register = {sp}
data_type = "uint16"
write_function = 6
unit = "mbar"
[pressure]
register = {pr}
data_type = "uint16"
read_function = 4
unit = "mbar"
"""


def write(tmp_path: Path, text: str, name: str = "p.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_shipped_profiles_are_listed_and_load() -> None:
    assert shipped_profiles() == ["alicat_pc", "festo_pgva", "generic"]
    for name in shipped_profiles():
        profile = load_profile(name)
        assert profile.name == name
        assert profile.setpoint.write_function in (6, 16)


def test_alicat_registers_are_converted_from_one_based_manual_numbers() -> None:
    p = load_profile("alicat_pc")
    assert p.register_numbering == 1
    assert (p.setpoint.register, p.setpoint.address, p.setpoint.count) == (1010, 1009, 2)
    assert (p.pressure.register, p.pressure.address, p.pressure.count) == (1203, 1202, 2)
    assert p.status is not None and (p.status.register, p.status.address) == (1201, 1200)
    vent = p.command("vent")
    assert vent is not None and (vent.address, vent.values, vent.function) == (999, (6, 3), 16)
    assert p.setpoint.data_type is DataType.FLOAT32 and p.setpoint.word_order is WordOrder.BIG


def test_festo_registers_are_pdu_addresses() -> None:
    p = load_profile("festo_pgva")
    assert p.register_numbering == 0
    assert (p.setpoint.address, p.setpoint.write_function, p.setpoint.data_type) == (4112, 6, DataType.INT16)
    assert (p.pressure.address, p.pressure.read_function) == (271, 4)
    assert (
        p.status is not None
        and p.status.address == 262
        and p.status.busy == "busy"
        and p.status.bit("busy") == 0
    )
    assert p.setpoint.max_bar == pytest.approx(0.45) and p.setpoint.min_bar == pytest.approx(-0.45)


def test_pdu_address_is_register_minus_numbering() -> None:
    assert pdu_address(1, 1) == 0
    assert pdu_address(0, 0) == 0
    assert pdu_address(4112, 0) == 4112


@pytest.mark.parametrize(
    ("value", "order", "words"),
    [
        (0.15, WordOrder.BIG, (0x3E19, 0x999A)),
        (0.15, WordOrder.LITTLE, (0x999A, 0x3E19)),
        (1.0, WordOrder.BIG, (0x3F80, 0)),
    ],
)
def test_float32_literal_vectors(value: float, order: WordOrder, words: tuple[int, int]) -> None:
    reg = ValueRegister(
        register=0, address=0, data_type=DataType.FLOAT32, word_order=order, unit=PressureUnit.BAR
    )
    assert reg.encode_bar(value) == words
    assert reg.decode_bar(words) == pytest.approx(value, rel=1e-7)


def test_int16_mbar_literal_vectors_and_range() -> None:
    reg = ValueRegister(register=0, address=0, data_type=DataType.INT16, unit=PressureUnit.MBAR)
    assert reg.encode_bar(0.15) == (150,)
    assert reg.encode_bar(-0.15) == (0xFF6A,)
    assert reg.decode_bar([0xFF6A]) == pytest.approx(-0.15)
    with pytest.raises(ValueError, match="int16 range"):
        reg.encode_bar(40.0)


def test_scale_offset_and_units() -> None:
    reg = ValueRegister(
        register=0, address=0, data_type=DataType.UINT16, unit=PressureUnit.KPA, scale=0.1, offset=-10.0
    )
    # 15 kPa = (raw * 0.1 - 10) → raw 250
    assert reg.encode_bar(0.15) == (250,)
    assert reg.decode_bar([250]) == pytest.approx(0.15)
    psi = ValueRegister(register=0, address=0, data_type=DataType.FLOAT32, unit=PressureUnit.PSI)
    (hi, lo) = psi.encode_bar(1.0)
    assert struct.unpack(">f", struct.pack(">HH", hi, lo))[0] == pytest.approx(14.5038, rel=1e-5)


@given(
    value=st.floats(min_value=-1.0, max_value=1.0, allow_nan=False),
    data_type=st.sampled_from([DataType.INT32, DataType.FLOAT32]),
    order=st.sampled_from(list(WordOrder)),
)
def test_round_trip(value: float, data_type: DataType, order: WordOrder) -> None:
    reg = ValueRegister(register=0, address=0, data_type=data_type, word_order=order, unit=PressureUnit.PA)
    assert reg.decode_bar(reg.encode_bar(value)) == pytest.approx(value, abs=1e-5, rel=1e-6)


def test_status_decode_names_flags_busy_and_faults() -> None:
    status = load_profile("alicat_pc").status
    assert status is not None
    decoded = status.decode([0x0000, (1 << 9) | (1 << 6)])
    assert decoded.flags == {"adc_error", "pressure_overflow"}
    assert decoded.faults == ("adc_error",) and not decoded.busy
    assert status.decode(status.encode({"pid_hold"})).flags == {"pid_hold"}


def test_user_file_by_path(tmp_path: Path) -> None:
    path = write(tmp_path, MINIMAL.format(numbering=1, sp=1, pr=101))
    p = load_profile(path)
    assert (p.setpoint.address, p.pressure.address, p.source) == (0, 100, str(path))
    assert load_profile(str(path)).pressure.address == 100


def test_unknown_profile_names_the_shipped_ones() -> None:
    with pytest.raises(
        ProfileError, match="shipped profile name \\(alicat_pc, festo_pgva, generic\\)"
    ) as info:
        load_profile("smc_itv")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (MINIMAL.format(numbering=2, sp=1, pr=2), "register_numbering: expected one of 0, 1, got 2"),
        (
            MINIMAL.format(numbering=1, sp=0, pr=2),
            r"\[setpoint\].register: expected a register whose PDU address",
        ),
        (
            MINIMAL.format(numbering=0, sp=1, pr=2).replace('"uint16"', '"int12"', 1),
            r"\[setpoint\].data_type: expected one of int16",
        ),
        (
            MINIMAL.format(numbering=0, sp=1, pr=2).replace("register = 2", "adress = 2"),
            r"\[pressure\].register: expected an integer \(key missing\)",
        ),
        (MINIMAL.format(numbering=0, sp=1, pr=2) + "colour = 1\n", "pressure].colour: expected a known key"),
        (
            MINIMAL.format(numbering=0, sp=1, pr=2).replace("write_function = 6", ""),
            r"\[setpoint\].write_function: expected 6 or 16",
        ),
        (
            MINIMAL.format(numbering=0, sp=1, pr=2).replace(
                'data_type = "uint16"', 'data_type = "float32"', 1
            ),
            "16 for a float32",
        ),
        (
            MINIMAL.format(numbering=0, sp=1, pr=2).replace('unit = "mbar"', 'unit = "atm"', 1),
            "unit: expected one of bar, mbar",
        ),
        ("name = ", "valid TOML"),
    ],
)
def test_bad_profiles_name_file_key_and_expectation(tmp_path: Path, text: str, match: str) -> None:
    path = write(tmp_path, text, "bad.toml")
    with pytest.raises(ProfileError, match=match) as info:
        load_profile(path)
    assert str(path) in str(info.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ProfileError, match="a readable profile file"):
        load_profile(tmp_path / "nope.toml")


def test_status_busy_must_name_a_bit(tmp_path: Path) -> None:
    text = (
        MINIMAL.format(numbering=0, sp=1, pr=2)
        + '[status]\nregister = 3\nbusy = "bsy"\n[status.bits]\nbusy = 0\n'
    )
    with pytest.raises(ProfileError, match=r"\[status\].busy: expected the name of a bit"):
        load_profile(write(tmp_path, text))


def test_overlapping_registers_are_refused(tmp_path: Path) -> None:
    text = MINIMAL.format(numbering=0, sp=5, pr=5).replace("read_function = 4", "read_function = 3")
    with pytest.raises(
        ProfileError, match=r"\[pressure\].register: expected registers not overlapping \[setpoint\]"
    ):
        load_profile(write(tmp_path, text))
    # the same number in two separate tables is fine (holding 5 vs input 5)
    assert (
        load_profile(write(tmp_path, MINIMAL.format(numbering=0, sp=5, pr=5), "ok.toml")).pressure.address
        == 5
    )
