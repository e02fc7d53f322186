"""The M8128 simulator over a real pseudo-terminal and loopback TCP, driven by raw bytes (no driver)."""

from __future__ import annotations

import math
import os
import socket
import time
from pathlib import Path

import pytest
import serial

from drivers.sri.codec import CheckMode, Frame
from drivers.sri.decoder import FrameDecoder
from sim.devices.sri import SriSimulator
from sim.devices.sri_faults import SriFaults

CONST = (1.0, -2.0, 3.5, 0.125, -0.25, 0.0625)


class Client:
    """A raw client of the simulated box: a pyserial port or a TCP socket."""

    def __init__(self, path: str):
        if path.startswith("tcp://"):
            host, port = path[6:].split(":")
            self.sock: socket.socket | None = socket.create_connection((host, int(port)), timeout=2)
            self.port = None
        else:
            self.sock = None
            self.port = serial.Serial(path, 921600, timeout=0)

    def send(self, line: str) -> None:
        data = line.encode() + b"\r\n"
        if self.sock is not None:
            self.sock.sendall(data)
        else:
            self.port.write(data)

    def read(self, seconds: float) -> bytes:
        """Everything that arrives within ``seconds``."""
        out = bytearray()
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            out += self._read_some()
        return bytes(out)

    def read_until(self, token: bytes, seconds: float = 2.0) -> bytes:
        out = bytearray()
        deadline = time.monotonic() + seconds
        while token not in out and time.monotonic() < deadline:
            out += self._read_some()
        return bytes(out)

    def _read_some(self) -> bytes:
        if self.sock is not None:
            self.sock.settimeout(0.01)
            try:
                return self.sock.recv(4096)
            except TimeoutError:
                return b""
        time.sleep(0.005)
        return self.port.read(4096)

    def close(self) -> None:
        (self.sock or self.port).close()


@pytest.fixture
def sim(tmp_path: Path):
    with SriSimulator(rate_hz=500, wrench_source=lambda t: CONST, link_path=tmp_path / "ttySRI") as s:
        yield s


@pytest.fixture
def client(sim: SriSimulator):
    c = Client(sim.port_path)
    yield c
    c.close()


def test_answers_the_command_set(sim: SriSimulator, client: Client) -> None:
    replies = {}
    for line in [
        "AT+GSD=STOP",
        "AT+SMPF=1000",
        "AT+SMPF=?",
        "AT+SMPF=9999",
        "AT+SGDM=(A01,A02,A03,A04,A05,A06);E;1;(WMA:1,2)",
        "AT+SGDM=(A01,A02,A03,A04,A05,A06);C;1;(WMA:1)",
        "AT+DCKMD=crc32",
        "AT+DCKMD=?",
        "AT+ADJZF=1;1;1;0;0;0",
        "AT+FOO=1",
    ]:
        client.send(line)
        replies[line] = client.read_until(b"\r\n").decode()
    assert replies["AT+GSD=STOP"] == "ACK+GSD=STOP$OK\r\n"
    assert replies["AT+SMPF=1000"] == "ACK+SMPF=1000$OK\r\n"
    assert replies["AT+SMPF=?"] == "ACK+SMPF=1000$OK\r\n"
    assert replies["AT+SMPF=9999"] == "ACK+SMPF=9999$ERROR\r\n"
    assert replies["AT+SGDM=(A01,A02,A03,A04,A05,A06);E;1;(WMA:1,2)"].endswith("(WMA:1,2)$OK\r\n")
    assert replies["AT+SGDM=(A01,A02,A03,A04,A05,A06);C;1;(WMA:1)"].endswith("$ERROR\r\n")
    assert replies["AT+DCKMD=crc32"] == "ACK+DCKMD=CRC32$OK\r\n" == replies["AT+DCKMD=?"].replace("?", "")
    assert replies["AT+ADJZF=1;1;1;0;0;0"] == "ACK+ADJZF=1;1;1;0;0;0$OK\r\n"
    assert replies["AT+FOO=1"] == "ACK+FOO=1$ERROR\r\n"
    assert sim.rate_hz == 1000 and sim.check is CheckMode.CRC32
    assert sim.commands[:2] == ["AT+GSD=STOP", "AT+SMPF=1000"]


def test_one_shot_read_and_tare(sim: SriSimulator, client: Client) -> None:
    client.send("AT+GOD")
    frame = Frame.decode(client.read(0.2))
    assert (*frame.force_n, *frame.torque_nm) == CONST  # all exactly representable in float32
    client.send("AT+ADJZF=1;1;1;0;0;0")
    client.read_until(b"$OK\r\n")
    client.send("AT+GOD")
    tared = Frame.decode(client.read(0.2))
    assert tared.force_n == (0.0, 0.0, 0.0) and tared.torque_nm == CONST[3:]
    assert tared.package == frame.package + 1


@pytest.mark.parametrize("check", list(CheckMode))
def test_streams_consecutive_frames_matching_the_ledger(sim: SriSimulator, client: Client, check) -> None:
    client.send(f"AT+DCKMD={check.value}")
    client.read_until(b"$OK\r\n")
    client.send("AT+GSD")
    raw = client.read(0.4)
    client.send("AT+GSD=STOP")
    dec = FrameDecoder(check)
    frames = dec.feed(raw) + dec.flush()
    assert len(frames) > 10
    # the simulator settles a frame in its ledger just after the write returns: give it a moment
    deadline = time.monotonic() + 2.0
    ledger = sim.ledger()
    while not all(f.package in ledger.intact for f in frames) and time.monotonic() < deadline:
        time.sleep(0.01)
        ledger = sim.ledger()
    first = min(ledger.intact)
    assert [f.package for f in frames] == list(range(first, first + len(frames)))
    assert all(ledger.intact[f.package] == f for f in frames)
    assert not ledger.damaged and not ledger.unsent


def test_package_number_rolls_over(tmp_path: Path) -> None:
    with SriSimulator(rate_hz=1000, first_package=65530) as sim:
        c = Client(sim.port_path)
        c.send("AT+GSD")
        raw = c.read_until(bytes(Frame(package=3, force_n=(0, 0, 0), torque_nm=(0, 0, 0)).encode()[:6]))
        c.read(0.05)
        c.close()
    packages = [f.package for f in FrameDecoder().feed(raw)]
    assert packages[:9] == [65530, 65531, 65532, 65533, 65534, 65535, 0, 1, 2]
    assert max(sim.ledger().intact) > 65535  # the ledger keeps unwrapped indices


def test_wma_filter_averages_with_the_configured_taps(tmp_path: Path) -> None:
    def square(t: float) -> tuple[float, ...]:
        return (10.0 if math.floor(t * 20) % 2 else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    with SriSimulator(rate_hz=400, wrench_source=square) as sim:
        c = Client(sim.port_path)
        c.send("AT+SGDM=(A01,A02,A03,A04,A05,A06);E;1;(WMA:1,3)")
        c.read_until(b"$OK\r\n")
        c.send("AT+GSD")
        frames = FrameDecoder().feed(c.read(0.5))
        c.close()
    values = {f.force_n[0] for f in frames}
    assert values <= {0.0, 2.5, 7.5, 10.0}  # newest sample weighted 1, the one before 3
    assert {2.5, 7.5} <= values


def test_fault_injection_is_recorded_in_the_ledger(sim: SriSimulator, client: Client) -> None:
    sim.set_faults(
        SriFaults(bit_flip_p=0.05, drop_byte_p=0.05, dup_byte_p=0.05, garbage_p=0.05, fake_frame_p=0.5)
    )
    client.send("AT+GSD")
    raw = client.read(0.6)
    client.send("AT+GSD=STOP")
    dec = FrameDecoder()
    frames = dec.feed(raw)
    ledger = sim.ledger()
    assert ledger.damaged and dec.bad_frames + dec.unconfirmed > 0
    assert all(ledger.intact.get(f.package) == f for f in frames)  # nothing damaged got through
    assert frames  # and the stream still carries good frames


def test_stall_freezes_output_and_ignores_commands(sim: SriSimulator, client: Client) -> None:
    client.send("AT+GSD")
    client.read(0.1)
    sim.stall(0.4)
    during_start = sim.next_index
    client.send("AT+SMPF=?")
    assert b"ACK+" not in client.read(0.3)
    time.sleep(0.2)
    client.send("AT+GSD=STOP")
    assert b"ACK+GSD=STOP$OK" in client.read_until(b"$OK\r\n")
    ledger = sim.ledger()
    assert during_start in ledger.unsent  # sampled during the stall, never sent
    assert sim.commands.count("AT+SMPF=?") == 0


def test_vanish_removes_the_port_and_it_comes_back(sim: SriSimulator, client: Client, tmp_path: Path) -> None:
    link = tmp_path / "ttySRI"
    first_target = os.readlink(link)
    sim.vanish(0.3)
    with pytest.raises(serial.SerialException):
        for _ in range(100):
            client.read(0.02)
    assert not link.exists() or os.readlink(link) != first_target
    deadline = time.monotonic() + 3
    while not link.exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    again = Client(str(link))
    again.send("AT+SMPF=?")
    assert again.read_until(b"\r\n").startswith(b"ACK+SMPF=500$OK")
    again.close()


def test_mute_and_babble(sim: SriSimulator, client: Client) -> None:
    sim.set_faults(SriFaults(mute=frozenset({"sgdm"})))
    client.send("AT+SGDM=?")
    assert client.read(0.2) == b""
    client.send("AT+SMPF=?")
    assert client.read_until(b"\r\n") == b"ACK+SMPF=500$OK\r\n"
    sim.set_faults(SriFaults(babble=True))
    client.send("AT+SMPF=?")
    reply = client.read(0.2)
    assert reply and b"ACK+" not in reply


def test_full_output_buffer_counts_frames_unsent(tmp_path: Path) -> None:
    with SriSimulator(rate_hz=2000, buffer_s=0.02) as sim:
        c = Client(sim.port_path)
        c.send("AT+GSD")
        deadline = time.monotonic() + 10
        while not sim.ledger().unsent and time.monotonic() < deadline:
            time.sleep(0.05)  # nobody reads: the pty's buffer, then the box's, fill up
        c.send("AT+GSD=STOP")
        c.read_until(b"$OK\r\n", seconds=5)
        c.close()
        ledger = sim.ledger()
    assert ledger.unsent and ledger.intact
    assert not set(ledger.unsent) & set(ledger.intact)


def test_tcp_mode_same_protocol() -> None:
    with SriSimulator(rate_hz=500, tcp=True, wrench_source=lambda t: CONST) as sim:
        assert sim.port_path.startswith("tcp://127.0.0.1:")
        c = Client(sim.port_path)
        c.send("AT+SMPF=?")
        assert c.read_until(b"\r\n") == b"ACK+SMPF=500$OK\r\n"
        c.send("AT+GSD")
        frames = FrameDecoder().feed(c.read(0.3))
        c.close()
        assert frames and all(sim.ledger().intact[f.package] == f for f in frames)


def test_fault_settings_are_validated() -> None:
    with pytest.raises(ValueError, match=r"SriFaults.garbage_p must be in \[0, 1\], got 1.5"):
        SriFaults(garbage_p=1.5)
