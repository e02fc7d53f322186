"""Protocol-level simulator of a Han's Elfin controller: a TCP server on 127.0.0.1 in a thread.

It speaks both command generations (protocols.md §2) on top of :class:`~sim.devices.elfin_fsm.ElfinController`
(with the servo mode of :class:`~sim.devices.elfin_servo.ServoController`),
which runs the controller FSM (power-up Blackout48V 7 → ... → StandBy 33; Moving 25; Error 22;
EmergencyStop 5; Reseting 19), refuses commands in the wrong state with ``Fail`` codes, and moves
the flange along trapezoidal-velocity lines in wall time; the server pushes the commanded pose to
``flange_sink`` at every tick (e.g. the phantom's mocap flange). Joints are the Elfin 3's
(:meth:`ElfinSimulator.fk`, :meth:`ElfinSimulator.ik`).

Faults for tests: :meth:`~ElfinSimulator.inject_estop`, :meth:`~ElfinSimulator.inject_error`,
:meth:`~ElfinSimulator.drop_connections`, :meth:`~ElfinSimulator.stall_next_reply`,
:meth:`~ElfinSimulator.reorder_next_reply`, :meth:`~ElfinSimulator.replace_next_reply`.

>>> with ElfinSimulator(ElfinSimConfig(powered=True)) as sim:
...     sim.fsm
33
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections import defaultdict
from collections.abc import Callable

from drivers.elfin.codec import Reply, ReplyStatus, Request, split_frame
from drivers.elfin.dialects import DialectName
from drivers.threads import join_started
from sim.devices.elfin_fsm import ElfinSimConfig, FailCode, RefusedError
from sim.devices.elfin_servo import SERVO_COMMANDS, ServoController

__all__ = ["ElfinSimConfig", "ElfinSimulator", "FailCode"]

_COMMON = {
    "Electrify": {0},
    "BlackOut": {0},
    "StartMaster": {0, 1},
    "CloseMaster": {0, 1},
    "GrpPowerOn": {1},
    "GrpPowerOff": {1},
    "GrpReset": {1},
    "GrpStop": {1},
    "SetOverride": {2},
    "ReadOverride": {1},
}
_CURRENT = {"WayPoint": {24}, "ReadActPos": {1}, "ReadRobotState": {1}, "ReadCurFSM": {1}, **SERVO_COMMANDS}
_LEGACY = {
    "MoveL": {7},
    "MoveJ": {7},
    "MoveRelL": {4},
    "ReadMoveState": {1},
    "ReadPcsActualPos": {1},
    "ReadAcsActualPos": {1},
}
_TEXT_FIELDS = {"WayPoint": {13, 14, 23}}  # tcpName, ucsName, cmdID


class ElfinSimulator(ServoController):
    """The controller: start()/stop() (or ``with``), then connect a driver to ``address``.

    :param config: simulator settings.
    :param flange_sink: called with the commanded flange pose (mm, deg) at every tick, from the
        simulator's thread.
    :param flange_source: if given, returns the pose the arm actually reached (e.g. the phantom's
        welded tool); ``ReadActPos`` reports it instead of the commanded pose.
    """

    def __init__(
        self,
        config: ElfinSimConfig | None = None,
        *,
        flange_sink: Callable[[tuple[float, ...]], None] | None = None,
        flange_source: Callable[[], tuple[float, ...]] | None = None,
    ):
        super().__init__(config or ElfinSimConfig(), flange_source=flange_source)
        cfg = self.config
        self.flange_sink = flange_sink
        self._commands = dict(_COMMON)
        if cfg.dialect in (None, DialectName.CURRENT):
            self._commands.update(_CURRENT)
        if cfg.dialect in (None, DialectName.LEGACY):
            self._commands.update(_LEGACY)
        self._stall: tuple[str | None, float | None] | None = None
        self._reorder: str | None = None
        self._replace: tuple[str | None, bytes] | None = None
        #: raw chunks and decoded requests received on every connection, in order (kept while
        #: ``keep_request_log``; a long soak turns it off)
        self.received: list[bytes] = []
        self.requests: list[Request] = []
        self.keep_request_log = True
        #: CLOCK_MONOTONIC ns of every OK reply sent, by command name (what a recording is checked against)
        self.reply_times: defaultdict[str, list[int]] = defaultdict(list)
        self.connections_accepted = 0
        self._writers: set[asyncio.StreamWriter] = set()
        self._tasks: set[asyncio.Task] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._stopping: asyncio.Event | None = None
        self._error: BaseException | None = None
        self.address: tuple[str, int] = (cfg.host, cfg.port)

    # ------------------------------------------------------------------ lifecycle
    @property
    def host(self) -> str:
        return self.address[0]

    @property
    def port(self) -> int:
        return self.address[1]

    def start(self) -> ElfinSimulator:
        """Start serving in a background thread; returns once ``address`` is bound."""
        self._thread = threading.Thread(target=self._run, name="elfin-sim", daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        if self._error is not None:
            raise self._error
        return self

    def stop(self) -> None:
        """Close every connection and the listening socket; re-raises an exception from ``flange_sink``."""
        if self._loop is not None and self._stopping is not None and self._thread is not None:
            self._loop.call_soon_threadsafe(self._stopping.set)
            join_started(self._thread)
            self._thread = None
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    def __enter__(self) -> ElfinSimulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        except BaseException as exc:  # noqa: BLE001 - handed to the thread that calls start/stop
            self._error = exc
        finally:
            loop.close()
            self._ready.set()

    async def _main(self) -> None:
        self._stopping = asyncio.Event()
        server = await asyncio.start_server(self._on_connect, self.config.host, self.config.port)
        self.address = tuple(server.sockets[0].getsockname()[:2])  # type: ignore[assignment]
        tick = asyncio.create_task(self._tick())
        self._ready.set()
        try:
            await self._stopping.wait()
        finally:
            # Stop accepting first, then let accepts already under way finish: in Python 3.11 an accept
            # that completes after server.close() leaks its socket (Server._attach asserts).
            loop = asyncio.get_running_loop()
            for sock in server.sockets:
                loop.remove_reader(sock.fileno())
            for _ in range(3):
                await asyncio.sleep(0)
            server.close()
            tick.cancel()
            aborted: set[asyncio.StreamWriter] = set()
            quiet = 0
            while quiet < 5:  # until no connection is left, even one whose accept was under way
                fresh = self._writers - aborted
                for writer in fresh:
                    writer.transport.abort()
                aborted |= fresh
                for task in list(self._tasks):
                    task.cancel()  # handlers swallow it and close their writer
                await asyncio.sleep(0)
                quiet = 0 if (fresh or self._tasks) else quiet + 1
            await asyncio.gather(tick, return_exceptions=True)
            await server.wait_closed()
            if tick.done() and not tick.cancelled() and tick.exception() is not None:
                raise tick.exception()  # type: ignore[misc]

    async def _tick(self) -> None:
        period = 1.0 / self.config.tick_hz
        next_t = time.monotonic()
        while True:
            with self._lock:
                self._advance(time.monotonic())
                pose = tuple(float(v) for v in self._pose)
            if self.flange_sink is not None:
                self.flange_sink(pose)
            next_t = max(
                next_t + period, time.monotonic() - period
            )  # absolute deadlines; no bursts after a stall
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))

    # ------------------------------------------------------------------ link faults and logs
    def drop_connections(self) -> int:
        """Close every client connection now (the listener stays up); returns how many were closed."""

        async def close_all() -> int:
            writers = list(self._writers)
            for writer in writers:
                writer.close()
            return len(writers)

        assert self._loop is not None, "simulator not started"
        return asyncio.run_coroutine_threadsafe(close_all(), self._loop).result(5.0)

    def stall_next_reply(self, *, command: str | None = None, delay_s: float | None = None) -> None:
        """Hold the next reply (to ``command``, or to anything) for ``delay_s``, or forever if None."""
        with self._lock:
            self._stall = (command, delay_s)

    def reorder_next_reply(self, *, command: str | None = None) -> None:
        """Send a reply for another command just before the next reply (to ``command``, or to anything)."""
        with self._lock:
            self._reorder = command or "*"

    def replace_next_reply(self, raw: bytes, *, command: str | None = None) -> None:
        """Send ``raw`` bytes instead of the next reply (to ``command``, or to anything): malformed replies."""
        with self._lock:
            self._replace = (command, bytes(raw))

    def clear_logs(self) -> None:
        """Forget the received-bytes and request logs."""
        self.received.clear()
        self.requests.clear()

    @property
    def bytes_received(self) -> int:
        return sum(len(chunk) for chunk in list(self.received))

    # ------------------------------------------------------------------ protocol
    def _on_connect(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """Called as the connection is made: register it at once, so a shutdown can never miss it."""
        self._writers.add(writer)
        self.connections_accepted += 1
        task = asyncio.get_running_loop().create_task(self._client(reader, writer))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        buf = bytearray()
        try:
            while data := await reader.read(4096):
                if self.keep_request_log:
                    self.received.append(data)
                buf += data
                while (split := split_frame(buf)).consumed:
                    del buf[: split.consumed]
                    if split.frame is not None and split.frame.strip():
                        await self._serve(split.frame, writer)
        except (ConnectionError, asyncio.CancelledError):
            pass  # the client went away, or the server is stopping
        finally:
            self._writers.discard(writer)
            writer.close()

    async def _serve(self, frame: bytes, writer: asyncio.StreamWriter) -> None:
        try:
            request = Request.decode(frame)
        except ValueError:
            await self._send(writer, Reply.errorcmd())
            return
        if self.keep_request_log:
            self.requests.append(request)
        with self._lock:
            stall = self._stall if self._stall and self._stall[0] in (None, request.name) else None
            if stall:
                self._stall = None
            reorder = self._reorder in ("*", request.name)
            if reorder:
                self._reorder = None
            replace = self._replace if self._replace and self._replace[0] in (None, request.name) else None
            if replace:
                self._replace = None
        reply = await self._handle(request)
        if replace:
            if not writer.is_closing():
                writer.write(replace[1])
                await writer.drain()
            return
        if reorder:
            other = next(
                c
                for c in ("ReadRobotState", "ReadMoveState", "ReadCurFSM")
                if c in self._commands and c != request.name
            )
            await self._send(writer, await self._handle(Request(other, ("0",))))
        if stall:
            if stall[1] is None:
                return
            await asyncio.sleep(stall[1])
        await self._send(writer, reply)

    async def _send(self, writer: asyncio.StreamWriter, reply: Reply) -> None:
        if writer.is_closing():
            return
        writer.write(reply.encode())
        await writer.drain()
        if reply.status is ReplyStatus.OK:
            self.reply_times[reply.name].append(time.monotonic_ns())

    async def _handle(self, request: Request) -> Reply:
        name, args = request.name, request.args
        counts = self._commands.get(name)
        if counts is None:
            return Reply.errorcmd()
        try:
            if len(args) not in counts:
                raise RefusedError(FailCode.FORMAT)
            text = _TEXT_FIELDS.get(name, set())
            try:
                nums = [0.0 if i in text else float(a) for i, a in enumerate(args)]
            except ValueError:
                raise RefusedError(FailCode.PARAM) from None
            if args and name not in ("Electrify", "BlackOut") and nums[0] != 0:
                raise RefusedError(FailCode.ROBOT_NOT_EXIST)
            if name in ("Electrify", "StartMaster"):
                await self._power_step(name)
                return Reply.ok(name)
            with self._lock:
                self._advance(time.monotonic())
                return Reply.ok(name, *self._execute(name, nums))
        except RefusedError as fail:
            return Reply.fail(name, fail.code)

    async def _power_step(self, name: str) -> None:
        with self._lock:
            step = self._power_begin(name)
        if step is None:
            return
        await asyncio.sleep(step.duration_s)  # the controller answers once the step is done
        with self._lock:
            self._power_done(name, step)
