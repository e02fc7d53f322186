"""Camera storage: can the recorder keep up with 1920×1080 RGB at 30 fps, per storage option?

A sim twin (:class:`sim.camera_replay.FrameReplayCamera`) emits pre-rendered 1080p phantom frames
(``--content phantom``, default; mostly black background, so it compresses well) or full-frame
seeded speckle with sensor noise (``--content speckle``, a worst case close to a real camera) in
real time at 30 fps for ``--seconds`` per option. Each option is recorded through
``rig.record.recorder.Recorder`` with the :class:`rig.record.image_codec.ImageEncoderPool` (if the recorder is not
importable the script says so and uses only the direct writer). A reference row writes raw frames
with ``mcap_ros2`` directly and no chunk compression. Printed side by side, in one run: frames
dropped, recorder MB/s, sustained frames/s, and the ratio to the raw sequential disk write speed
measured first (``write`` + ``fsync`` of the same amount of data as 10 s of raw frames).

    python bench/bench_camera_storage.py [--seconds 10] [--content phantom|speckle] [--jpeg-quality 90]
"""

from __future__ import annotations

import argparse
import os
import queue
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.base import ImageSample, Sample  # noqa: E402
from sim.camera_replay import FrameReplayCamera, ReplayFrame  # noqa: E402

W, H, FPS = 1920, 1080, 30
FRAME_BYTES = W * H * 3


def render_frames(content: str, n: int) -> list[np.ndarray]:
    """``n`` distinct 1080p RGB frames: the phantom under changing pressure, or noisy speckle."""
    if content == "phantom":
        from sim.phantom import Phantom, PhantomConfig

        phantom = Phantom(PhantomConfig(width=W, height=H))
        frames = []
        for k in range(n):
            phantom.set_pressure_pa(15000.0 * (k % 2))
            phantom.step(10)
            frames.append(phantom.render().copy())
        phantom.close()
        return frames
    import cv2

    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), (0, 0), 3.0)
    return [np.clip(base + rng.normal(0, 4, base.shape), 0, 255).astype(np.uint8) for _ in range(n)]


def twin(frames: list[np.ndarray], seconds: float) -> FrameReplayCamera:
    """A camera twin emitting ``seconds`` × 30 frames in real time, cycling through ``frames``."""
    n = round(seconds * FPS)

    def source() -> Iterator[ReplayFrame]:
        for k in range(n):
            t = round(k * 1e9 / FPS)
            yield ReplayFrame(image=frames[k % len(frames)], t_device_ns=t, t_host_ns=t, seq=k, meta={})

    return FrameReplayCamera(source, width=W, height=H, fps=FPS, realtime=True, stamp="now")


def disk_write_mb_s(directory: Path, total_bytes: int) -> float:
    """Sequential write of ``total_bytes`` in frame-sized blocks, fsync included, MB/s."""
    block = np.random.default_rng(1).integers(0, 256, FRAME_BYTES, dtype=np.uint8).tobytes()
    path = directory / "disk.bin"
    t0 = time.perf_counter()
    with open(path, "wb") as f:
        for _ in range(max(1, total_bytes // FRAME_BYTES)):
            f.write(block)
        f.flush()
        os.fsync(f.fileno())
    dt = time.perf_counter() - t0
    size = path.stat().st_size
    path.unlink()
    return size / 1e6 / dt


def record_direct(camera: FrameReplayCamera, path: Path, seconds: float) -> dict[str, float]:
    """Raw frames written by one thread with mcap_ros2, no chunk compression; the reference row."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer

    from rig.record.messages import image_msg, msgdef

    q: queue.Queue[ImageSample | None] = queue.Queue(maxsize=30)
    stats = {"received": 0, "written": 0, "dropped": 0}

    def on_sample(s: Sample) -> None:
        if isinstance(s, ImageSample):
            stats["received"] += 1
            try:
                q.put_nowait(s)
            except queue.Full:
                stats["dropped"] += 1

    def write() -> None:
        with open(path, "wb") as f:
            w = Writer(f, compression=CompressionType.NONE)
            schema = w.register_msgdef("sensor_msgs/msg/Image", msgdef("sensor_msgs/msg/Image"))
            while (s := q.get()) is not None:
                w.write_message("/camera/color", schema, image_msg(s.image, s.t_host_ns), log_time=s.t_host_ns,
                                publish_time=s.t_host_ns, sequence=s.seq)  # fmt: skip
                stats["written"] += 1
            w.finish()

    writer = threading.Thread(target=write)
    writer.start()
    camera.subscribe(on_sample)
    with camera:
        camera.start()
        t0 = time.monotonic()
        camera.wait_end_of_file(seconds + 30)
        record_s = time.monotonic() - t0
    t1 = time.monotonic()
    q.put(None)
    writer.join()
    close_s = time.monotonic() - t1
    return {**stats, "bytes": path.stat().st_size, "record_s": record_s, "close_s": close_s}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=10.0, help="recording length per option, s")
    parser.add_argument("--content", choices=("phantom", "speckle"), default="phantom")
    parser.add_argument("--jpeg-quality", type=int, default=90)
    parser.add_argument("--formats", default="raw,png,jpeg", help="comma-separated storage options")
    parser.add_argument("--dir", help="directory for the files (default: a temporary one)")
    args = parser.parse_args()

    try:
        from rig.cli.camera import record_camera
        from rig.record.image_codec import ImageStorage

        have_recorder = True
    except ImportError as exc:
        print(f"note: rig.record.recorder.Recorder not importable ({exc}); only the direct mcap_ros2 writer runs")
        have_recorder = False

    frames = render_frames(args.content, 30)
    input_mb_s = FRAME_BYTES * FPS / 1e6
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        d = Path(tmp)
        disk = disk_write_mb_s(d, int(FRAME_BYTES * FPS * 10))
        print(
            f"{W}x{H} RGB @ {FPS} fps = {input_mb_s:.0f} MB/s of raw frames; {args.seconds:g} s per option; "
            f"content: {args.content}; {os.cpu_count()} CPU cores"
        )
        print(f"raw sequential disk write (write + fsync): {disk:.0f} MB/s\n")
        header = (
            f"{'storage':<38}{'in':>5}{'written':>8}{'dropped':>8}{'file MB':>8}{'file MB/s':>10}"
            f"{'× disk':>7}{'frame MB/s':>11}{'fps kept':>9}"
        )
        print(header)
        print("-" * len(header))
        rows = []
        if have_recorder:
            for fmt in [f.strip() for f in args.formats.split(",") if f.strip()]:
                storage = ImageStorage(format=fmt, jpeg_quality=args.jpeg_quality)
                path = d / f"{fmt}.mcap"
                res = record_camera(twin(frames, args.seconds), path, storage, args.seconds + 30)
                wall = res.record_s + res.close_s
                label = f"Recorder + pool: {fmt}" + (f" q{args.jpeg_quality}" if fmt == "jpeg" else "")
                rows.append(
                    (
                        label,
                        res.frames_received,
                        res.frames_written,
                        res.frames_dropped,
                        res.bytes_written,
                        res.mb_per_s,
                        res.frames_written / wall,
                    )
                )
                _print_row(rows[-1], disk)
                path.unlink()
        path = d / "direct.mcap"
        st = record_direct(twin(frames, args.seconds), path, args.seconds)
        wall = st["record_s"] + st["close_s"]
        rows.append(
            (
                "mcap_ros2 direct: raw, no compression",
                int(st["received"]),
                int(st["written"]),
                int(st["dropped"]),
                int(st["bytes"]),
                st["bytes"] / 1e6 / wall,
                st["written"] / wall,
            )
        )
        _print_row(rows[-1], disk)
    print(
        "\nfile MB/s = file bytes / (recording + drain-and-close time), × disk = that over the disk speed;"
        "\nframe MB/s = raw frame bytes written per second (what the encoder and writer handled);"
        "\nfps kept = frames written / that time; dropped = frames the twin emitted that are not in the file."
    )


def _print_row(row: tuple, disk: float) -> None:
    label, got, written, dropped, size, mb_s, fps = row
    print(
        f"{label:<38}{got:>5}{written:>8}{dropped:>8}{size / 1e6:>8.0f}{mb_s:>10.1f}{mb_s / disk:>7.2f}"
        f"{fps * FRAME_BYTES / 1e6:>11.0f}{fps:>9.1f}"
    )


if __name__ == "__main__":
    main()
