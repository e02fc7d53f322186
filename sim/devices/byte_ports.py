"""Byte-level ports a device simulator serves on: the box's end of a pseudo-terminal, or a loopback TCP port.

Both are non-blocking and never raise on a busy or closed peer: :meth:`read` returns ``b""`` when
nothing is there and :meth:`write` returns the bytes taken (possibly 0), so a simulator's loop can
``select`` on :meth:`fileno` and move on. ``close`` is how a simulated device *vanishes*.

>>> port = PtyPort(None)
>>> port.path.startswith("/dev/"), port.write(b"ACK+GSD=STOP$OK")
(True, 15)
>>> port.close()
>>> tcp = TcpPort(0)
>>> tcp.path.startswith("tcp://127.0.0.1:"), tcp.connected, tcp.read()
(True, False, b'')
>>> tcp.close()
"""

from __future__ import annotations

import os
import socket
import tty
from pathlib import Path
from typing import Protocol

__all__ = ["BytePort", "PtyPort", "TcpPort"]


class BytePort(Protocol):
    """What a simulator's I/O loop needs from its port; ``path`` is what the driver opens."""

    path: str

    def fileno(self) -> int | None: ...

    def read(self) -> bytes: ...

    def write(self, data: bytes) -> int: ...

    @property
    def connected(self) -> bool: ...

    def close(self) -> None: ...


class PtyPort:
    """The device's end of a pseudo-terminal; the driver opens ``path`` (or the stable ``link_path``)."""

    def __init__(self, link_path: Path | None):
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no CR/LF translation
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)
        self._link = link_path
        if link_path is not None:
            tmp = link_path.with_name(link_path.name + ".new")
            tmp.unlink(missing_ok=True)
            os.symlink(self.path, tmp)
            os.replace(tmp, link_path)

    def fileno(self) -> int | None:
        return self.master

    def read(self) -> bytes:
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, InterruptedError):
            return b""

    def write(self, data: bytes) -> int:
        try:
            return os.write(self.master, data)
        except (BlockingIOError, InterruptedError):
            return 0

    @property
    def connected(self) -> bool:
        return True

    def close(self) -> None:
        """Vanish: close both ends (the driver's reads fail) and remove the symlink."""
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if self._link is not None:
            self._link.unlink(missing_ok=True)


class TcpPort:
    """A loopback TCP listener serving one client at a time (the M8128 Ethernet port); port 0: any."""

    def __init__(self, port: int):
        self._listener = socket.create_server(("127.0.0.1", port), reuse_port=False)
        self._listener.setblocking(False)
        self.port = self._listener.getsockname()[1]
        self.path = f"tcp://127.0.0.1:{self.port}"
        self._client: socket.socket | None = None

    def fileno(self) -> int | None:
        return (self._client or self._listener).fileno()

    def _accept(self) -> None:
        try:
            client, _ = self._listener.accept()
        except (BlockingIOError, OSError):
            return
        if self._client is not None:
            self._client.close()  # a new connection replaces the old one
        client.setblocking(False)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = client

    def read(self) -> bytes:
        self._accept()
        if self._client is None:
            return b""
        try:
            data = self._client.recv(4096)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            data = b""
        if not data:
            self._client.close()
            self._client = None
        return data

    def write(self, data: bytes) -> int:
        if self._client is None:
            return len(data)  # nobody listening: the bytes go nowhere (the simulator counts them unsent)
        try:
            return self._client.send(data)
        except (BlockingIOError, InterruptedError):
            return 0
        except OSError:
            self._client.close()
            self._client = None
            return 0

    @property
    def connected(self) -> bool:
        self._accept()
        return self._client is not None

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        self._listener.close()
