"""Byte transports for drivers: serial ports (pyserial) and TCP sockets, chosen by URL.

A transport either returns exactly the bytes asked for or raises: a short read is a
:class:`~drivers.base.DeviceTimeoutError`, a dead link a :class:`~drivers.base.DeviceConnectionError`.

URLs: ``/dev/ttyUSB0`` or ``serial:///dev/ttyUSB0?baud=921600`` for serial, ``tcp://host:port``
for TCP. Anything pyserial's ``serial_for_url`` understands (``loop://``, ``socket://``) also works.
"""

from __future__ import annotations

import select
import socket
import time
from typing import Protocol
from urllib.parse import parse_qs, urlparse

from drivers.base import DeviceConnectionError, DeviceTimeoutError


class Transport(Protocol):
    """What a driver needs from a link."""

    name: str

    def open(self) -> None: ...

    def write(self, data: bytes) -> None: ...

    def read_some(self, max_bytes: int, timeout_s: float) -> bytes:
        """Up to ``max_bytes`` bytes, waiting at most ``timeout_s``; ``b""`` when none arrived."""
        ...

    def read_exact(self, n: int, timeout_s: float) -> bytes: ...

    def reset_input(self) -> None:
        """Discard whatever is waiting in the receive buffer."""
        ...

    def close(self) -> None: ...


class _ReadExactMixin:
    name: str

    def read_some(self, max_bytes: int, timeout_s: float) -> bytes:  # pragma: no cover - overridden
        raise NotImplementedError

    def read_exact(self, n: int, timeout_s: float) -> bytes:
        deadline = time.monotonic() + timeout_s
        buf = bytearray()
        while len(buf) < n:
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeviceTimeoutError(f"{self.name}: got {len(buf)} of {n} bytes within {timeout_s} s")
            buf += self.read_some(n - len(buf), left)
        return bytes(buf)


class SerialTransport(_ReadExactMixin):
    """A serial port through pyserial (8N1 by default).

    :param port: device path or pyserial URL.
    :param baud: baud rate.
    """

    def __init__(self, port: str, *, baud: int = 115200):
        self.port = port
        self.baud = baud
        self.name = port
        self._serial = None

    def open(self) -> None:
        import serial

        try:
            self._serial = serial.serial_for_url(
                self.port, baudrate=self.baud, bytesize=8, parity="N", stopbits=1, timeout=0, exclusive=None
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceConnectionError(f"{self.port}: cannot open serial port ({_short(exc)})") from None

    def _port(self):
        if self._serial is None:
            raise DeviceConnectionError(f"{self.port}: serial port is not open")
        return self._serial

    def write(self, data: bytes) -> None:
        import serial

        try:
            self._port().write(data)
            self._port().flush()
        except (serial.SerialException, OSError) as exc:
            raise DeviceConnectionError(f"{self.port}: write failed ({_short(exc)})") from None

    def read_some(self, max_bytes: int, timeout_s: float) -> bytes:
        import serial

        port = self._port()
        try:
            fd = port.fileno()
        except (AttributeError, NotImplementedError, serial.SerialException):
            fd = None
        try:
            if fd is not None:
                ready, _, _ = select.select([fd], [], [], max(0.0, timeout_s))
                if not ready:
                    return b""
                data = port.read(max_bytes)
                if not data:
                    # select said readable but nothing came: the other end has gone (pty closed)
                    raise DeviceConnectionError(f"{self.port}: port vanished (readable but no data)")
                return data
            port.timeout = max(0.0, timeout_s)
            return port.read(max_bytes)
        except (serial.SerialException, OSError) as exc:
            raise DeviceConnectionError(f"{self.port}: read failed ({_short(exc)})") from None

    def reset_input(self) -> None:
        if self._serial is not None:
            try:
                self._serial.reset_input_buffer()
            except Exception:  # noqa: BLE001 - best effort on a dying port
                pass

    def close(self) -> None:
        if self._serial is not None:
            try:
                self._serial.close()
            finally:
                self._serial = None


class TcpTransport(_ReadExactMixin):
    """A TCP client socket with connect and I/O timeouts.

    :param host: host name or address.
    :param port: TCP port.
    :param connect_timeout_s: how long ``open`` waits for the connection.
    """

    def __init__(self, host: str, port: int, *, connect_timeout_s: float = 2.0):
        self.host = host
        self.port = port
        self.connect_timeout_s = connect_timeout_s
        self.name = f"tcp://{host}:{port}"
        self._sock: socket.socket | None = None

    def open(self) -> None:
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout_s)
        except OSError as exc:
            raise DeviceConnectionError(f"{self.name}: cannot connect ({_short(exc)})") from None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = sock

    def _socket(self) -> socket.socket:
        if self._sock is None:
            raise DeviceConnectionError(f"{self.name}: not connected")
        return self._sock

    def write(self, data: bytes) -> None:
        sock = self._socket()
        try:
            sock.settimeout(self.connect_timeout_s)
            sock.sendall(data)
        except OSError as exc:
            raise DeviceConnectionError(f"{self.name}: send failed ({_short(exc)})") from None

    def read_some(self, max_bytes: int, timeout_s: float) -> bytes:
        sock = self._socket()
        try:
            sock.settimeout(max(1e-4, timeout_s))
            data = sock.recv(max_bytes)
        except TimeoutError:
            return b""
        except OSError as exc:
            raise DeviceConnectionError(f"{self.name}: receive failed ({_short(exc)})") from None
        if not data:
            raise DeviceConnectionError(f"{self.name}: connection closed by peer")
        return data

    def reset_input(self) -> None:
        sock = self._sock
        if sock is None:
            return
        sock.setblocking(False)
        try:
            while sock.recv(65536):
                pass
        except (BlockingIOError, OSError):
            pass
        finally:
            sock.setblocking(True)

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None


def open_transport(url: str, *, baud: int = 115200, connect_timeout_s: float = 2.0) -> Transport:
    """Build (not open) the transport a URL names: ``tcp://h:p``, ``serial://dev?baud=N`` or a device path."""
    parsed = urlparse(url)
    if parsed.scheme == "tcp":
        if not parsed.hostname or parsed.port is None:
            raise ValueError(f"bad TCP URL {url!r}: expected tcp://HOST:PORT")
        return TcpTransport(parsed.hostname, parsed.port, connect_timeout_s=connect_timeout_s)
    if parsed.scheme == "serial":
        query = parse_qs(parsed.query)
        if "baud" in query:
            baud = int(query["baud"][0])
        return SerialTransport(parsed.path, baud=baud)
    if parsed.scheme in ("", "file"):
        return SerialTransport(parsed.path or url, baud=baud)
    return SerialTransport(url, baud=baud)  # loop://, socket://, rfc2217:// via pyserial


def _short(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]
