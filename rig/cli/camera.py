"""``rig camera``: list attached cameras and record one camera to MCAP.

Try it without hardware::

    rig camera list
    rig camera record --backend sim --seconds 3 --out cam.mcap                  # rendered phantom
    rig camera record --backend sim --replay cam.mcap --seconds 3 --out again.mcap --storage jpeg
    rig camera record --backend v4l2 --device clip.avi --seconds 3 --out clip.mcap  # a video file

On the bench: ``--backend realsense`` (L515, pyrealsense2 2.54.2; ``--bag-out`` also keeps a .bag,
``--bag-in`` replays one), ``--backend v4l2 --device /dev/video0 --fourcc MJPG``, ``--backend oak``.
Frames go to ``/camera/color`` (raw Image) or ``/camera/color/compressed`` (PNG/JPEG); compression
runs on encoder threads, never on the acquisition thread. Errors print one line and exit with code 2.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from drivers.base import Camera, DeviceEvent, ImageSample, Sample
from rig.errors import UserError
from rig.outputs import out_file
from rig.record.image_codec import IMAGE_FORMATS, ImageEncoderPool, ImageStorage

__all__ = ["RecordResult", "add_parser", "make_camera", "record_camera"]

BACKENDS = ("realsense", "v4l2", "oak", "sim")


def add_parser(subparsers: Any) -> None:
    """Add the ``camera`` subcommand group (list, record)."""
    from rig.cli.live import add_live_arguments

    group = subparsers.add_parser(
        "camera", help="list attached cameras; record one camera to MCAP",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    sub = group.add_subparsers(dest="camera_command", metavar="ACTION")
    sub.required = True

    p = sub.add_parser(
        "list", help="cameras attached per backend, with their modes",
        description="Ask pyrealsense2, the V4L2 nodes (/dev/video*) and depthai what is attached and which "
        "modes (size, rate, format) each camera offers. A backend that fails reports its error.",
    )  # fmt: skip
    p.add_argument("--backend", action="append", choices=("realsense", "v4l2", "oak"),
                   help="only this backend (repeatable; default: all)")  # fmt: skip
    p.add_argument("--no-probe", action="store_true", help="do not open OAK devices to read their modes")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser(
        "record", help="record one camera for S seconds to an MCAP file",
        description="Stream one camera and record its frames (with hardware timestamps and frame counters, "
        "drops as /session/events) to MCAP. Prints frames received, written and dropped, and MB/s.",
    )  # fmt: skip
    p.add_argument("--backend", choices=BACKENDS, required=True, help="camera driver")
    p.add_argument(
        "--device", help="realsense: serial; v4l2: /dev/videoN, index or video file; oak: device id"
    )
    p.add_argument("--width", type=int, help="frame width, px (default: the backend's)")
    p.add_argument("--height", type=int, help="frame height, px (default: the backend's)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate (default: %(default)s)")
    p.add_argument("--fourcc", help="v4l2 pixel format, e.g. MJPG or YUYV")
    p.add_argument(
        "--depth", action="store_true",
        help="realsense, oak, sim: also record depth aligned to colour (/camera/depth, 16UC1 mm, and /camera/depth/info)"
    )
    p.add_argument("--bag-in", help="realsense: replay this .bag instead of a camera")
    p.add_argument("--bag-out", help="realsense: also write the streams to this .bag")
    p.add_argument("--replay", help="sim: replay the /camera/color frames of this session file")
    p.add_argument("--seconds", type=float, required=True, help="how long to record, s")
    p.add_argument("--out", required=True, type=out_file, help="output .mcap path")
    p.add_argument("--storage", choices=IMAGE_FORMATS, default="raw",
                   help="raw Image (lossless, default), PNG (lossless, slow) or JPEG (lossy)")  # fmt: skip
    p.add_argument("--depth-storage", choices=("raw", "png"), default="raw",
                   help="with --depth: raw Image 16UC1 (default) or lossless 16-bit PNG on /camera/depth/compressed")
    p.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality 1-100 (default: %(default)s)")
    p.add_argument("--png-level", type=int, default=1, help="PNG zlib level 0-9 (default: %(default)s)")
    p.add_argument("--compression", choices=("none", "lz4", "zstd"), default="none",
                   help="MCAP chunk compression (default: none, so raw 1080p30 keeps up on two cores)")
    add_live_arguments(p)
    p.set_defaults(func=cmd_record)


def cmd_list(args: argparse.Namespace) -> int:
    from drivers.camera.listing import BACKENDS as LIST_BACKENDS
    from drivers.camera.listing import format_reports, list_cameras

    reports = list_cameras(tuple(args.backend or LIST_BACKENDS), probe_oak_modes=not args.no_probe)
    if args.json:
        print(json.dumps([asdict(r) for r in reports], indent=2))
    else:
        print(format_reports(reports))
    return 0


Driver = Callable[[float, threading.Event], None]


def _wait(seconds: float, ended: threading.Event) -> None:
    ended.wait(seconds)


def make_camera(args: argparse.Namespace) -> tuple[Camera, list[Any], Driver]:
    """The camera ``args`` describe, objects to close after it, and what the main thread runs meanwhile."""
    size = {} if args.width is None else {"width": args.width, "height": args.height}
    if (args.width is None) != (args.height is None):
        raise UserError("give both --width and --height, or neither")
    try:
        if args.backend == "realsense":
            from drivers.camera.realsense import RealSenseCamera, RealSenseConfig

            return RealSenseCamera(RealSenseConfig(
                **size, fps=int(args.fps), depth=args.depth, serial=args.device,
                record_path=args.bag_out, playback_path=args.bag_in)), [], _wait  # fmt: skip
        if args.backend == "v4l2":
            from drivers.camera.v4l2 import V4L2Camera, V4L2Config

            dev = args.device or "/dev/video0"
            cfg = V4L2Config(device=dev, **size, fps=args.fps, fourcc=args.fourcc, realtime=True)
            return V4L2Camera(cfg), [], _wait
        if args.backend == "oak":
            from drivers.camera.oak import OakCamera, OakConfig

            return OakCamera(OakConfig(**size, fps=args.fps, device_id=args.device, depth=args.depth)), [], _wait
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if args.replay:
        from sim.camera_replay import McapCameraReplay

        return McapCameraReplay(args.replay, realtime=True, stamp="now"), [], _wait
    from sim.phantom import PhantomConfig
    from sim.twins import SimCamera
    from sim.world import SimWorld

    world = SimWorld(PhantomConfig(**size), t0_ns=time.monotonic_ns())

    def drive(seconds: float, ended: threading.Event) -> None:
        # step on this thread: the renderer's GL context belongs to the thread that made it
        world.t0_ns = time.monotonic_ns() - round(world.time_s * 1e9)
        end = time.monotonic_ns() + round(seconds * 1e9)
        while (now := time.monotonic_ns()) < end:
            world.run_until_ns(now)
            time.sleep(world.dt_ns / 1e9)

    return SimCamera(world, fps=args.fps, depth=args.depth), [world], drive


@dataclass(frozen=True, kw_only=True)
class RecordResult:
    """What one camera recording did."""

    frames_received: int
    frames_written: int
    dropped_encoder: int
    dropped_recorder: int
    dropped_camera: int  # frames the camera itself lost (frame counter / sequence gaps)
    bytes_written: int
    record_s: float
    close_s: float

    @property
    def frames_dropped(self) -> int:
        """Frames received but not in the file (encoder pool full, recorder queue full)."""
        return self.frames_received - self.frames_written

    @property
    def mb_per_s(self) -> float:
        """File bytes per second over the recording plus the time to drain and close, MB/s."""
        return self.bytes_written / 1e6 / max(1e-9, self.record_s + self.close_s)


def record_camera(
    camera: Camera,
    out: str | Path,
    storage: ImageStorage,
    seconds: float,
    *,
    metadata: dict[str, dict[str, str]] | None = None,
    max_pending: int = 30,
    queue_size: int = 4096,
    workers: int | None = None,
    drive: Driver = _wait,
    compression: str = "none",
    live: Any = None,
) -> RecordResult:
    """Record ``camera`` for ``seconds`` (or until its file ends) through the session recorder.

    Chunk compression defaults to ``none``: raw frames of a real scene do not compress fast enough
    for 1080p30 on two cores, and PNG/JPEG frames are already compressed (bench_camera_storage.py).

    ``drive(seconds, ended)`` runs on the calling thread while the camera streams (a sim world steps
    there); by default it just waits. ``live`` (a :class:`rig.live.LiveServer`) shows it as it records.
    """
    from rig.record.recorder import Recorder

    out = Path(out)
    if not out.parent.exists():
        raise UserError(f"{out.parent}: output directory does not exist")
    got = {"frames": 0}
    ended = threading.Event()

    def count(sample: Sample) -> None:
        if isinstance(sample, ImageSample):
            got["frames"] += 1
        elif isinstance(sample, DeviceEvent) and sample.kind in ("end_of_file", "disconnected"):
            ended.set()

    meta = {"camera": {"driver": type(camera).__name__, "storage": storage.format,
                       "jpeg_quality": str(storage.jpeg_quality)}, **(metadata or {})}  # fmt: skip
    pool = ImageEncoderPool(storage, max_pending=max_pending, workers=workers)
    rec = Recorder(out, metadata=meta, image_encoder=pool, queue_size=queue_size, compression=compression,
                   live=live)
    try:
        with rec:
            pool.attach(camera)  # first: submit each frame for encoding as it arrives
            rec.attach(camera)
            camera.subscribe(count)
            with camera:
                camera.start()
                t0 = time.monotonic()
                drive(seconds, ended)
                camera.stop()
                record_s = time.monotonic() - t0
            t1 = time.monotonic()
        close_s = time.monotonic() - t1
    finally:
        pool.close()
    topic = f"/{camera.name}/{storage.topic_suffix}"
    return RecordResult(frames_received=got["frames"], frames_written=rec.counts[topic],
                        dropped_encoder=pool.dropped, dropped_recorder=rec.dropped[topic] - pool.dropped,
                        dropped_camera=int(getattr(camera, "frames_dropped", 0)), bytes_written=out.stat().st_size,
                        record_s=record_s, close_s=close_s)  # fmt: skip


def cmd_record(args: argparse.Namespace) -> int:
    from rig.cli.live import start_live

    try:
        storage = ImageStorage(format=args.storage, jpeg_quality=args.jpeg_quality, png_level=args.png_level,
                               depth_format=args.depth_storage)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if args.seconds <= 0:
        raise UserError(f"--seconds must be > 0, got {args.seconds}")
    live = start_live(args)  # first: a port in use stops here, before the camera opens
    try:
        camera, owned, drive = make_camera(args)
        try:
            res = record_camera(camera, args.out, storage, args.seconds, drive=drive,
                                compression=args.compression, live=live)  # fmt: skip
        finally:
            for obj in owned:
                obj.close()
    finally:
        if live is not None:
            live.close()
    print(
        f"{args.out}: {res.frames_written}/{res.frames_received} frames written ({storage.format}), "
        f"{res.frames_dropped} dropped (encoder {res.dropped_encoder}, recorder {res.dropped_recorder}), "
        f"lost by the camera {res.dropped_camera}; {res.bytes_written / 1e6:.1f} MB at {res.mb_per_s:.1f} MB/s"
    )
    return 0
