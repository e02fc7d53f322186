"""Protocol-level simulator of a Han's Elfin controller: a TCP server on 127.0.0.1 in a thread.

It speaks both command generations (protocols.md §2), runs the controller FSM (power-up
Blackout48V 7 → Electrifying 8 → ControllerDisconnect 14 → Disable 24 → Enabling 23 → StandBy 33;
Moving 25; Error 22; EmergencyStop 5; Reseting 19), refuses commands in the wrong state with
``Fail`` codes, and moves the flange along trapezoidal-velocity lines in wall time, pushing the
commanded pose to ``flange_sink`` at every tick (e.g. the phantom's mocap flange).

Joints: there is no kinematic model; joints map to the pose through a fixed linear "toy"
kinematics (:meth:`ElfinSimulator.fk`), just so joint moves and joint readings are consistent.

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
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from drivers.elfin_codec import (
    FSM_DISABLE,
    FSM_ERROR,
    FSM_ESTOP,
    FSM_MOVING,
    FSM_STANDBY,
    MOVE_ERROR,
    MOVE_FREE,
    MOVE_MOVING,
    MOVE_WAITING,
    DialectName,
    Reply,
    Request,
    split_frame,
)
from sim.trajectory import TrapezoidalMove

Pose = tuple[float, float, float, float, float, float]
FSM_BLACKOUT, FSM_ELECTRIFYING, FSM_NO_MASTER, FSM_CONNECTING, FSM_ENABLING, FSM_RESETTING = (
    7,
    8,
    14,
    15,
    23,
    19,
)
_TOY_GAIN = np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0])  # pose units per joint degree


class FailCode(IntEnum):
    """Fail codes the simulator sends. Chosen here: the controller's table is not public (§2.4)."""

    NOT_READY = 20018  # the code seen for MoveRelL while not ready; used for every wrong-state refusal
    FORMAT = 39500  # wrong field count (REC_FormatError)
    PARAM = 39501  # a field is not a number or out of range (REC_ParamError)
    ROBOT_NOT_EXIST = 39502  # rbtID other than 0 (REC_RobotNotExist)
    ESTOP_ACTIVE = 39510  # GrpReset while the e-stop button is still pressed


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
_CURRENT = {"WayPoint": {24}, "ReadActPos": {1}, "ReadRobotState": {1}, "ReadCurFSM": {1}}
_LEGACY = {
    "MoveL": {7},
    "MoveJ": {7},
    "MoveRelL": {4},
    "ReadMoveState": {1},
    "ReadPcsActualPos": {1},
    "ReadAcsActualPos": {1},
}
_TEXT_FIELDS = {"WayPoint": {13, 14, 23}}  # tcpName, ucsName, cmdID


@dataclass(frozen=True, kw_only=True)
class ElfinSimConfig:
    """Simulator settings.

    :param host, port: where to listen; port 0 picks a free one (see ``ElfinSimulator.address``).
    :param dialect: answer only this command generation; None answers both.
    :param home_pose: flange pose at start (mm, deg); the default is the phantom's home.
    :param powered: start in StandBy instead of Blackout48V (skips the power-up sequence).
    :param electrify_s, start_master_s, enable_s, reset_s: durations of the power and reset steps
        (the real Electrify takes ~44 s).
    :param tick_hz: rate of trajectory updates and ``flange_sink`` calls.
    :param legacy_full_speed_mm_s, legacy_acc_mm_s2, legacy_joint_speed_deg_s: speeds of legacy
        moves at override 1 (they carry no speed of their own).
    """

    host: str = "127.0.0.1"
    port: int = 0
    dialect: DialectName | None = None
    home_pose: Pose = (0.0, 0.0, 185.0, 0.0, 0.0, 0.0)
    home_joints: tuple[float, ...] = (0.0, -30.0, 90.0, 0.0, 90.0, 0.0)
    powered: bool = False
    electrify_s: float = 0.05
    start_master_s: float = 0.02
    enable_s: float = 0.05
    reset_s: float = 0.02
    tick_hz: float = 250.0
    legacy_full_speed_mm_s: float = 100.0
    legacy_acc_mm_s2: float = 500.0
    legacy_joint_speed_deg_s: float = 30.0

    def __post_init__(self) -> None:
        if self.dialect is not None:
            object.__setattr__(self, "dialect", DialectName(self.dialect))
        if len(self.home_pose) != 6 or len(self.home_joints) != 6:
            raise ValueError(
                f"home_pose and home_joints need 6 values, got {self.home_pose}, {self.home_joints}"
            )
        if not 0 <= self.port < 65536:
            raise ValueError(f"port must be in 0..65535, got {self.port}")
        for name in ("electrify_s", "start_master_s", "enable_s", "reset_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.tick_hz <= 0:
            raise ValueError(f"tick_hz must be > 0, got {self.tick_hz}")


class _Fail(Exception):
    def __init__(self, code: FailCode):
        self.code = code


class ElfinSimulator:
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
        self.config = cfg = config or ElfinSimConfig()
        self.flange_sink, self.flange_source = flange_sink, flange_source
        self._commands = dict(_COMMON)
        if cfg.dialect in (None, DialectName.CURRENT):
            self._commands.update(_CURRENT)
        if cfg.dialect in (None, DialectName.LEGACY):
            self._commands.update(_LEGACY)
        self._lock = threading.Lock()
        self._home = np.array(cfg.home_pose, dtype=float)
        self._home_joints = np.array(cfg.home_joints, dtype=float)
        self._pose = self._home.copy()
        self._move: TrapezoidalMove | None = None
        self._move_joint = False
        self._timers: list[tuple[float, int]] = []  # (due monotonic s, FSM to enter)
        self.electrified = self.master = cfg.powered
        self.fsm = FSM_STANDBY if cfg.powered else FSM_BLACKOUT
        self.estop_signal = False
        self.error_code = 0
        self.override = 1.0
        self._stall: tuple[str | None, float | None] | None = None
        self._reorder: str | None = None
        self._replace: tuple[str | None, bytes] | None = None
        #: raw chunks and decoded requests received on every connection, in order
        self.received: list[bytes] = []
        self.requests: list[Request] = []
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
            self._thread.join()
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

    # ------------------------------------------------------------------ faults and views
    def inject_estop(self) -> None:
        """Press the e-stop: motion freezes, FSM 5, further commands refused until release and reset."""
        with self._lock:
            self._freeze()
            self.estop_signal = True
            self.fsm = FSM_ESTOP

    def release_estop(self) -> None:
        """Release the e-stop button; the FSM stays at 5 until GrpReset."""
        with self._lock:
            self.estop_signal = False

    def inject_error(self, code: int = 1001) -> None:
        """Raise a controller error (FSM 22, error flag, ``code``); motion freezes."""
        with self._lock:
            self._freeze()
            self.fsm, self.error_code = FSM_ERROR, int(code)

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

    @property
    def pose(self) -> Pose:
        """The commanded flange pose now (mm, deg)."""
        with self._lock:
            self._advance(time.monotonic())
            return tuple(float(v) for v in self._pose)  # type: ignore[return-value]

    @property
    def moving(self) -> bool:
        with self._lock:
            self._advance(time.monotonic())
            return self._move is not None

    def fk(self, joints: np.ndarray) -> np.ndarray:
        """Toy forward kinematics: pose = home + gain · (joints − home joints)."""
        return self._home + _TOY_GAIN * (np.asarray(joints, dtype=float) - self._home_joints)

    def ik(self, pose: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`fk`."""
        return self._home_joints + (np.asarray(pose, dtype=float) - self._home) / _TOY_GAIN

    # ------------------------------------------------------------------ motion model (under _lock)
    def _advance(self, now: float) -> None:
        for due, fsm in list(self._timers):
            if now >= due:
                self._timers.remove((due, fsm))
                self.fsm = fsm
        if self._move is None:
            return
        value = np.array(self._move.pose_at(now))
        self._pose = self.fk(value) if self._move_joint else value
        if self._move.done(now):
            self._move = None
            if self.fsm == FSM_MOVING:
                self.fsm = FSM_STANDBY

    def _freeze(self) -> None:
        self._advance(time.monotonic())
        self._move = None
        self._timers.clear()

    def _start_move(self, target: np.ndarray, *, speed: float, acc: float, joint: bool) -> None:
        if self.fsm != FSM_STANDBY:
            raise _Fail(FailCode.NOT_READY)
        start = self.ik(self._pose) if joint else self._pose
        self._move = TrapezoidalMove(
            start=tuple(map(float, start)),
            end=tuple(map(float, target)),
            speed=speed,
            acc=acc,
            t0_s=time.monotonic(),
        )
        self._move_joint = joint
        self.fsm = FSM_MOVING

    def _reported(self) -> tuple[np.ndarray, np.ndarray]:
        pose = np.array(self.flange_source(), dtype=float) if self.flange_source else self._pose
        return pose, self.ik(pose)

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

    async def _handle(self, request: Request) -> Reply:
        name, args = request.name, request.args
        counts = self._commands.get(name)
        if counts is None:
            return Reply.errorcmd()
        try:
            if len(args) not in counts:
                raise _Fail(FailCode.FORMAT)
            text = _TEXT_FIELDS.get(name, set())
            try:
                nums = [0.0 if i in text else float(a) for i, a in enumerate(args)]
            except ValueError:
                raise _Fail(FailCode.PARAM) from None
            if args and name not in ("Electrify", "BlackOut") and nums[0] != 0:
                raise _Fail(FailCode.ROBOT_NOT_EXIST)
            if name in ("Electrify", "StartMaster"):
                await self._power_step(name)
                return Reply.ok(name)
            with self._lock:
                self._advance(time.monotonic())
                return Reply.ok(name, *self._execute(name, nums))
        except _Fail as fail:
            return Reply.fail(name, fail.code)

    async def _power_step(self, name: str) -> None:
        cfg = self.config
        with self._lock:
            if self.estop_signal or self.fsm in (FSM_ESTOP, FSM_ERROR):
                raise _Fail(FailCode.NOT_READY)
            if name == "Electrify":
                if self.electrified:
                    return
                self.fsm, duration, after = FSM_ELECTRIFYING, cfg.electrify_s, FSM_NO_MASTER
            else:
                if not self.electrified:
                    raise _Fail(FailCode.NOT_READY)
                if self.master:
                    return
                self.fsm, duration, after = FSM_CONNECTING, cfg.start_master_s, FSM_DISABLE
        await asyncio.sleep(duration)  # the controller answers once the step is done
        with self._lock:
            if name == "Electrify":
                self.electrified = True
            else:
                self.master = True
            self.fsm = after

    def _execute(self, name: str, v: list[float]) -> tuple[object, ...]:
        cfg = self.config
        now = time.monotonic()
        if name == "ReadActPos":
            pose, joints = self._reported()
            return (*joints, *pose, *pose, *pose)
        if name == "ReadPcsActualPos":
            return tuple(self._reported()[0])
        if name == "ReadAcsActualPos":
            return tuple(self._reported()[1])
        if name == "ReadCurFSM":
            return (self.fsm,)
        if name == "ReadRobotState":
            moving, enabled = self._move is not None, self.fsm in (FSM_STANDBY, FSM_MOVING)
            return (
                moving,
                enabled,
                self.fsm == FSM_ERROR,
                self.error_code,
                0,
                enabled,
                0,
                self.fsm == FSM_ESTOP or self.estop_signal,
                0,
                self.electrified,
                1,
                not moving,
                not moving,
            )
        if name == "ReadMoveState":
            # an error stays an error until the reset is done, so a legacy client can wait on it
            code = {FSM_STANDBY: MOVE_FREE, FSM_MOVING: MOVE_MOVING, FSM_ERROR: MOVE_ERROR, FSM_ESTOP: MOVE_ERROR,
                    FSM_RESETTING: MOVE_ERROR}  # fmt: skip
            return (code.get(self.fsm, MOVE_WAITING),)
        if name == "ReadOverride":
            return (self.override,)
        if name == "SetOverride":
            if not 0.01 <= v[1] <= 1.0:
                raise _Fail(FailCode.PARAM)
            self.override = v[1]
        elif name == "GrpPowerOn":
            if not self.master or self.fsm not in (FSM_DISABLE, FSM_STANDBY, FSM_ENABLING):
                raise _Fail(FailCode.NOT_READY)
            if self.fsm == FSM_DISABLE:
                self.fsm = FSM_ENABLING
                self._timers.append((now + cfg.enable_s, FSM_STANDBY))
        elif name == "GrpPowerOff":
            if self.fsm in (FSM_STANDBY, FSM_MOVING, FSM_ENABLING):
                self._freeze()
                self.fsm = FSM_DISABLE
        elif name == "GrpReset":
            if self.estop_signal:
                raise _Fail(FailCode.ESTOP_ACTIVE)
            if self.fsm in (FSM_ERROR, FSM_ESTOP):
                self.fsm, self.error_code = FSM_RESETTING, 0
                self._timers.append((now + cfg.reset_s, FSM_DISABLE))
        elif name == "GrpStop":
            if self._move is not None:
                self._freeze()
                self.fsm = FSM_STANDBY
        elif name == "BlackOut":
            self._freeze()
            self.electrified = self.master = False
            self.fsm = FSM_BLACKOUT
        elif name == "CloseMaster":
            self._freeze()
            self.master = False
            self.fsm = FSM_NO_MASTER if self.electrified else FSM_BLACKOUT
        else:
            self._motion(name, v)
        return ()

    def _motion(self, name: str, v: list[float]) -> None:
        cfg, ov = self.config, self.override
        if name == "WayPoint":
            pose, joints, vel, acc, linear, is_joint = v[1:7], v[7:13], v[15], v[16], v[18], v[19]
            if vel <= 0 or acc <= 0 or linear not in (0, 1) or is_joint not in (0, 1):
                raise _Fail(FailCode.PARAM)
            if linear:
                self._start_move(np.array(pose), speed=vel * ov, acc=acc, joint=False)
            else:
                target = np.array(joints) if is_joint else self.ik(np.array(pose))
                self._start_move(target, speed=vel * ov, acc=acc, joint=True)
        elif name == "MoveL":
            self._start_move(
                np.array(v[1:7]), speed=cfg.legacy_full_speed_mm_s * ov, acc=cfg.legacy_acc_mm_s2, joint=False
            )
        elif name == "MoveJ":
            self._start_move(
                np.array(v[1:7]),
                speed=cfg.legacy_joint_speed_deg_s * ov,
                acc=cfg.legacy_acc_mm_s2,
                joint=True,
            )
        elif name == "MoveRelL":
            axis, direction, dist = int(v[1]), v[2], v[3]
            if not 0 <= axis < 6 or direction not in (0, 1) or dist < 0:
                raise _Fail(FailCode.PARAM)
            target = self._pose.copy()
            target[axis] += dist if direction else -dist
            self._start_move(
                target, speed=cfg.legacy_full_speed_mm_s * ov, acc=cfg.legacy_acc_mm_s2, joint=False
            )
