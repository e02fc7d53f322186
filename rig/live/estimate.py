"""The live force estimate: SurgeMOD beside the recorder, ``/surgemod/force`` per frame, recorded and live.

The recorder hands every camera frame (with its capture stamp) to :class:`LiveEstimate`, which runs
the same streaming path as ``surgemod estimate`` on its own thread: frame 0 is the rest reference,
flow → filtering → mask (:func:`surgemod.displacement.iter_displacements` on a clip fed from a
queue), then the ROI solve of every frame (method A is per frame). Each force is written back
through the recorder as ``geometry_msgs/msg/Vector3Stamped`` (x = u right, y = v up, z = n into the
tissue with RGB-D modes and a camera that sends depth, else 0) stamped with the frame's capture time,
so the file and the live view hold the same numbers ``surgemod estimate`` computes from the file
afterwards (with RGB-D modes the first w waits for the frames the reference depth averages: 0.5 s).
Every ``overlay_every``-th frame also gets its force texture drawn over it (``surgemod estimate
--texture``'s picture: the per-pixel force magnitude as a colour map, cell arrows, the contact-force
arrow at the ROI) as a JPEG ``sensor_msgs/msg/CompressedImage`` on ``/surgemod/overlay/compressed``,
recorded and live. Its colour scale is the largest per-frame 99th percentile seen so far, so colours
compare across a session.

In a simulated session the frame queue waits (nothing is lost, the estimate equals the offline one
frame by frame); on a real bench a full queue drops the frame (counted), and since the flow is
warm-started from the previous frame, a dropped frame makes the following estimates differ slightly
from the offline ones.
"""

from __future__ import annotations

import queue
import threading
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from drivers.threads import join_started, put_or_drop
from rig.errors import UserError

__all__ = ["FORCE_TOPIC", "OVERLAY_TOPIC", "LiveEstimate", "LiveTee"]

FORCE_TOPIC = "/surgemod/force"
OVERLAY_TOPIC = "/surgemod/overlay/compressed"
#: the live clip's length bound (its times are placeholders; the stamps come with the frames)
MAX_FRAMES = 1_000_000
_END = object()


class _NoDepth(Exception):
    """A frame came without depth while the modes are RGB-D."""


class LiveEstimate:
    """Streaming SurgeMOD force estimate on the recorder's camera frames.

    :param modes_path: a modes file from ``surgemod modes`` (its organ mask fixes the frame size).
    :param roi: ``x,y,w,h`` box or ``x1,y1;x2,y2;...`` polygon in pixels, as ``surgemod estimate --roi``.
    :param block_when_full: wait for the estimator instead of dropping frames (simulation).
    :param queue_frames: frames waiting for the estimator before new ones are dropped.
    :param camera_topic: whose frames to estimate on (``<camera>/color/compressed`` as offered).
    :param overlay_every: draw the force-texture overlay on every n-th frame (10: 3 per second at
        30 fps); 0: no overlay.
    :param overlay_quality: JPEG quality of the overlay images.
    """

    def __init__(self, modes_path: str | Path, roi: str, *, block_when_full: bool = False,
                 queue_frames: int = 64, camera_topic: str = "/camera/color/compressed",
                 overlay_every: int = 10, overlay_quality: int = 80):  # fmt: skip
        from surgemod.errors import EstimatorError
        from surgemod.masks import Roi
        from surgemod.modes import ModeBasis
        from surgemod.pipeline import EstimateConfig, contact_system

        try:
            self.modes = ModeBasis.load(modes_path)
            self.roi = Roi.parse(roi)
            self.config = EstimateConfig()  # the defaults of `surgemod estimate`: robust, instruments found
            self.system = contact_system(self.modes, self.roi, self.config.solve)
        except (EstimatorError, ValueError) as exc:
            raise UserError(f"live estimate: {exc}") from None
        from surgemod.robust import InstrumentMask, reference_region

        self.tool_mask = InstrumentMask()
        self.reference = reference_region(self.modes.mask, self.roi.pixels_in(self.modes.mask),
                                          min_px=self.config.robust.min_reference_px)  # fmt: skip
        if overlay_every < 0 or not 1 <= overlay_quality <= 100:
            raise UserError(f"live estimate: overlay every {overlay_every} frames at JPEG quality {overlay_quality}: "
                            "expected every >= 0 and quality 1..100")  # fmt: skip
        self.overlay_every = overlay_every if self.config.solve.method == "A" else 0  # A's texture is per frame
        self.overlay_quality = overlay_quality
        self._images: dict[int, np.ndarray] = {}
        self._overlay_scale = 0.0
        self._peak_norm = 0.0
        self.overlays = 0
        self.overlays_dropped = 0  # drawn on their own thread: one that is still busy loses the next (real bench)
        self.camera_topic = camera_topic
        self._block = block_when_full
        self._frames: queue.Queue[Any] = queue.Queue(maxsize=queue_frames)
        self._stamps: list[tuple[int, int]] = []
        self._colour: deque[np.ndarray] = deque()  # frames taken off the queue, not yet used (the depth reads ahead)
        self._depth: deque[np.ndarray | None] = deque()
        self._fx: float | None = None
        self._ended = False
        self._rec: Any = None
        self._thread: threading.Thread | None = None
        self.estimated = 0
        self.dropped = 0
        self.error = ""

    # ------------------------------------------------------------------ LiveSink
    def attach_recorder(self, rec: Any) -> None:
        """Write the forces through ``rec`` (called by the recorder when it opens); starts the thread."""
        self._rec = rec
        self._thread = threading.Thread(target=self._run, name="live:estimate", daemon=True)
        self._thread.start()

    def offer(self, topic: str, schema_name: str, schema_text: bytes, data: bytes, log_time: int) -> None:
        """Recorded messages are not the estimator's business."""

    def offer_image(self, topic: str, image: np.ndarray, *, stamp_ns: int, log_time: int,
                    depth: np.ndarray | None = None, fx_px: float | None = None, **_: Any) -> None:  # fmt: skip
        """Queue one frame (capture stamp, UTC ns) for the estimate, with its depth (uint16 mm aligned to it)
        and the camera's focal length in px where the camera sends them."""
        if topic != self.camera_topic or self._thread is None or self.error:
            return  # (after an error the estimate has stopped: nothing would take the frame)
        item = (image, depth if self.modes.has_depth else None, fx_px, int(stamp_ns), int(log_time))
        if not put_or_drop(self._frames, item, block=self._block):
            self.dropped += 1

    def flush(self, timeout_s: float = 2.0) -> bool:
        """End the clip and wait (``timeout_s``, longer when blocking) for the last estimates."""
        if self._thread is None:
            return True
        try:
            self._frames.put(_END, timeout=None if self._block else timeout_s)
        except queue.Full:
            return False
        return join_started(self._thread, None if self._block else timeout_s)

    def stats(self) -> dict[str, Any]:
        """Frames estimated and dropped, and the error that stopped the estimate, if any."""
        return {"estimated": self.estimated, "dropped": self.dropped, "overlays": self.overlays,
                "overlays_dropped": self.overlays_dropped, "error": self.error}

    # ------------------------------------------------------------------ estimator thread
    def _take(self) -> bool:
        """Move the next queued frame to the colour and depth sources; False at the end of the session."""
        item = _END if self._ended else self._frames.get()
        if item is _END:
            self._ended = True
            return False
        image, depth, fx, stamp, log_time = item
        self._fx = self._fx or fx
        if self.overlay_every and len(self._stamps) % self.overlay_every == 0:
            self._images[len(self._stamps)] = image
        self._stamps.append((stamp, log_time))
        self._colour.append(image)
        if self.modes.has_depth:  # (only an RGB-D estimate takes them: otherwise they would pile up)
            self._depth.append(depth)
        return True

    def _source(self, start: int, stop: int) -> Iterator[np.ndarray]:
        while self._colour or self._take():
            yield self._colour.popleft()

    def _depth_source(self, start: int, stop: int) -> Iterator[np.ndarray]:
        """The frames' depth in m, as ``surgemod.session`` reads it from the file (whole mm × 0.001)."""
        while self._depth or self._take():
            mm = self._depth.popleft()
            if mm is None:
                raise _NoDepth
            yield np.asarray(mm).astype(np.float32) * np.float32(0.001)

    def _run(self) -> None:
        from surgemod.threads import blas_threads

        # one small SVD per frame beside the flow's threads: OpenBLAS's spinning helpers took a third of the
        # rate (12.8 against 18.0 fps, bench/bench_live_estimate.py); every `surgemod` command does the same
        with blas_threads(1):
            self._estimate()

    def _estimate(self) -> None:
        from surgemod.clip import Clip
        from surgemod.displacement import iter_displacements
        from surgemod.errors import EstimatorError, InputFileError
        from surgemod.robust import force_lowpass
        from surgemod.solve import solve_contact_force
        from surgemod.texture import TextureSolver

        h, w = self.modes.mask.shape
        rgbd: dict[str, Any] = {}
        if self.modes.has_depth:  # the focal length comes with the first frame
            if not self._take():
                return
            if self._depth[0] is None or not self._fx:
                self.error = ("the modes are RGB-D (u, v, w) but the camera sends no depth (or no intrinsics): "
                              "record with depth, or use RGB-only modes (`surgemod modes --no-depth`)")  # fmt: skip
                return self._drain()
            rgbd = {"depth": self._depth_source, "fx_px": float(self._fx)}
        clip = Clip(frames=self._source, t_ns=np.arange(MAX_FRAMES, dtype=np.int64), fps=float(self.modes.fps),
                    frame_hw=(int(h), int(w)), source="live camera", **rgbd)  # fmt: skip
        cfg = self.config
        drawer = _OverlayDrawer(self, lambda: TextureSolver(self.modes, fps=clip.fps, config=cfg.solve),
                                block=self._block) if self.overlay_every else None  # fmt: skip
        lowpass = force_lowpass(cfg.robust, clip.fps)  # the same causal filter as surgemod estimate, frame by frame
        try:
            for d in iter_displacements(clip, self.modes.mask, flow=cfg.flow, filtering=cfg.filtering,
                                        tool_mask=self.tool_mask, robust=cfg.robust, reference=self.reference,
                                        depth=self.modes.has_depth):  # fmt: skip
                x_roi = d.x[self.system.rows][None, :]
                cf = solve_contact_force(x_roi, self.system, fps=clip.fps, config=cfg.solve)
                stamp, log_time = self._stamps[d.index]
                force = [float(cf.u[0]), float(cf.v[0])] + ([] if cf.n is None else [float(cf.n[0])])
                if lowpass is not None:
                    force = [float(c) for c in lowpass(np.array([force]))[0]]
                u, v = force[0], force[1]
                self._write(u, v, stamp, log_time, d.index, n=force[2] if len(force) == 3 else 0.0)
                self.estimated += 1
                image = self._images.pop(d.index, None)
                if image is not None and drawer is not None:
                    drawer.offer(image, d.x, (u, v), stamp, log_time, d.index)
        except InputFileError as exc:  # the session ended: fewer frames than the clip's bound
            if len(self._stamps) != self.estimated:
                self.error = str(exc)
        except EstimatorError as exc:  # a frame that does not fit the modes, say
            self.error = str(exc)
        except _NoDepth:
            self.error = f"frame {len(self._stamps) - 1} came without depth: the RGB-D estimate stopped there"
        finally:
            if drawer is not None:
                drawer.close()
            self._drain()

    def _drain(self) -> None:
        """Empty the queue: never leave a blocked recorder behind."""
        while not self._frames.empty():
            self._frames.get_nowait()

    def _write(self, u: float, v: float, stamp_utc: int, log_utc: int, index: int, *, n: float = 0.0) -> None:
        from rig.record import messages as msgs

        rec = self._rec
        msg = {"header": msgs.header(stamp_utc, "camera"), "vector": {"x": u, "y": v, "z": n}}
        to_host = rec.anchor.monotonic_ns - rec.anchor.utc_ns
        rec.write_raw(FORCE_TOPIC, "force", msg, t_host_ns=log_utc + to_host, t_capture_ns=stamp_utc + to_host,
                      seq=index)  # fmt: skip


    def overlay_image(self, image: np.ndarray, texture: np.ndarray, contact_uv: tuple[float, float]) -> np.ndarray:
        """The frame with its force texture (2N,) drawn over it, RGB; updates the running colour scales."""
        import cv2

        from surgemod.filtering import unmask
        from surgemod.plots import overlay_frame

        mask = self.modes.mask
        tex = np.moveaxis(unmask(texture, self.modes.flat_idx, mask.shape), 0, -1)
        mag = np.hypot(tex[..., 0], tex[..., 1])[mask]
        if mag.size and np.isfinite(p99 := float(np.percentile(mag, 99))):
            self._overlay_scale = max(self._overlay_scale, p99)
        self._peak_norm = max(self._peak_norm, float(np.hypot(*contact_uv)))
        if image.shape[:2] != mask.shape:
            image = cv2.resize(image, (mask.shape[1], mask.shape[0]), interpolation=cv2.INTER_AREA)
        return overlay_frame(image, tex, mask, scale=self._overlay_scale or 1.0, contact_uv=contact_uv,
                             contact_xy=self.roi.centre_xy,
                             contact_scale=0.25 * min(mask.shape) / self._peak_norm if self._peak_norm > 0 else 1.0)  # fmt: skip

    def _write_overlay(self, image: np.ndarray, texture: np.ndarray, contact_uv: tuple[float, float],
                       stamp_utc: int, log_utc: int, index: int) -> None:  # fmt: skip
        import cv2

        from rig.record import messages as msgs

        rgb = self.overlay_image(image, texture, contact_uv)
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, self.overlay_quality])
        if not ok:
            return
        rec = self._rec
        msg = {"header": msgs.header(stamp_utc, "camera"), "format": "jpeg", "data": buf.tobytes()}
        to_host = rec.anchor.monotonic_ns - rec.anchor.utc_ns
        rec.write_raw(OVERLAY_TOPIC, "color/compressed", msg, t_host_ns=log_utc + to_host,
                      t_capture_ns=stamp_utc + to_host, seq=index)  # fmt: skip
        self.overlays += 1


class _OverlayDrawer:
    """Draws the force-texture overlays on a thread of their own, so that a drawn frame (the texture solve, the
    colour map, the JPEG) does not hold up the next frames' forces: with it on the estimator's thread the
    latency's p99 at 30 fps was 161 ms, against 85 ms with no overlay. Two wait; a third is dropped (counted),
    or, when ``block``, waited for."""

    def __init__(self, estimate: LiveEstimate, make_solver: Any, *, block: bool):
        self._estimate, self._make_solver, self._block = estimate, make_solver, block
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=2)
        self._thread = threading.Thread(target=self._run, name="live:overlay", daemon=True)
        self._thread.start()

    def offer(self, *item: Any) -> None:
        """Queue (image, x, (u, v), stamp, log time, index) for drawing."""
        if not put_or_drop(self._queue, item, block=self._block):
            self._estimate.overlays_dropped += 1

    def close(self) -> None:
        """Draw what is queued, then stop."""
        self._queue.put(_END)
        self._thread.join()

    def _run(self) -> None:
        from surgemod.errors import EstimatorError

        est, solver = self._estimate, None
        try:
            solver = self._make_solver()  # here, not before the first force: it factors the whole mask's system
        except EstimatorError as exc:
            est.error = est.error or f"overlay: {exc}"
        while (item := self._queue.get()) is not _END:  # drained to the end, drawn or not: offer() never blocks
            image, x, contact_uv, stamp, log_time, index = item
            if solver is None:
                continue
            try:
                est._write_overlay(image, solver.frame(x), contact_uv, stamp, log_time, index)
            except Exception as exc:  # as for a force: the estimate takes no more frames, and says why
                est.error, solver = est.error or f"overlay of frame {index}: {exc}", None


class LiveTee:
    """Several live sinks as one (the server and the estimator); stats are the first one's plus the others'."""

    def __init__(self, *sinks: Any):
        self.sinks = [s for s in sinks if s is not None]

    def attach_recorder(self, rec: Any) -> None:
        for s in self.sinks:
            if hasattr(s, "attach_recorder"):
                s.attach_recorder(rec)

    def offer(self, *args: Any, **kw: Any) -> None:
        for s in self.sinks:
            s.offer(*args, **kw)

    def offer_image(self, *args: Any, **kw: Any) -> None:
        for s in self.sinks:
            s.offer_image(*args, **kw)

    def flush(self, timeout_s: float = 2.0) -> bool:
        return all([s.flush(timeout_s) for s in self.sinks])

    def stats(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for s in self.sinks:
            key = "estimate" if isinstance(s, LiveEstimate) else None
            if key:
                out[key] = s.stats()
            else:
                out.update(s.stats())
        return out
