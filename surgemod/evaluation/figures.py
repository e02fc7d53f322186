"""The report's figures: force comparison per clip, mean power spectrum with K, force textures, control.

Drawn with matplotlib's Agg canvas through :mod:`surgemod.plots`; reads the per-clip series CSVs
the evaluation wrote, so the figures can be redrawn without recomputing any flow.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

from surgemod.plots import plot_force_comparison, plot_spectrum, plot_texture_frames

__all__ = ["clip_textures", "read_series", "phase_spans", "write_figures"]

#: phases shaded like their neighbours in the paper's figure (approach and retract are no contact)
_SHADE = {"approach": "rest", "retract": "rest"}


def read_series(path: str | Path) -> dict[str, np.ndarray]:
    """A series CSV written by the evaluation: t_s, pred_*, sensor_* arrays and the phase names."""
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    out = {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k != "phase"}
    out["phase"] = np.array([r["phase"] for r in rows])
    return out


def phase_spans(t_s: np.ndarray, names: np.ndarray) -> list[tuple[float, float, str]]:
    """(start, end, name) runs of equal phase names, approach/retract shaded as rest."""
    shaded = [_SHADE.get(str(n), str(n)) for n in names]
    spans: list[tuple[float, float, str]] = []
    start = 0
    for i in range(1, len(shaded) + 1):
        if i == len(shaded) or shaded[i] != shaded[start]:
            end = t_s[i] if i < len(shaded) else t_s[-1]
            spans.append((float(t_s[start]), float(end), shaded[start]))
            start = i
    return spans


def clip_textures(
    textures: list[np.ndarray], mask: np.ndarray, *, percentile: float = 95.0
) -> tuple[list[np.ndarray], float]:
    """Textures with vectors longer than the percentile of all magnitudes in the mask shortened to it.

    A few pixels next to the tool (where the modes barely move) get huge per-pixel forces; without
    this they would set the colour scale and draw arrows across the whole figure.
    """
    mags = np.concatenate([np.hypot(t[..., 0], t[..., 1])[mask] for t in textures])
    scale = float(np.percentile(mags, percentile)) if mags.size else 1.0
    scale = scale if np.isfinite(scale) and scale > 0 else 1.0
    out = []
    for t in textures:
        mag = np.hypot(t[..., 0], t[..., 1])
        out.append(t * np.where(mag > scale, scale / np.maximum(mag, scale), 1.0)[..., None])
    return out, scale


def _spectrum(ev: Any, out: Path) -> dict[str, Path]:
    paths: dict[str, Path] = {}
    normed = []
    for env, m in ev.modes.items():
        p = np.asarray(m.power, np.float64)
        paths[f"spectrum_{env}"] = plot_spectrum(m.spectrum_freqs_hz, p, m.freqs_hz, out / f"spectrum_{env}.png",
                                                 title=f"{env}: natural-motion power spectrum, K = {m.n_modes}")  # fmt: skip
        normed.append((m.spectrum_freqs_hz, p / max(p[1:].sum(), 1e-300), m.freqs_hz))
    if normed:
        f0 = normed[0][0]
        mean = np.mean([np.interp(f0, f, p) for f, p, _ in normed], axis=0)
        paths["spectrum_mean"] = plot_spectrum(f0, mean, normed[0][2], out / "spectrum_mean.png",
                                               title=f"mean power spectrum over {len(normed)} environments (normalised)")  # fmt: skip
    return paths


def _control(ev: Any, out: Path) -> dict[str, Path]:
    from surgemod.plots import _figure

    paths: dict[str, Path] = {}
    for c in ev.controls:
        poke = next((s for s in ev.scores if s.environment == c.environment), None)
        series = ev.out_dir / c.series
        if poke is None or not series.is_file():
            continue
        ctl, pk = read_series(series), read_series(ev.out_dir / poke.series)
        fig = _figure(8, 3)
        ax = fig.add_subplot(111)
        ax.plot(pk["t_s"], pk["pred_norm"], color="#c0392b", lw=1.2, label=f"poke {poke.clip_id}")
        ax.plot(
            ctl["t_s"], ctl["pred_norm"], color="#2c3e50", lw=1.2, label=f"control {c.session} (no contact)"
        )
        ax.set_xlabel("time [s]")
        ax.set_ylabel("predicted |F| [a.u.]")
        ax.set_title(f"control: std {c.pred_norm_std:.3g} = {c.std_ratio or 0:.3f} × the pokes' std")
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = out / f"control_{c.session}.png"
        fig.savefig(str(path))
        paths[f"control_{c.session}"] = path
    return paths


def write_figures(ev: Any, out: str | Path) -> dict[str, Path]:
    """Every figure of the report into ``out``; returns name → path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    for s in ev.scores:
        d = read_series(ev.out_dir / s.series)
        ok = np.isfinite(d["sensor_norm"])
        m = s.metrics["norm"]
        name = f"comparison_{Path(s.series).stem}"
        spans = phase_spans(d["t_s"], d["phase"])
        paths[name] = plot_force_comparison(
            d["t_s"][ok], d["pred_norm"][ok], out / f"{name}.png", sensor=d["sensor_norm"][ok], phases=spans,
            title=f"{s.clip_id}: CC {m['ncc']:.3f} at lag {m['lag_s']:+.2f} s", label="|F| image space",
        )  # fmt: skip
        if "pred_n" in d and "n" in s.metrics:  # an RGB-D evaluation: n against the sensor's, beside it
            ok_n = np.isfinite(d["sensor_n"])
            mn = s.metrics["n"]
            paths[f"{name}_n"] = plot_force_comparison(
                d["t_s"][ok_n], d["pred_n"][ok_n], out / f"{name}_n.png", sensor=d["sensor_n"][ok_n],
                phases=spans, label="n (into the tissue)",
                title=f"{s.clip_id}: CC of n {mn['ncc']:.3f} at lag {mn['lag_s']:+.2f} s",
            )  # fmt: skip
    paths.update(_spectrum(ev, out))
    paths.update(_control(ev, out))
    for env, (frames, textures, titles, mask) in getattr(ev, "textures", {}).items():
        if not frames:
            continue
        clipped, scale = clip_textures(textures, mask)
        paths[f"textures_{env}"] = plot_texture_frames(frames, clipped, mask, out / f"textures_{env}.png",
                                                       titles=titles, scale=scale)  # fmt: skip
    return paths
