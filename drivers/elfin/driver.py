"""Han's Elfin arm over its TCP command port (10003): checked motion, state polling, reconnects.

Every motion command is checked against :class:`~drivers.limits.MotionLimits` (workspace box,
speed, acceleration) and the e-stop/error latch *before* any byte of it leaves the host. One
request is outstanding at a time; each reply must name the command it answers. A timeout, a
malformed or mismatched reply, or a dropped link closes the socket (so no stale reply can be
taken for a later answer) and the next request reconnects, emitting ``link_lost`` and ``gap``
events that bracket the hole in the state stream.

Time: the controller has no clock on this port, so ``ArmStateSample.t_device_ns`` is the host
``CLOCK_MONOTONIC`` midpoint between sending the pose request and receiving its reply (an estimate
of when the pose was read); ``t_host_ns`` is when the poll's last reply arrived.

Example (against the simulator)::

    with ElfinSimulator() as sim, ElfinArm(ElfinConfig(host=sim.host, port=sim.port)) as arm:
        arm.power_up()
        arm.move_linear((0, 0, 200, 0, 0, 0), speed_mm_s=20)
        arm.wait_until_idle(timeout_s=10)
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any, NamedTuple

from drivers.base import (
    Arm,
    ArmStateSample,
    CommandRecord,
    DeviceConnectionError,
    DeviceEvent,
    DeviceStateError,
    DeviceStatus,
    SafetyError,
)
from drivers.elfin.codec import (
    AXES,
    ElfinProtocolError,
    ElfinTimeoutError,
    ReplyFramer,
    Request,
    expect_reply,
)
from drivers.elfin.config import ElfinConfig, ElfinMotionBlockedError
from drivers.elfin.dialects import make_dialect
from drivers.elfin.polling import PolledSample, StatePolling
from drivers.elfin.servo import ServoStreaming
from drivers.threads import join_started
from drivers.transport import TcpTransport

FSM_RESETTING = 19






class _Exchange(NamedTuple):
    reply: Any
    t_send_ns: int
    t_recv_ns: int
    epoch: int




class ElfinArm(ServoStreaming, StatePolling, Arm):
    """A Han's Elfin arm: ``connect → configure → start`` (polling) → moves → ``stop → close``.

    :param config: connection, polling and safety settings.
    :param name: the device's role on the bench (topic prefix).
    """

    def __init__(self, config: ElfinConfig, *, name: str = "arm"):
        super().__init__(name)
        self.config = config
        self.dialect = make_dialect(
            config.dialect, robot_id=config.robot_id, legacy_full_speed_mm_s=config.legacy_full_speed_mm_s
        )
        self._transport = TcpTransport(config.host, config.port, connect_timeout_s=config.connect_timeout_s)
        self._framer = ReplyFramer()
        self._io = threading.Lock()  # one outstanding request
        self._cv = threading.Condition()  # guards the fields below
        self._latest: PolledSample | None = None
        self._latch: str | None = None
        self._latch_from_epoch = 0
        self._seq = self._cmd_seq = self._event_seq = 0
        self._epoch = 0  # bumped when a state-changing command is acknowledged
        self._link_up = False
        self._lost_ns = 0
        self._lost_reason = ""
        self._poller: threading.Thread | None = None
        self._stop_poll = threading.Event()
        self._last_poll_error = ""
        self.poll_errors = 0

    def __repr__(self) -> str:
        return f"ElfinArm({self.name!r}, {self._transport.name})"

    __str__ = __repr__

    # ------------------------------------------------------------------ lifecycle
    def connect(self) -> None:
        try:
            self._transport.open()
        except DeviceConnectionError as exc:
            raise DeviceConnectionError(
                f"{self}: {_tail(exc)}; is the controller on and the host/port right?"
            ) from None
        self._framer.clear()
        self._link_up = True
        self.status = DeviceStatus.CONNECTED

    def configure(self) -> None:
        """Read the state once: checks that the controller speaks the configured dialect."""
        self._require(DeviceStatus.CONNECTED, DeviceStatus.CONFIGURED)
        self._poll_once()
        self.status = DeviceStatus.CONFIGURED

    def start(self) -> None:
        """Start polling state at ``poll_rate_hz`` into subscribers."""
        super().start()
        self._stop_poll.clear()
        self._poller = threading.Thread(target=self._poll_loop, name=f"{self.name}-poll", daemon=True)
        self._poller.start()

    def stop(self) -> None:
        """Stop polling (not the arm: see :meth:`stop_motion`)."""
        self._stop_poll.set()
        if self._poller is not None:
            join_started(self._poller)
            self._poller = None
        super().stop()

    def close(self) -> None:
        self.stop()
        with self._io:
            self._transport.close()
            self._link_up = False
        self.status = DeviceStatus.CLOSED

    @property
    def link_up(self) -> bool:
        """Whether the socket is believed to be connected."""
        return self._link_up

    @property
    def latched(self) -> str | None:
        """Why motion is blocked (an e-stop or error was seen), or None."""
        return self._latch

    # ------------------------------------------------------------------ power and control
    def power_up(self) -> ArmStateSample:
        """Electrify → StartMaster → GrpPowerOn, then wait for StandBy (FSM 33); returns that state."""
        timeout = self.config.power_timeout_s
        self._command(self.dialect.electrify(), timeout_s=timeout)
        self._command(self.dialect.start_master(), timeout_s=timeout)
        self._command(self.dialect.power_on(), timeout_s=timeout)
        return self._wait_state(lambda s: s.ready, timeout, "StandBy (FSM 33)", fail_on_latch=True)

    def reset(self) -> None:
        """GrpReset, re-enable if needed, wait for StandBy, then lift the e-stop/error latch."""
        timeout = self.config.power_timeout_s
        self._command(self.dialect.reset(), timeout_s=timeout)
        state = self._wait_state(
            lambda s: not (s.error or s.estop) and s.fsm != FSM_RESETTING,
            timeout,
            "the error to clear",
            fail_on_latch=False,
        )
        if not self._latest_state_ready():
            self._command(self.dialect.power_on(), timeout_s=timeout)
            state = self._wait_state(lambda s: s.ready, timeout, "StandBy (FSM 33)", fail_on_latch=False)
        with self._cv:
            self._latch = None
            self._latch_from_epoch = self._epoch
        self._event("reset", f"latch cleared at FSM {state.fsm}")

    def stop_motion(self) -> None:
        """GrpStop: stop any motion now (servo mode too). Never refused by the driver, never checked."""
        self._servo_period_s = self._servo_last = None
        self._command(self.dialect.stop())

    def set_override(self, ratio: float) -> None:
        """SetOverride: scale every programmed speed by ``ratio`` in [0.01, 1]."""
        try:
            request = self.dialect.set_override(float(ratio))
        except ValueError as exc:
            raise SafetyError(f"{self}: SetOverride refused, nothing sent: {exc}") from None
        self._command(request)

    # ------------------------------------------------------------------ motion
    def move_linear(self, pose: tuple[float, ...], *, speed_mm_s: float, acc_mm_s2: float = 500.0) -> None:
        """Straight-line TCP move to ``pose`` (x, y, z mm; rx, ry, rz deg, base frame); returns once accepted."""
        target = self._checked_target("linear move", pose, speed_mm_s, acc_mm_s2)
        self._leave_servo()
        ref = self._reference_joints()
        self._send_motion(
            "linear move",
            lambda: self.dialect.move_linear(
                target, ref_joints=ref, speed_mm_s=speed_mm_s, acc_mm_s2=acc_mm_s2
            ),
        )

    def move_joint(self, pose: tuple[float, ...], *, speed_deg_s: float, acc_deg_s2: float = 100.0) -> None:
        """Joint-interpolated move to a Cartesian ``pose``; only the end pose is box-checked."""
        self._check_unblocked("joint move")
        target = _pose6(pose, "joint move", self)
        self._check(lambda: self.config.limits.check_pose(target), "joint move")
        self._leave_servo()
        cfg = self.config
        if not 0 < speed_deg_s <= cfg.max_joint_speed_deg_s:
            raise SafetyError(
                f"{self}: joint move refused, nothing sent: speed {speed_deg_s} deg/s is outside "
                f"(0, {cfg.max_joint_speed_deg_s}] deg/s"
            )
        if not 0 < acc_deg_s2 <= cfg.max_joint_acc_deg_s2:
            raise SafetyError(
                f"{self}: joint move refused, nothing sent: acceleration {acc_deg_s2} deg/s² is "
                f"outside (0, {cfg.max_joint_acc_deg_s2}] deg/s²"
            )
        ref = self._reference_joints()
        requests = self.dialect.move_joint(
            target, ref_joints=ref, speed_deg_s=speed_deg_s, acc_deg_s2=acc_deg_s2
        )
        if requests is None:
            raise SafetyError(
                f"{self}: joint move refused, nothing sent: the {self.dialect.name.value} dialect's "
                "MoveJ takes joint angles, which cannot be checked against the workspace box; "
                "use move_linear"
            )
        self._send_motion("joint move", lambda: requests)

    def move_relative(
        self, axis: int | str, distance: float, *, speed_mm_s: float, acc_mm_s2: float = 500.0
    ) -> None:
        """Move ``distance`` (mm, or deg for rx/ry/rz) along one base axis (0..5 or "x".."rz") from here."""
        index = AXES.index(axis) if isinstance(axis, str) and axis in AXES else axis
        if not isinstance(index, int) or not 0 <= index < 6:
            raise SafetyError(
                f"{self}: relative move refused: axis must be 0..5 or one of {AXES}, got {axis!r}"
            )
        if not math.isfinite(distance):
            raise SafetyError(f"{self}: relative move refused: distance must be finite, got {distance}")
        self._check_unblocked("relative move")
        self._leave_servo()
        state = self._poll_once().state
        if state.moving:
            raise DeviceStateError(
                f"{self}: relative move refused while the arm is moving (its start is unknown)"
            )
        target = list(state.pose)
        target[index] += float(distance)
        target6 = self._checked_target("relative move", tuple(target), speed_mm_s, acc_mm_s2)

        def encode():
            return self.dialect.move_relative(
                index, distance, speed_mm_s=speed_mm_s, acc_mm_s2=acc_mm_s2
            ) or self.dialect.move_linear(
                target6, ref_joints=state.joints_deg, speed_mm_s=speed_mm_s, acc_mm_s2=acc_mm_s2
            )

        self._send_motion("relative move", encode)

    def wait_until_idle(self, timeout_s: float) -> ArmStateSample:
        """Block until a poll sent after the last accepted command shows the motion finished."""
        self._wait_state(lambda s: s.idle, timeout_s, "the motion to finish", fail_on_latch=True)
        return self._latest.sample  # type: ignore[union-attr]

    def read_state(self) -> ArmStateSample:
        """The latest polled state while started; otherwise poll now."""
        if self.status is DeviceStatus.RUNNING and self._latest is not None:
            return self._latest.sample
        return self._poll_once().sample

    # ------------------------------------------------------------------ checks
    def _checked_target(
        self, what: str, pose: tuple[float, ...], speed: float, acc: float
    ) -> tuple[float, ...]:
        self._check_unblocked(what)
        target = _pose6(pose, what, self)
        self._check(lambda: self.config.limits.check_motion(target, speed_mm_s=speed, acc_mm_s2=acc), what)
        return target

    def _check(self, fn: Callable[[], None], what: str) -> None:
        try:
            fn()
        except SafetyError as exc:
            raise SafetyError(f"{self}: {what} refused, nothing sent: {exc}") from None

    def _check_unblocked(self, what: str) -> None:
        if self._latch is not None:
            raise ElfinMotionBlockedError(str(self), what, self._latch)

    def _pose6(self, pose: tuple[float, ...], what: str) -> tuple[float, ...]:
        return _pose6(pose, what, self)

    def _reference_joints(self) -> tuple[float, ...]:
        latest = self._latest
        return latest.state.joints_deg if latest is not None else self._poll_once().state.joints_deg

    def _send_motion(self, what: str, encode: Callable[[], tuple[Request, ...]]) -> None:
        try:
            requests = encode()
        except ValueError as exc:
            raise SafetyError(f"{self}: {what} refused, nothing sent: {exc}") from None
        for request in requests:
            self._command(request, motion=True)

    # ------------------------------------------------------------------ requests
    def _command(self, request: Request, *, timeout_s: float | None = None, motion: bool = False) -> None:
        self._request(request, timeout_s=timeout_s, motion=motion)

    def _request(
        self, request: Request, *, timeout_s: float | None = None, motion: bool = False
    ) -> _Exchange:
        """Send one request and return its matched OK reply; raises the typed error otherwise."""
        if self.status is DeviceStatus.CLOSED:
            raise DeviceStateError(f"{self}: is closed, needs connect() before {request.name}")
        timeout = timeout_s or self.config.reply_timeout_s
        data = request.encode()
        record = not request.name.startswith("Read")
        with self._io:
            if motion and self._latch is not None:
                raise ElfinMotionBlockedError(str(self), request.name, self._latch)
            self._ensure_link()
            epoch = self._epoch
            t_send = time.monotonic_ns()
            try:
                self._transport.write(data)
                if record:
                    self._emit(
                        CommandRecord(
                            t_device_ns=t_send,
                            t_host_ns=t_send,
                            seq=self._next("_cmd_seq"),
                            command=request.name,
                            args=request.args,
                        )
                    )
                reply = self._read_reply(request.name, timeout)
            except DeviceConnectionError as exc:
                self._drop_link(f"{request.name}: {_tail(exc)}")
                raise DeviceConnectionError(
                    f"{self}: link dropped during {request.name} ({_tail(exc)}); will reconnect"
                ) from None
            except (ElfinTimeoutError, ElfinProtocolError) as exc:
                self._drop_link(f"resync after {_tail(exc)}")
                raise
            if record:
                self._epoch += 1
            return _Exchange(reply, t_send, time.monotonic_ns(), epoch)

    def _read_reply(self, command: str, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ElfinTimeoutError(command, timeout_s, device=str(self))
            items = self._framer.feed(self._transport.read_some(4096, left))
            if not items:
                continue
            reply = expect_reply(command, items[0], device=str(self))
            if len(items) > 1:
                raise ElfinProtocolError(
                    command, "unexpected data after the reply (stream out of step)", device=str(self)
                )
            return reply

    def _ensure_link(self) -> None:
        if self._link_up:
            return
        self._transport.close()
        try:
            self._transport.open()
        except DeviceConnectionError as exc:
            raise DeviceConnectionError(f"{self}: reconnect failed ({_tail(exc)})") from None
        self._framer.clear()
        self._link_up = True
        now = time.monotonic_ns()
        self._event(
            "gap",
            f"link down {(now - self._lost_ns) / 1e6:.1f} ms from t_host_ns={self._lost_ns} "
            f"to {now}; cause: {self._lost_reason}",
        )

    def _drop_link(self, reason: str) -> None:
        self._transport.close()
        self._link_up = False
        self._lost_ns, self._lost_reason = time.monotonic_ns(), reason
        self._event("link_lost", reason, t_ns=self._lost_ns)

    def _next(self, counter: str) -> int:
        with self._cv:
            value = getattr(self, counter)
            setattr(self, counter, value + 1)
            return value

    def _event(self, kind: str, detail: str, *, t_ns: int | None = None) -> None:
        t = time.monotonic_ns() if t_ns is None else t_ns
        self._emit(
            DeviceEvent(t_device_ns=t, t_host_ns=t, seq=self._next("_event_seq"), kind=kind, detail=detail)
        )







def _pose6(pose: tuple[float, ...], what: str, device: object) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in pose)
    except (TypeError, ValueError):
        raise SafetyError(
            f"{device}: {what} refused, nothing sent: pose must be 6 numbers, got {pose!r}"
        ) from None
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise SafetyError(
            f"{device}: {what} refused, nothing sent: pose must be 6 finite numbers "
            f"(x, y, z mm; rx, ry, rz deg), got {pose!r}"
        )
    return values


def _tail(exc: BaseException) -> str:
    """The part of a nested driver message after its device prefix."""
    text = str(exc)
    return text.split(": ", 1)[1] if ": " in text and text.startswith(("tcp://", "ElfinArm(")) else text
