"""A pymodbus server on its own thread, on loopback TCP or on RTU over a pseudo-terminal pair.

Device simulators hand it a ``SimDevice`` (the pymodbus 3.x server datastore, PDU addresses); tests
use it directly to serve literal register maps.
"""

from __future__ import annotations

import asyncio
import os
import select
import threading
import tty
from collections.abc import Callable, Coroutine
from typing import Any, Literal

from pymodbus.server import ModbusSerialServer, ModbusTcpServer
from pymodbus.simulator import SimDevice

from drivers.threads import join_started

__all__ = ["ModbusServerThread", "PtyLink"]


class PtyLink:
    """Two pseudo-terminals joined back to back by a relay thread, like a null-modem cable.

    The server opens ``server_path``, the client ``client_path``; both ends stay open in this object
    so a client may close and reopen its side.
    """

    def __init__(self) -> None:
        self._fds: list[int] = []
        (ma, sa), (mb, sb) = os.openpty(), os.openpty()
        self._fds = [ma, sa, mb, sb]
        for fd in (sa, sb):
            tty.setraw(fd)
        self._ma, self._mb = ma, mb
        self.server_path, self.client_path = os.ttyname(sa), os.ttyname(sb)
        self._wake_r, self._wake_w = os.pipe()
        self._thread = threading.Thread(target=self._relay, name="pty-relay", daemon=True)
        self._thread.start()

    def _relay(self) -> None:
        peer = {self._ma: self._mb, self._mb: self._ma}
        while True:
            ready, _, _ = select.select([self._ma, self._mb, self._wake_r], [], [])
            if self._wake_r in ready:
                return
            for fd in ready:
                try:
                    os.write(peer[fd], os.read(fd, 4096))
                except OSError:
                    return

    def close(self) -> None:
        """Stop the relay and close both pseudo-terminals."""
        if not self._fds:
            return
        os.write(self._wake_w, b"x")
        join_started(self._thread, 2.0)
        for fd in [*self._fds, self._wake_r, self._wake_w]:
            os.close(fd)
        self._fds = []


class ModbusServerThread:
    """A pymodbus server for ``device`` on its own event loop thread: TCP on ``host``, or RTU on a pty.

    :param background: coroutine factories run on the server's loop while it serves (e.g. a sink feed).
    """

    def __init__(
        self,
        device: SimDevice,
        *,
        transport: Literal["tcp", "rtu"] = "tcp",
        host: str = "127.0.0.1",
        port: int = 0,
        baudrate: int = 19200,
        background: tuple[Callable[[], Coroutine[Any, Any, None]], ...] = (),
    ):
        if transport not in ("tcp", "rtu"):
            raise ValueError(f"ModbusServerThread.transport: expected 'tcp' or 'rtu', got {transport!r}")
        self.device, self.transport, self.host, self.port, self.baudrate = (
            device,
            transport,
            host,
            port,
            baudrate,
        )
        self._background = background
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: ModbusTcpServer | ModbusSerialServer | None = None
        self._thread: threading.Thread | None = None
        self._link: PtyLink | None = None
        self._ready = threading.Event()
        self._start_error: BaseException | None = None

    @property
    def url(self) -> str:
        """Where a client connects: ``tcp://host:port`` or ``rtu:///dev/pts/N?baud=B``."""
        if self.transport == "tcp":
            return f"tcp://{self.host}:{self.port}"
        assert self._link is not None, "start() first"
        return f"rtu://{self._link.client_path}?baud={self.baudrate}"

    def start(self) -> None:
        if self._thread is not None:
            return
        if self.transport == "rtu":
            self._link = PtyLink()
        self._thread = threading.Thread(target=self._run, name=f"modbus-sim-{self.transport}", daemon=True)
        self._thread.start()
        self._ready.wait(timeout=10.0)
        if self._start_error is not None or not self._ready.is_set():
            self.stop()
            raise RuntimeError(f"Modbus simulator could not start on {self.transport}: {self._start_error}")

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(self._serve())
            loop.run_forever()
        finally:
            for task in asyncio.all_tasks(loop):
                task.cancel()
            loop.run_until_complete(asyncio.sleep(0))
            loop.close()

    async def _serve(self) -> None:
        try:
            if self.transport == "tcp":
                server: ModbusTcpServer | ModbusSerialServer = ModbusTcpServer(
                    self.device, address=(self.host, self.port), ignore_missing_devices=True
                )
            else:
                assert self._link is not None
                server = ModbusSerialServer(
                    self.device,
                    port=self._link.server_path,
                    baudrate=self.baudrate,
                    ignore_missing_devices=True,
                )
            await server.serve_forever(background=True)
            if self.transport == "tcp":
                self.port = server.transport.sockets[0].getsockname()[1]  # type: ignore[union-attr]
            self._server = server
            for factory in self._background:
                asyncio.get_running_loop().create_task(factory())
        except BaseException as exc:  # noqa: BLE001 - reported by start()
            self._start_error = exc
            asyncio.get_running_loop().stop()
        finally:
            self._ready.set()

    def stop(self) -> None:
        """Shut the server down and free the port or pty."""
        loop, thread = self._loop, self._thread
        if loop is not None and thread is not None and thread.is_alive():
            if self._server is not None:
                asyncio.run_coroutine_threadsafe(self._server.shutdown(), loop).result(timeout=5.0)
            loop.call_soon_threadsafe(loop.stop)
            join_started(thread, 5.0)
        self._thread = self._loop = self._server = None
        if self._link is not None:
            self._link.close()
            self._link = None
        self._ready.clear()
