"""Benchmark of the SurgeMOD estimator on this machine's CPU, measured side by side in one run.

For 640×480 and 320×240 synthetic lattice clips (rendered speckle video, the organ mask covering
the lattice), prints frames/s of the optical flow (DIS medium with the forward–backward and
brightness checks, the default; and without them), of the contact-force solve (method A, a
20×20 px ROI, K = 20) and of the per-pixel force texture, end to end (flow → filter → mask → solve),
the solve's share of the end-to-end time, and the peak traced memory (tracemalloc: numpy buffers)
of the mode step on a 300-frame clip, full FFT against the streaming K-bin DFT (fed the clip's
exact displacement, since the flow in front of it is identical for both paths), with the
streaming step's own frames/s.

Run:  .venv/bin/python bench/bench_estimator.py          (about 1–2 minutes on 2 cores)
      .venv/bin/python bench/bench_estimator.py --quick  (fewer frames; smoke run)
"""

from __future__ import annotations

import argparse
import os
import time
import tracemalloc

import numpy as np

from surgemod.flow import FlowConfig, iter_flow
from surgemod.masks import Roi
from surgemod.modes import ModeBasis, ModeConfig, StreamingModes, modes_from_displacements
from surgemod.pipeline import estimate_forces
from surgemod.solve import SolveConfig, roi_system, solve_contact_force
from surgemod.synthetic import LatticeConfig, make_synthetic
from surgemod.texture import TextureSolver
from surgemod.threads import get_blas_threads, set_blas_threads


def _timed(fn, *args, **kw) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return time.perf_counter() - t0, out


def _peak_mb(fn, *args, **kw) -> tuple[float, object]:
    tracemalloc.start()
    try:
        out = fn(*args, **kw)
        return tracemalloc.get_traced_memory()[1] / 2**20, out
    finally:
        tracemalloc.stop()


def bench_size(hw: tuple[int, int], *, n_modal: int, n_poke: int) -> dict[str, float]:
    """All measurements for one frame size."""
    s = make_synthetic(
        LatticeConfig(image_hw=hw, n_natural=n_modal, n_interaction=n_poke, margin_px=12), seed=0
    )
    poke = s.interaction
    out: dict[str, float] = {"mask_px": float(s.mask.sum())}

    fast = FlowConfig(fb_check=False, photo_threshold_gray=None)
    t_flow = t_plain = float("inf")
    for _ in range(2):  # best of two, interleaved: other processes share these cores
        t_flow = min(t_flow, _timed(lambda: sum(1 for _ in iter_flow(poke)))[0])
        t_plain = min(t_plain, _timed(lambda: sum(1 for _ in iter_flow(poke, config=fast)))[0])
    out["flow_fps"] = poke.n_frames / t_flow
    out["flow_fps_plain"] = poke.n_frames / t_plain

    # mode step memory, fed the lattice's exact displacement frame by frame (the flow in front is the
    # same for both paths, so it is left out): full FFT holds (T, 2N), streaming only K bins
    mode_cfg = ModeConfig(k=20)
    ref = s.natural.frames[0]

    def frames_x():
        for t in range(s.natural.n_frames):
            yield s.true_displacement(s.natural_disp[t : t + 1])[0]

    def full() -> None:
        x = np.empty((s.natural.n_frames, 2 * int(s.mask.sum())), np.float32)
        for t, row in enumerate(frames_x()):
            x[t] = row
        modes_from_displacements(x, fps=30.0, mask=s.mask, ref_frame=ref, config=mode_cfg)

    def streaming() -> tuple[ModeBasis, float]:
        n_dof = 2 * int(s.mask.sum())
        acc = StreamingModes(n_frames=s.natural.n_frames, n_dof=n_dof, fps=30.0, config=mode_cfg)
        spent = 0.0
        for row in frames_x():
            spent += _timed(acc.update, row)[0]
        return acc.finish(mask=s.mask, ref_frame=ref), spent

    out["modes_peak_mb_full"] = _peak_mb(full)[0]
    out["modes_peak_mb_streaming"], (modes, t_upd) = _peak_mb(streaming)
    out["modes_update_fps"] = s.natural.n_frames / t_upd

    x, y = (int(round(c)) for c in s.contact_xy)
    roi = Roi(box=(x - 10, y - 10, 20, 20))
    t_e2e = min(_timed(estimate_forces, poke, modes, roi)[0] for _ in range(2))
    out["e2e_fps"] = poke.n_frames / t_e2e

    system = roi_system(modes, roi.pixels_in(s.mask), area_px=roi.area_px)
    disp = s.true_displacement(s.interaction_disp)  # solve timing does not depend on where x came from
    x_roi = disp[:, system.rows]
    q = disp @ modes.phi
    long_roi, long_q = np.tile(x_roi, (50, 1)), np.tile(q, (50, 1))  # one long clip: factor once per ROI
    for method in ("A", "B", "C"):
        cfg = SolveConfig(method=method)
        best = min(
            _timed(solve_contact_force, long_roi, system, fps=30.0, config=cfg, q_full=long_q)[0]
            for _ in range(3)
        )
        out[f"solve_fps_{method}"] = len(long_roi) / best
    out["solve_share"] = (poke.n_frames / out["solve_fps_A"]) / t_e2e
    tex = TextureSolver(modes, fps=30.0)
    t_tex, _ = _timed(lambda: [tex.frame(v) for v in disp[:20]])
    out["texture_fps"] = min(20, len(disp)) / t_tex
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--quick", action="store_true", help="fewer frames (smoke run; memory on a 100-frame clip)"
    )
    ap.add_argument(
        "--blas-threads", type=int, default=1, help="OpenBLAS threads (default 1; see surgemod/threads.py)"
    )
    a = ap.parse_args()
    set_blas_threads(a.blas_threads)
    n_modal, n_poke = (100, 20) if a.quick else (300, 45)
    rows = {}
    print(f"load average at the start: {', '.join(f'{v:.1f}' for v in os.getloadavg())}", flush=True)
    for hw in ((480, 640), (240, 320)):
        t0 = time.perf_counter()
        rows[hw] = bench_size(hw, n_modal=n_modal, n_poke=n_poke)
        print(f"  {hw[1]}x{hw[0]} measured in {time.perf_counter() - t0:.0f} s", flush=True)
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    print(
        f"\nSurgeMOD estimator benchmark: CPU ({os.cpu_count()} cores, load average {load} at the end), "
        f"BLAS threads {get_blas_threads()}; modes memory for a {n_modal}-frame clip, "
        "K = 20; ROI 20x20 px; solves per frame over one long clip (factored once per ROI)"
    )
    head = (
        f"{'size':>8} {'mask px':>8} {'flow fps':>9} {'flow fps':>9} {'solve A':>9} {'solve B':>9} {'solve C':>9} "
        f"{'texture':>8} {'end-end':>8} {'solve':>7} {'modes MB':>9} {'modes MB':>9} {'ratio':>6} {'stream':>7}"
    )
    sub = (
        f"{'':>8} {'':>8} {'default':>9} {'no FB':>9} {'fps':>9} {'fps':>9} {'fps':>9} "
        f"{'fps':>8} {'fps':>8} {'share':>7} {'full FFT':>9} {'stream':>9} {'':>6} {'upd fps':>7}"
    )
    print(head)
    print(sub)
    for hw, r in rows.items():
        print(
            f"{hw[1]:>4}x{hw[0]:<3} {r['mask_px']:>8.0f} {r['flow_fps']:>9.1f} {r['flow_fps_plain']:>9.1f} "
            f"{r['solve_fps_A']:>9.0f} {r['solve_fps_B']:>9.0f} {r['solve_fps_C']:>9.0f} {r['texture_fps']:>8.1f} "
            f"{r['e2e_fps']:>8.1f} {100 * r['solve_share']:>6.3f}% {r['modes_peak_mb_full']:>9.0f} "
            f"{r['modes_peak_mb_streaming']:>9.0f} {r['modes_peak_mb_full'] / r['modes_peak_mb_streaming']:>5.1f}x"
            f" {r['modes_update_fps']:>7.1f}"
        )


if __name__ == "__main__":
    main()
