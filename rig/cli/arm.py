"""``rig arm``: read the Elfin's state, power it up, make one checked move, or run its simulator.

Example (simulator in one shell, commands in another)::

    rig arm sim                                   # elfin simulator listening on 127.0.0.1:PORT
    rig arm state --host 127.0.0.1 --port PORT
    rig arm power-up --host 127.0.0.1 --port PORT
    rig arm move --host 127.0.0.1 --port PORT --to 0,0,200,0,0,0 --speed 20
"""

from __future__ import annotations

import argparse
import threading

from drivers.base import ArmStateSample
from drivers.elfin.dialects import DialectName
from drivers.elfin.driver import ElfinArm, ElfinConfig
from drivers.limits import MotionLimits
from rig.errors import UserError

#: ReadCurFSM codes worth a name on screen (protocols.md §2.3)
FSM_NAMES = {
    0: "UnInitialize",
    2: "ElectricBoxDisconnect",
    4: "EmergencyStopHandling",
    5: "EmergencyStop",
    7: "Blackout48V",
    8: "Electrifying48V",
    10: "SafetyGuardError",
    14: "ControllerDisconnect",
    15: "ControllerConnecting",
    17: "EtherCATError",
    19: "Reseting",
    20: "RobotOutofSafeSpace",
    21: "RobotCollisionStop",
    22: "Error",
    23: "Enabling",
    24: "Disable",
    25: "Moving",
    27: "RobotStopping",
    31: "FreeDriver",
    32: "RobotHolding",
    33: "StandBy",
    -1: "n/a in the legacy dialect",
}
DIALECTS = [d.value for d in DialectName]


def _floats(count: int, what: str):
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            values = ()
        if len(values) != count:
            raise argparse.ArgumentTypeError(f"{what} needs {count} comma-separated numbers, got {text!r}")
        return values

    return parse


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``arm`` command group."""
    arm = subparsers.add_parser(
        "arm",
        help="Han's Elfin arm: state, power-up, checked moves, simulator",
        description="Talk to a Han's Elfin controller on its TCP command port "
        "(10003), or run the controller simulator.",
    )
    sub = arm.add_subparsers(dest="arm_command", required=True)

    def link(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
        p.add_argument("--host", required=True, help="controller address")
        p.add_argument("--port", type=int, default=10003, help="command port (default 10003)")
        p.add_argument(
            "--dialect",
            choices=DIALECTS,
            default="current",
            help="command generation: current (WayPoint/ReadActPos) or legacy (MoveL/ReadMoveState)",
        )
        p.add_argument("--timeout-s", type=float, default=2.0, help="connect and reply timeout (default 2 s)")
        return p

    link(sub.add_parser("state", help="print FSM, pose, joints and flags once")).set_defaults(func=cmd_state)
    link(
        sub.add_parser("power-up", help="Electrify, StartMaster, GrpPowerOn; wait for StandBy (FSM 33)")
    ).set_defaults(func=cmd_power_up)
    link(
        sub.add_parser("reset", help="GrpReset after an error or a released e-stop, then re-enable")
    ).set_defaults(func=cmd_reset)
    link(sub.add_parser("stop", help="GrpStop: stop any motion now")).set_defaults(func=cmd_stop)

    move = link(
        sub.add_parser(
            "move",
            help="one checked move of the TCP, waiting until it is done",
            description="Checks the target against the workspace box and the speed and "
            "acceleration limits before anything is sent.",
        )
    )
    move.add_argument(
        "--to",
        required=True,
        type=_floats(6, "--to"),
        metavar="X,Y,Z,RX,RY,RZ",
        help="target pose in the base frame, mm and degrees (write --to=-5,... when it starts with -)",
    )
    move.add_argument("--speed", type=float, default=10.0, help="mm/s (deg/s with --joint); default 10")
    move.add_argument("--acc", type=float, default=100.0, help="mm/s² (deg/s² with --joint); default 100")
    move.add_argument("--joint", action="store_true", help="joint-interpolated instead of a straight line")
    move.add_argument(
        "--box",
        type=_floats(6, "--box"),
        metavar="XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX",
        help="workspace box in mm, as --box=... (default: the bench's MotionLimits)",
    )
    move.add_argument(
        "--max-speed", type=float, help="largest accepted speed in mm/s (default from MotionLimits)"
    )
    move.add_argument(
        "--wait-s", type=float, default=60.0, help="how long to wait for the move (default 60 s)"
    )
    move.set_defaults(func=cmd_move)

    sim = sub.add_parser(
        "sim",
        help="run the controller simulator until Ctrl-C",
        description="Serve the Elfin protocol on 127.0.0.1; prints the address to connect to.",
    )
    sim.add_argument("--port", type=int, default=0, help="port to listen on (default: a free one)")
    sim.add_argument("--dialect", choices=DIALECTS, help="answer only this command generation (default both)")
    sim.add_argument("--powered", action="store_true", help="start in StandBy instead of Blackout48V")
    sim.add_argument("--for-s", type=float, help="exit after this many seconds (default: run until Ctrl-C)")
    sim.set_defaults(func=cmd_sim)


def _arm(args: argparse.Namespace, limits: MotionLimits | None = None) -> ElfinArm:
    try:
        config = ElfinConfig(
            host=args.host,
            port=args.port,
            dialect=args.dialect,
            connect_timeout_s=args.timeout_s,
            reply_timeout_s=args.timeout_s,
            limits=limits or MotionLimits(),
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    arm = ElfinArm(config)
    arm.connect()
    return arm


def _print_state(s: ArmStateSample) -> None:
    x, y, z, rx, ry, rz = s.pose
    print(f"fsm:    {s.fsm} ({FSM_NAMES.get(s.fsm, 'see protocols.md §2.3')})")
    print(f"pose:   x={x:.3f} y={y:.3f} z={z:.3f} mm  rx={rx:.3f} ry={ry:.3f} rz={rz:.3f} deg")
    print("joints: " + " ".join(f"{j:.3f}" for j in s.joints_deg) + " deg")
    print(
        f"flags:  moving={int(s.moving)} error={int(s.error)} estop={int(s.estop)} error_code={s.error_code}"
    )


def cmd_state(args: argparse.Namespace) -> int:
    arm = _arm(args)
    try:
        _print_state(arm.read_state())
    finally:
        arm.close()
    return 0


def cmd_power_up(args: argparse.Namespace) -> int:
    arm = _arm(args)
    try:
        arm.power_up()
        _print_state(arm.read_state())
    finally:
        arm.close()
    return 0


def cmd_reset(args: argparse.Namespace) -> int:
    arm = _arm(args)
    try:
        arm.reset()
        _print_state(arm.read_state())
    finally:
        arm.close()
    return 0


def cmd_stop(args: argparse.Namespace) -> int:
    arm = _arm(args)
    try:
        arm.stop_motion()
    finally:
        arm.close()
    return 0


def cmd_move(args: argparse.Namespace) -> int:
    base = MotionLimits()
    try:
        limits = MotionLimits(
            workspace_min_mm=args.box[:3] if args.box else base.workspace_min_mm,
            workspace_max_mm=args.box[3:] if args.box else base.workspace_max_mm,
            max_speed_mm_s=args.max_speed or base.max_speed_mm_s,
        )
    except ValueError as exc:
        raise UserError(f"--box/--max-speed: {exc}") from None
    arm = _arm(args, limits)
    try:
        arm.configure()  # one poll: latches a standing e-stop or error, so the move is refused
        state = arm.read_state()
        if not arm.latched and state.fsm not in (33, -1):
            raise UserError(
                f"arm is not ready (FSM {state.fsm} {FSM_NAMES.get(state.fsm, '')}); "
                "run `rig arm power-up` first"
            )
        if args.joint:
            arm.move_joint(args.to, speed_deg_s=args.speed, acc_deg_s2=args.acc)
        else:
            arm.move_linear(args.to, speed_mm_s=args.speed, acc_mm_s2=args.acc)
        _print_state(arm.wait_until_idle(timeout_s=args.wait_s))
    finally:
        arm.close()
    return 0


def cmd_sim(args: argparse.Namespace) -> int:
    from sim.devices.elfin import ElfinSimConfig, ElfinSimulator

    try:
        config = ElfinSimConfig(port=args.port, dialect=args.dialect, powered=args.powered)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    with ElfinSimulator(config) as sim:
        host, port = sim.address
        dialect = args.dialect or "current and legacy"
        print(
            f"elfin simulator listening on {host}:{port} (dialect: {dialect}; FSM {sim.fsm}); Ctrl-C stops it",
            flush=True,
        )
        try:
            threading.Event().wait(args.for_s)
        except KeyboardInterrupt:
            pass
    return 0
