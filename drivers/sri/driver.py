"""Driver for the SRI M3815A1 6-axis F/T sensor through its M8128 interface box (serial or TCP).

The handshake stops the stream before configuring (``AT+GSD=STOP``, drain, flush), then sends each
command and waits for its ``ACK+`` line. Streaming frames are decoded on an acquisition thread into
:class:`~drivers.base.WrenchSample` (``seq`` = package number, ``t_host_ns`` = host monotonic time
the frame's last byte arrived, ``t_device_ns`` = unwrapped package number / rate). A stalled or
vanished link is detected within ``stall_timeout_s`` and reconnected with exponential backoff and
a fresh handshake; lost packages are reported as ``gap`` events, never hidden.

>>> SriConfig(url="/dev/ttyUSB0", rate_hz=1000)  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
ValueError: SriConfig.rate_hz=1000 needs ... baud=115200 carries at most 371 frames/s: ...
"""

from __future__ import annotations

import threading
import time
from typing import Any

from drivers.base import (
    DeviceConnectionError,
    DeviceEvent,
    DeviceStatus,
    DeviceTimeoutError,
    DriverError,
    ForceTorqueSensor,
    WrenchSample,
)
from drivers.clock import MONOTONIC, Clock
from drivers.sri.codec import (
    ACK_PREFIX,
    PACKAGE_MODULUS,
    Ack,
    AckScanner,
    CodecError,
    Command,
    Frame,
)
from drivers.sri.config import (
    SriAckTimeoutError,
    SriCommandError,
    SriConfig,
    SriReplyError,
)
from drivers.sri.decoder import FrameDecoder, Received
from drivers.threads import join_started
from drivers.transport import Transport, open_transport

#: How the box's reply to ``AT+GSD=STOP`` begins (its ``ACK+`` line; the rest is not documented).
STOP_REPLY = ACK_PREFIX + b"GSD"

__all__ = ["SriAckTimeoutError", "SriCommandError", "SriConfig", "SriFtSensor", "SriReplyError"]


class SriFtSensor(ForceTorqueSensor):
    """An SRI M3815A1 sensor on an M8128 box: ``connect → configure → start → stop → close``.

    ``counters`` (frames, bad frames, gaps, lost, reconnects, ...) go into the session metadata.
    Subscribers receive :class:`WrenchSample` and :class:`DeviceEvent` (``gap``, ``link_lost``,
    ``reconnect``, ``renumber``, ``error``) on the acquisition thread (a stream's last frame may come on
    the thread that calls :meth:`stop`).

    :param config: link and acquisition settings.
    :param name: role on the bench, used in topic names.
    :param clock: host clock for ``t_host_ns``.
    """

    def __init__(self, config: SriConfig, *, name: str = "ft", clock: Clock = MONOTONIC):
        super().__init__(name)
        self.config = config
        self._clock = clock
        self._transport: Transport | None = None
        self._decoder = FrameDecoder(config.check)
        self._thread: threading.Thread | None = None
        self._halt = threading.Event()
        self._draining = threading.Event()  # stop() asked the box to stop: the quiet line is no stall
        self._stop_replied = threading.Event()  # ... and its reply line has been read
        self._last_byte_ns = 0
        self._stats = dict.fromkeys(("frames", "gaps", "lost", "reconnects", "link_losses", "renumbers"), 0)
        self._last_u: int | None = None  # unwrapped package number of the last sample
        self._last_t_ns = 0
        self._last_frame_ns = 0
        self.link_up = False
        self.last_error: BaseException | None = None

    def __repr__(self) -> str:
        return f"SriFtSensor({self.name!r})"

    __str__ = __repr__

    @property
    def _where(self) -> str:
        return f"{self} on {self.config.url}"

    @property
    def counters(self) -> dict[str, int]:
        """Frame, error, loss and link counters, for the session metadata."""
        dec = self._decoder
        return {
            **self._stats,
            "bad_frames": dec.bad_frames,
            "unconfirmed": dec.unconfirmed,
            "resyncs": dec.resyncs,
            "skipped_bytes": dec.skipped_bytes,
            "duplicates": dec.duplicates,
            "decoder_errors": dec.internal_errors,
        }

    # ------------------------------------------------------------------ lifecycle
    def connect(self) -> None:
        """Open the serial port or TCP socket (no bytes are sent yet)."""
        self._require(DeviceStatus.CLOSED)
        self._transport = self._open()
        self.status = DeviceStatus.CONNECTED
        self.link_up = True

    def configure(self) -> None:
        """Stop any stream, then set rate, upload format and check mode, each confirmed by its ACK."""
        self._require(DeviceStatus.CONNECTED, DeviceStatus.CONFIGURED)
        self._handshake(self._link())
        self.status = DeviceStatus.CONFIGURED

    def tare(self) -> None:
        """Zero all six channels at the current load (``AT+ADJZF=1;1;1;1;1;1``); not while streaming."""
        self._require(DeviceStatus.CONNECTED, DeviceStatus.CONFIGURED)
        link = self._link()
        self._stop_stream(link)
        self._command(link, Command(name="ADJZF", params="1;1;1;1;1;1"))

    def read_once(self) -> WrenchSample:
        """One reading by ``AT+GOD`` (when not streaming): the reply must be exactly one valid frame.

        The reply is checked in ``config.check`` mode; after :meth:`configure` the box is in it.
        """
        self._require(DeviceStatus.CONNECTED, DeviceStatus.CONFIGURED)
        link = self._link()
        self._stop_stream(link)
        command = Command(name="GOD")
        link.write(command.encode())
        size = self.config.check.frame_size
        try:
            raw = link.read_exact(size, self.config.ack_timeout_s)
        except DeviceTimeoutError:
            raise DeviceTimeoutError(
                f"{self._where}: no {size}-byte frame in reply to {command} within {self.config.ack_timeout_s} s"
            ) from None
        try:
            frame = Frame.decode(raw, self.config.check)
        except CodecError as exc:
            raise SriReplyError(
                f"{self._where}: bad reply to {command} ({exc}; is the check mode right?)"
            ) from None
        t_ns = self._clock.now_ns()
        return self._sample(frame, self._unwrap(frame.package, t_ns), t_ns)

    def start(self) -> None:
        """Start streaming (``AT+GSD``, which has no ACK) and the acquisition thread."""
        self._require(DeviceStatus.CONFIGURED)
        link = self._link()
        self._decoder.reset()
        self._decoder.ending = False
        self._draining.clear()
        link.write(Command(name="GSD").encode())
        self._last_frame_ns = self._last_byte_ns = self._clock.now_ns()
        self._halt.clear()
        self._thread = threading.Thread(target=self._acquire, name=f"sri:{self.name}", daemon=True)
        self._thread.start()
        self.status = DeviceStatus.RUNNING

    def stop(self) -> None:
        """Stop the box's stream, keep the frames still on the line, then the acquisition thread; safe when not running.

        The thread reads on until the box's ``ACK+GSD`` reply line (or a quiet line, ``4 × stop_drain_s``),
        so frames sent before the box took ``AT+GSD=STOP`` are delivered, not flushed with the input by the
        next handshake (a tare mid-session lost one or more). A last frame no header or reply line has
        followed yet is delivered on the caller's thread.
        """
        told = False  # the box told to stop already
        if self._thread is not None:
            try:
                if self.status is DeviceStatus.RUNNING and self._transport is not None and self.link_up:
                    told = True
                    self._stop_replied.clear()
                    self._draining.set()
                    self._decoder.ending = True  # the reply line after the last frame ends the stream
                    self._send_stop()
                    self._wait_for_reply()
            finally:
                self._halt.set()
                halted = join_started(self._thread, 10 * self.config.ack_timeout_s + 5)
                self._thread = None
                self._draining.clear()
            try:
                if halted:  # else the thread still owns the decoder
                    for rec in self._decoder.flush_timed():
                        self._deliver(rec)
            except Exception as exc:  # noqa: BLE001 - a subscriber's error, reported as the thread would
                self.last_error = exc
                self._event("error", f"delivering the last frame: {type(exc).__name__}: {exc}")
            finally:
                self._decoder.ending = False
        if self.status is DeviceStatus.RUNNING:
            self.status = DeviceStatus.CONFIGURED
            if not told:
                self._send_stop()

    def _send_stop(self) -> None:
        link = self._transport  # the acquisition thread may drop it (a vanished port) at any time
        if link is not None and self.link_up:
            try:
                link.write(Command(name="GSD", params="STOP").encode())
            except DriverError:
                pass

    def _wait_for_reply(self) -> None:
        """Until the acquisition thread has read the stop's reply line; without one, until no byte has come
        for ``4 × stop_drain_s``; at most ``ack_timeout_s``."""
        quiet_ns = round(4 * self.config.stop_drain_s * 1e9)
        deadline = time.monotonic() + self.config.ack_timeout_s
        while time.monotonic() < deadline and self._thread is not None and self._thread.is_alive():
            if self._stop_replied.is_set() or self._clock.now_ns() - self._last_byte_ns >= quiet_ns:
                return
            time.sleep(0.005)

    def close(self) -> None:
        """Stop and release the port; safe to call more than once."""
        self.stop()
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        self.link_up = False
        self.status = DeviceStatus.CLOSED

    # ------------------------------------------------------------------ protocol
    def _open(self) -> Transport:
        cfg = self.config
        link = open_transport(cfg.url, baud=cfg.baud, connect_timeout_s=cfg.connect_timeout_s)
        try:
            link.open()
        except DeviceConnectionError as exc:
            raise DeviceConnectionError(f"{self}: {exc}") from None
        return link

    def _link(self) -> Transport:
        if self._transport is None:
            raise DeviceConnectionError(f"{self}: not connected (call connect first)")
        return self._transport

    def _stop_stream(self, link: Transport) -> None:
        """``AT+GSD=STOP``, read until the line is quiet (or ``ack_timeout_s``), then flush the input."""
        link.write(Command(name="GSD", params="STOP").encode())
        quiet_s = self.config.stop_drain_s
        deadline = time.monotonic() + self.config.ack_timeout_s
        while quiet_s > 0 and time.monotonic() < deadline:
            if not link.read_some(4096, min(quiet_s, max(0.0, deadline - time.monotonic()))):
                break
        link.reset_input()

    def _command(self, link: Transport, command: Command, expect: str | None = None) -> Ack:
        """Send one command and wait for its ``ACK+`` line; other lines and stray bytes are skipped."""
        timeout_s = self.config.ack_timeout_s
        link.write(command.encode())
        scanner = AckScanner()
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            for ack in scanner.feed(link.read_some(256, left)):
                if ack.name != command.name:
                    continue
                if not ack.ok or (
                    expect is not None and (ack.params or "").strip().upper() != expect.upper()
                ):
                    raise SriCommandError(self._where, command, ack)
                return ack
        hint = f"is this an SRI M8128{'' if self.config.is_tcp else f' at {self.config.baud} baud'}?"
        raise SriAckTimeoutError(self._where, command, timeout_s, scanner.other_bytes, scanner.sample, hint)

    def _handshake(self, link: Transport) -> None:
        cfg = self.config
        self._stop_stream(link)
        self._command(link, Command(name="SMPF", params=str(cfg.rate_hz)), expect=str(cfg.rate_hz))
        self._command(link, Command(name="SGDM", params=cfg.upload_format.encode()))
        self._command(link, Command(name="DCKMD", params=cfg.check.value), expect=cfg.check.value)

    # ------------------------------------------------------------------ acquisition
    def _acquire(self) -> None:
        try:
            self._acquire_loop()
        except Exception as exc:  # noqa: BLE001 - reported as an event, the thread must not die silently
            self.last_error = exc
            self.link_up = False
            self._event("error", f"acquisition stopped: {type(exc).__name__}: {exc}")

    def _acquire_loop(self) -> None:
        cfg = self.config
        poll_s = min(0.05, cfg.stall_timeout_s / 4)
        stall_ns = int(cfg.stall_timeout_s * 1e9)
        tail = b""  # the last bytes read, so a reply split between reads is still seen
        while not self._halt.is_set():
            try:
                data = self._link().read_some(4096, poll_s)
            except DeviceConnectionError as exc:
                if self._draining.is_set():  # stopping anyway: no reconnect that would restart the stream
                    self.link_up = False
                    return
                if not self._recover(f"port vanished ({exc})"):
                    return
                continue
            now = self._clock.now_ns()
            if data:
                self._last_byte_ns = now
                for rec in self._decoder.feed_timed(data, now):
                    self._deliver(rec)
                if self._draining.is_set() and STOP_REPLY in tail + data:
                    self._stop_replied.set()
                tail = data[-(len(STOP_REPLY) - 1) :]
            if now - self._last_frame_ns > stall_ns:
                for rec in self._decoder.flush_timed():
                    self._deliver(rec)
                if now - self._last_frame_ns > stall_ns and not self._draining.is_set() and not self._recover(
                    f"stalled: no valid frame for {cfg.stall_timeout_s} s"
                ):
                    return

    def _recover(self, reason: str) -> bool:
        """Report the lost link, then reopen and re-handshake with backoff; False if giving up."""
        cfg = self.config
        self.link_up = False
        self._stats["link_losses"] += 1
        self._event("link_lost", f"{reason}; last package {self._last_package()}")
        down_ns = self._clock.now_ns()
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        if not cfg.reconnect:
            self.last_error = DeviceConnectionError(f"{self._where}: {reason}")
            return False
        delay, attempts = cfg.reconnect_initial_s, 0
        while not self._halt.is_set():
            attempts += 1
            link: Transport | None = None
            try:
                link = self._open()
                self._handshake(link)
                self._decoder.reset()
                link.write(Command(name="GSD").encode())
            except DriverError as exc:
                self.last_error = exc
                if link is not None:
                    link.close()
                self._halt.wait(delay)
                delay = min(delay * 2, cfg.reconnect_max_s)
                continue
            self._transport = link
            self.link_up = True
            self._stats["reconnects"] += 1
            self._last_frame_ns = now = self._clock.now_ns()
            self._event("reconnect", f"after {attempts} attempt(s), {(now - down_ns) / 1e9:.2f} s down")
            return True
        return False

    def _last_package(self) -> str:
        return "none" if self._last_u is None else str(self._last_u % PACKAGE_MODULUS)

    def _unwrap(self, package: int, t_ns: int) -> int:
        """Unwrapped package number; wraps the 16-bit counter skipped during an outage come from host time."""
        last = self._last_u
        if last is None:
            return package
        lost = (package - last - 1) % PACKAGE_MODULUS
        expected = (t_ns - self._last_t_ns) / 1e9 * self.config.rate_hz - 1
        wraps = max(0, round((expected - lost) / PACKAGE_MODULUS))
        return last + 1 + lost + wraps * PACKAGE_MODULUS

    def _deliver(self, rec: Received) -> None:
        frame, t_ns = rec
        self._last_frame_ns = max(self._last_frame_ns, t_ns)
        u = self._unwrap(frame.package, t_ns)
        last = self._last_u
        if last is not None and u > last + 1:
            lost = u - last - 1
            rate = self.config.rate_hz
            expected = (t_ns - self._last_t_ns) / 1e9 * rate
            if lost > 1.5 * expected + rate + 10:  # more numbers skipped than time allows: box restarted?
                estimate = max(0, round(expected) - 1)
                self._stats["renumbers"] += 1
                self._event(
                    "renumber",
                    f"package {last % PACKAGE_MODULUS} -> {frame.package} does not fit {expected / rate:.2f} s; "
                    f"about {estimate} lost (from host time)",
                    t_ns=t_ns,
                )
                u = last + 1 + estimate
                lost = estimate
            if lost:
                self._stats["gaps"] += 1
                self._stats["lost"] += lost
                first, final = (last + 1) % PACKAGE_MODULUS, (u - 1) % PACKAGE_MODULUS
                self._emit(
                    DeviceEvent(
                        t_device_ns=self._device_ns(last + 1),
                        t_host_ns=t_ns,
                        seq=first,
                        kind="gap",
                        detail=f"lost {lost} packages {first}..{final}",
                    )
                )
        self._last_u, self._last_t_ns = u, t_ns
        self._stats["frames"] += 1
        self._emit(self._sample(frame, u, t_ns))

    def _device_ns(self, u: int) -> int:
        return u * 1_000_000_000 // self.config.rate_hz

    def _sample(self, frame: Frame, u: int, t_ns: int) -> WrenchSample:
        return WrenchSample(
            t_device_ns=self._device_ns(u),
            t_host_ns=t_ns,
            seq=frame.package,
            force_n=frame.force_n,
            torque_nm=frame.torque_nm,
        )

    def _event(self, kind: str, detail: str, *, t_ns: int | None = None) -> None:
        t = self._clock.now_ns() if t_ns is None else t_ns
        u = self._last_u if self._last_u is not None else 0
        self._emit(
            DeviceEvent(
                t_device_ns=self._device_ns(u), t_host_ns=t, seq=u % PACKAGE_MODULUS, kind=kind, detail=detail
            )
        )

    def describe(self) -> dict[str, Any]:
        """Config as plain strings, for the session metadata."""
        cfg = self.config
        return {
            "device": "SRI M3815A1 via M8128",
            "url": cfg.url,
            "baud": str(cfg.baud),
            "rate_hz": str(cfg.rate_hz),
            "check": cfg.check.value,
            "upload_format": cfg.upload_format.encode(),
        }
