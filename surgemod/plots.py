"""Figures like the paper's: force comparison with phase shading, power spectrum with K marked, and
force-texture overlays (matplotlib's Agg canvas for figures, OpenCV drawing for video frames).

Image-space convention everywhere: u right, v up; arrows are drawn with dy = −v on the image.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

__all__ = ["plot_force_comparison", "plot_spectrum", "plot_texture_frames", "overlay_frame", "PHASE_COLOURS"]

PHASE_COLOURS = {
    "rest": "#dddddd",
    "push": "#f6c89f",
    "lock": "#f29e9e",
    "release": "#a8d5ba",
    "natural": "#c9d8f0",
}


def _figure(w_in: float, h_in: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _z(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float64)
    sd = x.std()
    return (x - x.mean()) / sd if sd > 0 else x * 0


def plot_force_comparison(
    t_s: np.ndarray,
    predicted: np.ndarray,
    path: str | Path,
    *,
    sensor: np.ndarray | None = None,
    phases: Sequence[tuple[float, float, str]] = (),
    title: str = "",
    label: str = "norm",
    also: dict[str, np.ndarray] | None = None,
) -> Path:
    """z-scored predicted (and sensor) force against time, with rest/push/lock/release shading.

    :param t_s: ndarray, shape (T,), seconds. :param phases: (start_s, end_s, name) spans.
    :param also: more predicted series to draw beside it, by label (an RGB-D estimate's n, say).
    """
    fig = _figure(8, 3)
    ax = fig.add_subplot(111)
    for t0, t1, name in phases:
        ax.axvspan(t0, t1, color=PHASE_COLOURS.get(name, "#eeeeee"), alpha=0.6, lw=0, label=name)
    ax.plot(t_s, _z(predicted), color="#c0392b", lw=1.5, label=f"predicted {label}")
    for (name, series), colour in zip((also or {}).items(), ("#27ae60", "#8e44ad", "#d35400"), strict=False):
        ax.plot(t_s, _z(series), color=colour, lw=1.2, label=f"predicted {name}")
    if sensor is not None:
        ax.plot(t_s, _z(sensor), color="#2c3e50", lw=1.2, ls="--", label=f"sensor {label}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("z-score")
    ax.set_title(title)
    handles, labels = ax.get_legend_handles_labels()
    uniq = dict(zip(labels, handles, strict=True))
    ax.legend(uniq.values(), uniq.keys(), loc="upper right", fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(str(path))
    return Path(path)


def plot_spectrum(
    freqs_hz: np.ndarray, power: np.ndarray, chosen_hz: np.ndarray, path: str | Path, *, title: str = ""
) -> Path:
    """Mask-summed power spectrum (log scale, DC left out) with the chosen K bins marked by triangles."""
    fig = _figure(7, 3)
    ax = fig.add_subplot(111)
    f, p = np.asarray(freqs_hz)[1:], np.maximum(np.asarray(power)[1:], 1e-300)
    ax.semilogy(f, p, color="#34495e", lw=1)
    chosen = np.asarray(chosen_hz)
    idx = np.searchsorted(f, chosen).clip(0, len(f) - 1)
    ax.semilogy(f[idx], p[idx], "v", color="#e84393", ms=6, label=f"K = {len(np.unique(chosen))}")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("power [px²]")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path))
    return Path(path)


def _cell_means(
    tex: np.ndarray, mask: np.ndarray, grid_px: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean texture (u, v) in grid cells that are mostly inside the mask: (x, y, u, v) arrays."""
    h, w = mask.shape
    hh, ww = h // grid_px, w // grid_px
    m = mask[: hh * grid_px, : ww * grid_px].reshape(hh, grid_px, ww, grid_px).mean(axis=(1, 3))
    t = tex[: hh * grid_px, : ww * grid_px].reshape(hh, grid_px, ww, grid_px, 2).mean(axis=(1, 3))
    jj, ii = np.nonzero(m > 0.5)
    xs = (ii + 0.5) * grid_px
    ys = (jj + 0.5) * grid_px
    return xs, ys, t[jj, ii, 0], t[jj, ii, 1]


def overlay_frame(
    frame: np.ndarray,
    texture: np.ndarray,
    mask: np.ndarray,
    *,
    scale: float,
    contact_uv: tuple[float, float] | None = None,
    contact_xy: tuple[float, float] | None = None,
    contact_scale: float = 1.0,
    grid_px: int = 16,
    alpha: float = 0.5,
) -> np.ndarray:
    """Force-texture magnitude as a colour map over the frame, cell arrows, and the contact-force arrow.

    :param texture: ndarray, shape (H, W, 2): force texture (u right, v up).
    :param scale: magnitude mapped to the top of the colour map (and to an arrow of grid_px; arrows are
        capped at 1.5 grid_px).
    :returns: ndarray, shape (H, W, 3), uint8 RGB.
    """
    mag = np.hypot(texture[..., 0], texture[..., 1])
    level = np.clip(mag / (scale + 1e-300) * 255.0, 0, 255).astype(np.uint8)
    colour = cv2.cvtColor(cv2.applyColorMap(level, cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)
    out = frame.copy()
    blend = cv2.addWeighted(frame, 1.0 - alpha, colour, alpha, 0.0)
    out[mask] = blend[mask]
    xs, ys, us, vs = _cell_means(texture, mask, grid_px)
    k = grid_px / (scale + 1e-300)
    longest = 1.5 * grid_px  # a cell far above the scale (filled-in flow at the tool's edge) stays in its cell
    for x, y, u, v in zip(xs, ys, us, vs, strict=True):
        du, dv = k * u, k * v
        if (length := float(np.hypot(du, dv))) > longest:
            du, dv = du * longest / length, dv * longest / length
        p0 = (int(x), int(y))
        p1 = (int(round(x + du)), int(round(y - dv)))  # v up -> image dy = −v
        if p0 != p1:
            cv2.arrowedLine(out, p0, p1, (255, 255, 255), 1, cv2.LINE_AA, tipLength=0.3)
    if contact_uv is not None and contact_xy is not None:
        x, y = contact_xy
        p1 = (int(round(x + contact_scale * contact_uv[0])), int(round(y - contact_scale * contact_uv[1])))
        cv2.arrowedLine(out, (int(x), int(y)), p1, (0, 255, 0), 2, cv2.LINE_AA, tipLength=0.25)
    return out


def plot_texture_frames(
    frames: Sequence[np.ndarray],
    textures: Sequence[np.ndarray],
    mask: np.ndarray,
    path: str | Path,
    *,
    titles: Sequence[str] = (),
    scale: float | None = None,
) -> Path:
    """A row of force-texture overlays (the paper's qualitative figure) saved as one image."""
    n = len(frames)
    if scale is None:
        mags = [np.hypot(t[..., 0], t[..., 1])[mask] for t in textures]
        scale = float(np.percentile(np.concatenate(mags), 99)) if mags else 1.0
    fig = _figure(3 * n, 3)
    for i, (fr, tex) in enumerate(zip(frames, textures, strict=True)):
        ax = fig.add_subplot(1, n, i + 1)
        ax.imshow(overlay_frame(fr, tex, mask, scale=scale or 1.0))
        ax.set_axis_off()
        if i < len(titles):
            ax.set_title(titles[i], fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path))
    return Path(path)
