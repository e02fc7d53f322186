"""SRI M8128 driver against the protocol simulator over a real pseudo-terminal and loopback TCP."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from drivers.base import (
    DeviceConnectionError,
    DeviceEvent,
    DeviceStateError,
    DeviceTimeoutError,
    WrenchSample,
)
from drivers.sri.codec import CheckMode, UploadFormat
from drivers.sri.config import SriAckTimeoutError, SriCommandError, SriConfig
from drivers.sri.driver import SriFtSensor
from sim.devices.sri import SriSimulator
from sim.devices.sri_faults import SriFaults

CONST = (1.0, -2.0, 3.5, 0.125, -0.25, 0.0625)


class Collector:
    """Keeps what a sensor emits, split into samples and events."""

    def __init__(self, sensor: SriFtSensor):
        self.samples: list[WrenchSample] = []
        self.events: list[DeviceEvent] = []
        self._lock = threading.Lock()
        sensor.subscribe(self)

    def __call__(self, item: object) -> None:
        with self._lock:
            (self.samples if isinstance(item, WrenchSample) else self.events).append(item)

    def wait_for(self, predicate, seconds: float = 10.0) -> None:
        deadline = time.monotonic() + seconds
        while not predicate() and time.monotonic() < deadline:
            time.sleep(0.01)

    def kinds(self) -> list[str]:
        return [e.kind for e in list(self.events)]

    def reconnected_after(self, reason: str, since: int = 0) -> bool:
        """True once a ``reconnect`` follows a ``link_lost`` (event ``since`` on) whose detail starts with ``reason``."""
        events = list(self.events)[since:]
        lost = [i for i, e in enumerate(events) if e.kind == "link_lost" and e.detail.startswith(reason)]
        return bool(lost) and any(e.kind == "reconnect" for e in events[lost[0] + 1 :])


def unwrapped(sample: WrenchSample, rate_hz: int) -> int:
    return round(sample.t_device_ns * rate_hz / 1e9)


def config(url: str, **kw) -> SriConfig:
    defaults = dict(
        baud=921600, rate_hz=1000, ack_timeout_s=0.5, stall_timeout_s=0.3, reconnect_initial_s=0.05
    )
    return SriConfig(url=url, **(defaults | kw))


@pytest.fixture
def sim(tmp_path: Path):
    with SriSimulator(rate_hz=100, link_path=tmp_path / "ttySRI", seed=1) as s:
        yield s


# --------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"baud": 1234}, r"SriConfig.baud must be one of \(9600, .*921600\), got 1234"),
        ({"rate_hz": 1000}, r"SriConfig.rate_hz=1000 needs 310000 baud .* at most 371 frames/s"),
        ({"rate_hz": 0}, r"SriConfig.rate_hz must be an integer 1..2000, got 0"),
        ({"check": "MD5"}, r"SriConfig.check must be one of \{'SUM', 'CRC32'\}, got 'MD5'"),
        ({"url": "tcp://nohost"}, r"SriConfig.url: bad TCP URL"),
        ({"stall_timeout_s": 0.001}, r"SriConfig.stall_timeout_s must be >= 3 frame periods"),
        ({"reconnect_max_s": 0.01}, r"SriConfig.reconnect_max_s must be >= reconnect_initial_s"),
        ({"ack_timeout_s": 0}, r"SriConfig.ack_timeout_s must be > 0, got 0"),
    ],
)
def test_config_names_field_allowed_set_and_value(kw, message) -> None:
    with pytest.raises(ValueError, match=message):
        SriConfig(**({"url": "/dev/ttyUSB0"} | kw))


def test_config_accepts_tcp_at_any_rate_and_check_names() -> None:
    cfg = SriConfig(url="tcp://192.168.0.108:4008", rate_hz=2000, check="crc32")
    assert cfg.is_tcp and cfg.check is CheckMode.CRC32


# --------------------------------------------------------------------------- handshake and one-shot


def test_handshake_stops_then_configures_with_acks(sim: SriSimulator) -> None:
    fmt = UploadFormat(wma_weights=(1, 2, 1))
    with SriFtSensor(config(sim.port_path, rate_hz=500, check=CheckMode.CRC32, upload_format=fmt)):
        pass
    assert sim.commands[:4] == [
        "AT+GSD=STOP",
        "AT+SMPF=500",
        "AT+SGDM=(A01,A02,A03,A04,A05,A06);E;1;(WMA:1,2,1)",
        "AT+DCKMD=CRC32",
    ]
    assert sim.rate_hz == 500 and sim.check is CheckMode.CRC32 and sim.upload_format == fmt


def test_read_once_and_tare(tmp_path: Path) -> None:
    with SriSimulator(wrench_source=lambda t: CONST) as sim, SriFtSensor(config(sim.port_path)) as ft:
        first = ft.read_once()
        assert (*first.force_n, *first.torque_nm) == CONST
        ft.tare()
        second = ft.read_once()
        assert second.force_n == (0.0, 0.0, 0.0) and second.torque_nm == (0.0, 0.0, 0.0)
        assert second.seq == first.seq + 1
    assert "AT+ADJZF=1;1;1;1;1;1" in sim.commands


def test_lifecycle_is_enforced(sim: SriSimulator) -> None:
    ft = SriFtSensor(config(sim.port_path))
    ft.connect()
    with pytest.raises(DeviceStateError, match="needs to be configured"):
        ft.start()
    ft.configure()
    ft.start()
    with pytest.raises(DeviceStateError, match="is running"):
        ft.tare()
    ft.close()
    ft.close()


# --------------------------------------------------------------------------- streaming end to end


def stream_and_check(sim: SriSimulator, url: str, seconds: float, rate_hz: int = 1000) -> Collector:
    """Stream, then check: no frame lost from the first to the last, each equal to what the sim sent."""
    ft = SriFtSensor(config(url, rate_hz=rate_hz, stall_timeout_s=2.0))  # no false stall on a busy host
    got = Collector(ft)
    wanted = int(seconds * rate_hz)
    with ft:
        first_index = sim.next_index
        ft.start()
        got.wait_for(lambda: len(got.samples) >= wanted, seconds=5 * seconds + 5)  # a bound, not a claim
        ft.stop()
    ledger = sim.ledger()
    us = [unwrapped(s, rate_hz) for s in got.samples]
    assert len(us) >= wanted
    assert us == list(range(first_index, first_index + len(us))), "a frame was lost or reordered"
    assert all(ledger.intact[u].force_n == s.force_n and ledger.intact[u].torque_nm == s.torque_nm
               for u, s in zip(us, got.samples, strict=True))  # fmt: skip
    assert [s.seq for s in got.samples] == [u % 65536 for u in us]
    assert all(
        b.t_device_ns - a.t_device_ns == 1_000_000_000 // rate_hz
        for a, b in zip(got.samples, got.samples[1:], strict=False)
    )
    assert all(b.t_host_ns >= a.t_host_ns for a, b in zip(got.samples, got.samples[1:], strict=False))
    assert sim.error is None
    c = ft.counters
    assert c["lost"] == c["gaps"] == c["bad_frames"] == c["link_losses"] == c["decoder_errors"] == 0
    assert c["frames"] == len(us) and got.events == []
    return got


def test_stream_2s_at_1khz_over_pty_loses_nothing(tmp_path: Path) -> None:
    with SriSimulator(first_package=64500) as sim:  # crosses the 65535 → 0 rollover
        stream_and_check(sim, sim.port_path, 2.0)


@pytest.mark.slow
def test_stream_10s_at_1khz_over_pty_loses_nothing(tmp_path: Path) -> None:
    with SriSimulator(first_package=60000, noise_n=0.05) as sim:
        stream_and_check(sim, sim.port_path, 10.0)


def test_stream_over_tcp_loses_nothing() -> None:
    with SriSimulator(tcp=True) as sim:
        stream_and_check(sim, sim.port_path, 1.0)


def test_a_tare_mid_stream_keeps_every_frame_the_box_sent_before_it_stopped(tmp_path: Path) -> None:
    """stop() reads on until the box's reply line: the frames in flight when ``AT+GSD=STOP`` went out are
    samples, not input flushed by the tare's handshake."""
    rate = 1000
    with SriSimulator(link_path=tmp_path / "ttySRI") as sim:
        # a quiet line alone would end the wait only at the 2 s deadline: the box's reply line ends it
        ft = SriFtSensor(config(sim.port_path, rate_hz=rate, stall_timeout_s=2.0, ack_timeout_s=2.0, stop_drain_s=0.5))
        got = Collector(ft)
        with ft:
            for _ in range(3):  # as a session's tare does: stop, tare, start again
                ft.start()
                n = len(got.samples)
                got.wait_for(lambda n=n: len(got.samples) > n + 200)
                ft.stop()
                ft.tare()
        ledger = sim.ledger()
    us = [unwrapped(s, rate) for s in got.samples]
    sent = sorted(ledger.intact)  # the box streams only between a start and its stop
    assert len(sent) > 600 and sim.commands.count("AT+ADJZF=1;1;1;1;1;1") == 3
    assert us == sent, f"{len(set(sent) - set(us))} frames sent intact were never delivered"
    assert ft.counters["lost"] == 0


@pytest.mark.parametrize("check", list(CheckMode))
def test_faults_every_lost_frame_is_counted_and_the_stream_recovers(tmp_path: Path, check: CheckMode) -> None:
    rate = 1000
    with SriSimulator(link_path=tmp_path / "ttySRI", seed=7) as sim:
        ft = SriFtSensor(config(sim.port_path, rate_hz=rate, check=check))
        got = Collector(ft)
        with ft:
            ft.start()
            got.wait_for(lambda: len(got.samples) > 300)
            sim.set_faults(
                SriFaults(
                    bit_flip_p=0.02, drop_byte_p=0.02, dup_byte_p=0.02, garbage_p=0.02, fake_frame_p=0.5
                )
            )
            time.sleep(1.0)
            sim.set_faults(SriFaults())
            mark = len(got.events)
            sim.stall(0.8)
            got.wait_for(lambda: got.reconnected_after("stalled", since=mark))
            got.wait_for(lambda: got.samples[-1].t_host_ns > got.events[-1].t_host_ns)  # streaming again
            vanished_at, mark = sim.next_index, len(got.events)
            sim.vanish(0.4)
            got.wait_for(lambda: got.reconnected_after("port vanished", since=mark))
            got.wait_for(lambda: unwrapped(got.samples[-1], rate) > vanished_at + 200)
            ft.stop()
        ledger = sim.ledger()
    us = [unwrapped(s, rate) for s in got.samples]
    # nothing damaged, forged or shifted became a sample
    assert all(ledger.intact[u].force_n == s.force_n and ledger.intact[u].torque_nm == s.torque_nm
               for u, s in zip(us, got.samples, strict=True))  # fmt: skip
    assert us == sorted(set(us))
    # every lost frame is counted, and the gap events name exactly the missing packages
    c = ft.counters
    missing = sorted(set(range(us[0], us[-1] + 1)) - set(us))
    assert c["lost"] == len(missing) > 0
    gaps = [e for e in got.events if e.kind == "gap"]
    assert len(gaps) == c["gaps"] and sum(int(e.detail.split()[1]) for e in gaps) == len(missing)
    assert {e.seq for e in gaps} <= {(m % 65536) for m in missing}
    assert ledger.damaged and c["bad_frames"] > 0
    # both outages were detected, reported and recovered from
    assert c["link_losses"] == c["reconnects"] >= 2  # (a starved test process may add a stall)
    lost = [e.detail for e in got.events if e.kind == "link_lost"]
    assert any(d.startswith("stalled") for d in lost) and lost[-1].startswith("port vanished")
    assert us[-1] > vanished_at + 200
    assert c["decoder_errors"] == 0


def test_vanish_without_reconnect_stops_and_says_why(sim: SriSimulator) -> None:
    ft = SriFtSensor(config(sim.port_path, reconnect=False))
    got = Collector(ft)
    with ft:
        ft.start()
        got.wait_for(lambda: len(got.samples) > 50)
        sim.vanish()
        got.wait_for(lambda: "link_lost" in got.kinds())
        got.wait_for(lambda: not ft.link_up)
        assert not ft.link_up and sim.port_path in str(ft.last_error)
    assert ft.counters["link_losses"] == 1 and ft.counters["reconnects"] == 0


# --------------------------------------------------------------------------- bad input


def one_line(exc: BaseException) -> str:
    text = str(exc)
    assert "\n" not in text
    return text


def test_wrong_port_path(tmp_path: Path) -> None:
    missing = str(tmp_path / "ttyUSB9")
    with pytest.raises(DeviceConnectionError) as info:
        SriFtSensor(config(missing)).connect()
    assert missing in one_line(info.value) and "cannot open" in str(info.value)


def test_tcp_connection_refused() -> None:
    with SriSimulator(tcp=True) as sim:
        url = sim.port_path
    with pytest.raises(DeviceConnectionError, match="cannot connect") as info:
        SriFtSensor(config(url)).connect()
    assert url in one_line(info.value)


def test_port_answering_garbage(sim: SriSimulator) -> None:
    sim.set_faults(SriFaults(babble=True))
    ft = SriFtSensor(config(sim.port_path))
    ft.connect()
    with pytest.raises(SriAckTimeoutError) as info:
        ft.configure()
    ft.close()
    text = one_line(info.value)
    assert sim.port_path in text and "AT+SMPF=1000" in text and "other bytes" in text and "M8128" in text
    assert isinstance(info.value, DeviceTimeoutError)


def test_missing_ack_names_the_command(sim: SriSimulator) -> None:
    sim.set_faults(SriFaults(mute=frozenset({"SGDM"})))
    with pytest.raises(SriAckTimeoutError) as info:
        SriFtSensor(config(sim.port_path)).__enter__()
    text = one_line(info.value)
    assert sim.port_path in text and "no ACK+SGDM to AT+SGDM=(A01" in text and "no reply at all" in text


def test_refused_command(tmp_path: Path) -> None:
    with SriSimulator(max_rate_hz=500) as sim:
        ft = SriFtSensor(config(sim.port_path, rate_hz=1000))
        ft.connect()
        with pytest.raises(SriCommandError) as info:
            ft.configure()
        ft.close()
    assert "AT+SMPF=1000 answered ACK+SMPF=1000$ERROR" in one_line(info.value)
