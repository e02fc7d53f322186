"""A protocol-level simulator of the SRI M8128 F/T interface box on a pseudo-terminal or loopback TCP.

:class:`SriSimulator` answers the M8128 command set (``AT+GSD``, ``AT+GSD=STOP``, ``AT+SMPF``,
``AT+SGDM``, ``AT+DCKMD``, ``AT+ADJZF``, ``AT+GOD``) like the box and streams binary frames at the
configured rate with values from ``wrench_source(t_s) -> (Fx, Fy, Fz, Mx, My, Mz)``; the phantom's
wrench plugs in there. Faults (flipped bits, dropped and duplicated bytes, garbage bursts with fake
frames, stalls, a vanished port, mute or babbling replies) are injected on demand, and a
:class:`SriLedger` records which package numbers went out intact, so tests can check losses exactly.

>>> with SriSimulator() as sim:  # doctest: +ELLIPSIS
...     sim.port_path
'/dev/pts/...'
"""

from __future__ import annotations

import math
import os
import random
import select
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Self

from drivers.sri.codec import Ack, CheckMode, CodecError, Command, Frame, UploadFormat
from drivers.threads import join_started
from sim.devices.byte_ports import BytePort, PtyPort, TcpPort
from sim.devices.sri_faults import IntactFrames, SriFaults, SriLedger, Wrench6, _Segment, scripted_wrench

__all__ = ["SriFaults", "SriLedger", "SriSimulator", "scripted_wrench"]

MAX_RATE_HZ = 2000  # DEFAULT: the SRI demo asks 1500 and falls back to 1000; the real limit is unknown


class SriSimulator:
    """The M8128 box on the far end of a pseudo-terminal (default) or a loopback TCP port.

    :param wrench_source: ``t_s → (Fx, Fy, Fz, Mx, My, Mz)`` in N and N·m; ``t_s`` is the frame's
        sample instant in seconds since :meth:`start`. Default :func:`scripted_wrench`.
    :param rate_hz: sample rate until the host sends ``AT+SMPF``.
    :param check: check mode until the host sends ``AT+DCKMD``.
    :param tcp: serve TCP on 127.0.0.1 instead of a pseudo-terminal.
    :param tcp_port: TCP port, 0 = a free one.
    :param link_path: keep a symlink here pointing at the current pseudo-terminal, so the path
        survives a vanish and reappearance (like a udev ``/dev/serial/by-id`` link).
    :param faults: initial :class:`SriFaults`; change with :meth:`set_faults`.
    :param noise_n: standard deviation of Gaussian noise on forces, N (moments get 1/50 of it).
    :param first_package: package index of the first frame (e.g. 65500 to test the rollover).
    :param buffer_s: how much output the box buffers while the host does not read, s of frames.
    :param max_rate_hz: highest rate ``AT+SMPF`` accepts; above it the box answers ``$ERROR``.
    :param seed: seed of the fault and noise generator.
    """

    def __init__(
        self,
        *,
        wrench_source: Callable[[float], Wrench6] | None = None,
        rate_hz: int = 100,
        check: CheckMode = CheckMode.SUM,
        tcp: bool = False,
        tcp_port: int = 0,
        link_path: str | os.PathLike[str] | None = None,
        faults: SriFaults | None = None,
        noise_n: float = 0.0,
        first_package: int = 0,
        buffer_s: float = 1.0,
        max_rate_hz: int = MAX_RATE_HZ,
        seed: int = 0,
    ):
        self.max_rate_hz = max_rate_hz
        self.wrench_source = wrench_source or scripted_wrench
        self.rate_hz = rate_hz
        self.check = check
        self.upload_format = UploadFormat()
        self._tcp = tcp
        self._tcp_port = tcp_port
        self._link_path = Path(link_path) if link_path is not None else None
        self.faults = faults or SriFaults()
        self.noise_n = noise_n
        self._buffer_s = buffer_s
        self._rng = random.Random(seed)
        self._index = first_package
        self.streaming = False
        self.commands: list[str] = []  # every command line received, in order
        self._offsets = [0.0] * 6
        self._history: deque[Wrench6] = deque(maxlen=16)
        self._intact: dict[int, bytes] = {}  # index -> the frame's 24 data bytes (see IntactFrames)
        self._damaged: set[int] = set()
        self._unsent: set[int] = set()
        self._lock = threading.Lock()
        self._port: BytePort | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._out: deque[_Segment] = deque()
        self._inbuf = bytearray()
        self._stall_until = 0.0
        self._vanish_until: float | None = None  # inf = gone for good
        self._t0 = 0.0
        self._origin = 0.0  # stream schedule origin (monotonic s) and frames scheduled since
        self._scheduled = 0
        self.port_path = ""
        self.error: BaseException | None = None  # what stopped the simulator thread, if anything

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Self:
        """Open the port and start answering and streaming on a background thread."""
        self._port = self._open_port()
        self.port_path = str(self._link_path) if (self._link_path and not self._tcp) else self._port.path
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="sri-sim", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close the port (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            join_started(self._thread, 5.0)
            self._thread = None
        if self._port is not None:
            self._drop_output()
            self._port.close()
            self._port = None

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _open_port(self) -> BytePort:
        if self._tcp:
            port = TcpPort(self._tcp_port)
            self._tcp_port = port.port  # reappear on the same port
            return port
        return PtyPort(self._link_path)

    # ------------------------------------------------------------------ fault control
    def set_faults(self, faults: SriFaults) -> None:
        """Replace the fault settings (takes effect with the next frame)."""
        self.faults = faults

    def stall(self, duration_s: float) -> None:
        """Freeze the box for ``duration_s``: no output, commands ignored, package counter runs on."""
        self._stall_until = time.monotonic() + duration_s

    def vanish(self, duration_s: float | None = None) -> None:
        """Close the port now (pty: both ends and the symlink); reopen after ``duration_s`` (None: never)."""
        self._vanish_until = math.inf if duration_s is None else time.monotonic() + duration_s

    def ledger(self) -> SriLedger:
        """A snapshot of which package indices were sent intact, damaged, or not at all."""
        with self._lock:
            return SriLedger(
                IntactFrames(dict(self._intact)), frozenset(self._damaged), frozenset(self._unsent)
            )

    @property
    def next_index(self) -> int:
        """Unwrapped index the next sampled frame will get."""
        return self._index

    # ------------------------------------------------------------------ main loop
    def _run(self) -> None:
        try:
            self._loop()
        except Exception as exc:  # noqa: BLE001 - kept for the test or CLI to report (e.g. a bad wrench_source)
            self.error = exc

    def _loop(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            if self._vanish_until is not None:
                self._vanished(now)
                continue
            port = self._port
            assert port is not None
            frozen = now < self._stall_until
            period = 1.0 / self.rate_hz
            due = self._origin + (self._scheduled + 1) * period if self.streaming else now + 0.01
            timeout = min(max(due - now, 0.0005), 0.01)
            fd = port.fileno()
            want_write = [fd] if self._out and not frozen else []
            try:
                select.select([fd], want_write, [], timeout)
            except (OSError, ValueError):
                time.sleep(timeout)
            data = port.read()
            frozen = time.monotonic() < self._stall_until  # a stall may have begun while waiting
            if data and not frozen:
                self._inbuf += data
                self._handle_input()
            if not frozen:
                self._write_out(port)
            self._sample_due(time.monotonic(), frozen)

    def _vanished(self, now: float) -> None:
        if self._port is not None:
            self._drop_output()
            self._port.close()
            self._port = None
        self._sample_due(now, frozen=True)
        until = self._vanish_until
        if until is not None and now >= until:
            self._port = self._open_port()
            self._inbuf.clear()
            self._vanish_until = None
            return
        self._stop.wait(0.01)

    def _sample_due(self, now: float, frozen: bool) -> None:
        """Generate every frame whose sample instant has passed; queue them (or count them unsent)."""
        if not self.streaming:
            return
        period = 1.0 / self.rate_hz
        n_due = int((now - self._origin) / period) - self._scheduled
        if n_due <= 0:
            return
        budget = max(1024, int(self.rate_hz * self._buffer_s) * self.check.frame_size)
        queued = self._queued_bytes()
        for _ in range(n_due):
            self._scheduled += 1
            t_s = self._origin - self._t0 + self._scheduled * period
            frame, index = self._next_frame(t_s)
            if frozen or queued > budget:
                with self._lock:
                    self._unsent.add(index)
                continue
            queued += self._queue_frame(frame, index)

    def _next_frame(self, t_s: float) -> tuple[Frame, int]:
        raw = self.wrench_source(t_s)
        noise = self.noise_n
        values = [
            raw[k]
            - self._offsets[k]
            + (self._rng.gauss(0.0, noise if k < 3 else noise / 50) if noise else 0.0)
            for k in range(6)
        ]
        self._history.appendleft(tuple(values))  # type: ignore[arg-type]
        weights = self.upload_format.wma_weights
        taps = list(zip(weights, self._history, strict=False))
        total = sum(w for w, _ in taps)
        out = [sum(w * v[k] for w, v in taps) / total for k in range(6)]
        index = self._index
        self._index += 1
        frame = Frame(
            package=index % 65536, force_n=(out[0], out[1], out[2]), torque_nm=(out[3], out[4], out[5])
        )
        # report exactly what goes on the wire (float32)
        return Frame.decode(frame.encode(self.check), self.check), index

    def _queue_frame(self, frame: Frame, index: int) -> int:
        """Queue one frame with the configured random damage; returns the bytes queued."""
        faults = self.faults
        rng = self._rng
        data = bytearray(frame.encode(self.check))
        if rng.random() < faults.bit_flip_p:
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        if rng.random() < faults.drop_byte_p:
            del data[rng.randrange(len(data))]
        if rng.random() < faults.dup_byte_p:
            at = rng.randrange(len(data))
            data.insert(at, data[at])
        # a byte duplicated at either end leaves the frame itself whole, next to one stray byte
        intact = frame.encode(self.check) in data
        self._out.append(_Segment(bytes(data), index, intact, frame))
        if rng.random() < faults.garbage_p:
            burst = bytearray(rng.randbytes(rng.randint(1, faults.garbage_max_bytes)))
            if rng.random() < faults.fake_frame_p:
                fake = Frame(
                    package=rng.randrange(65536),
                    force_n=(rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-50, 50)),
                    torque_nm=(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1)),
                )
                at = rng.randrange(len(burst) + 1)
                burst[at:at] = fake.encode(self.check)
            self._out.append(_Segment(bytes(burst)))
            return len(data) + len(burst)
        return len(data)

    def _queued_bytes(self) -> int:
        return sum(len(s.data) - s.written for s in self._out)

    def _write_out(self, port: BytePort) -> None:
        while self._out:
            seg = self._out[0]
            if not port.connected and seg.index is not None:
                self._out.popleft()
                self._settle(seg, sent=False)
                continue
            n = port.write(seg.data[seg.written :])
            seg.written += n
            if seg.written < len(seg.data):
                return
            self._out.popleft()
            self._settle(seg, sent=True)

    def _settle(self, seg: _Segment, *, sent: bool) -> None:
        if seg.index is None:
            return
        with self._lock:
            if sent and seg.intact and seg.frame is not None:
                self._intact[seg.index] = seg.frame.payload()
            elif seg.written or (sent and not seg.intact):
                self._damaged.add(seg.index)
            else:
                self._unsent.add(seg.index)

    def _drop_output(self) -> None:
        while self._out:
            self._settle(self._out.popleft(), sent=False)

    # ------------------------------------------------------------------ commands
    def _handle_input(self) -> None:
        while True:
            end = self._inbuf.find(b"\r\n")
            if end < 0:
                if len(self._inbuf) > 512:
                    self._inbuf.clear()
                return
            line = bytes(self._inbuf[:end])
            del self._inbuf[: end + 2]
            try:
                command = Command.decode(line)
            except CodecError:
                continue  # the box ignores what it cannot parse
            self.commands.append(str(command))
            faults = self.faults
            if faults.babble:
                self._reply(self._rng.randbytes(self._rng.randint(8, 48)))
            elif command.name not in faults.mute:
                self._execute(command)

    def _reply(self, data: bytes) -> None:
        self._out.append(_Segment(data))

    def _ack(self, command: Command, params: str | None, ok: bool = True) -> None:
        self._reply(Ack(name=command.name, params=params, status="OK" if ok else "ERROR").encode())

    def _execute(self, cmd: Command) -> None:
        name, params = cmd.name, cmd.params
        if name == "GSD":
            if params is None:
                self.streaming = True
                self._origin, self._scheduled = time.monotonic(), 0
            elif params.upper() == "STOP":
                self.streaming = False
                self._ack(cmd, "STOP")
            else:
                self._ack(cmd, params, ok=False)
        elif name in ("SMPF", "SMPR"):
            if params == "?":
                self._ack(cmd, str(self.rate_hz))
            elif params is not None and params.isdigit() and 1 <= int(params) <= self.max_rate_hz:
                self.rate_hz = int(params)
                self._origin, self._scheduled = time.monotonic(), 0
                self._ack(cmd, params)
            else:
                self._ack(cmd, params, ok=False)
        elif name == "SGDM":
            if params == "?":
                self._ack(cmd, self.upload_format.encode())
                return
            try:
                self.upload_format = UploadFormat.decode(params or "")
            except CodecError:
                self._ack(cmd, params, ok=False)
                return
            self._history.clear()
            self._ack(cmd, params)
        elif name == "DCKMD":
            if params == "?":
                self._ack(cmd, self.check.value)
                return
            try:
                self.check = CheckMode(params)
            except ValueError:
                self._ack(cmd, params, ok=False)
                return
            self._ack(cmd, self.check.value)
        elif name == "ADJZF":
            flags = (params or "").split(";")
            if len(flags) != 6 or any(f not in ("0", "1") for f in flags):
                self._ack(cmd, params, ok=False)
                return
            raw = self.wrench_source(time.monotonic() - self._t0)
            self._offsets = [raw[k] if flags[k] == "1" else self._offsets[k] for k in range(6)]
            self._history.clear()
            self._ack(cmd, params)
        elif name == "GOD":
            frame, index = self._next_frame(time.monotonic() - self._t0)
            self._out.append(_Segment(frame.encode(self.check), index, True, frame))  # replies are clean
        elif name == "UARTCFG":
            self._ack(cmd, params)  # a pseudo-terminal has no baud rate
        else:
            self._ack(cmd, params, ok=False)
