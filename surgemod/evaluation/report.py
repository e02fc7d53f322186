"""The paper's tables and figures from an :class:`surgemod.evaluation.evaluate.Evaluation`.

Tables (``tables.md`` and ``tables.json``), as in the paper's §Results:

* **overall**: rows CC / CS / RMSE / MAE × Norm / u / v × (Mean ± Std, Max – Min); columns
  Complete and one per environment (Phantom, Ex-Vivo);
* **per environment**: the same rows; columns Static / Pumping × Normal / Shear (only the columns
  the dataset has, as the paper's ex-vivo table has no pumping shear).

Std is the population standard deviation across clips (ddof = 0). ``tables.json`` holds only
numbers derived from the data (no timings, no paths that change between runs), so two evaluations
of the same dataset give identical files; timings go to ``run.json``.

Figures (``figures/``): predicted vs sensor norm per clip with rest/push/lock/release shading (the
paper's comparison figure), the mean power spectrum with the K bins marked, force-texture frames,
and the control session's raw estimate beside a poke's.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "COMPONENTS",
    "METRICS",
    "PAPER_CC",
    "environment_table",
    "overall_table",
    "paper_comparison",
    "render_markdown",
    "summarise",
    "write_report",
]

#: (row label, ForceMetrics field)
METRICS: tuple[tuple[str, str], ...] = (("CC", "ncc"), ("CS", "cosine"), ("RMSE", "rmse"), ("MAE", "mae"))
#: (row label, component key)
COMPONENTS: tuple[tuple[str, str], ...] = (("Norm", "norm"), ("u (→)", "u"), ("v (↑)", "v"))
ENV_LABELS = {"phantom": "Phantom", "exvivo": "Ex-Vivo"}
CONDITIONS: tuple[tuple[str, str], ...] = (("static", "normal"), ("static", "shear"), ("pumping", "normal"),
                                           ("pumping", "shear"))  # fmt: skip
#: the paper's CC table (mean, std) for side-by-side reports: column → component → (mean, std)
PAPER_CC: dict[str, dict[str, tuple[float, float]]] = {
    "complete": {"norm": (0.832, 0.068), "u": (0.63, 0.188), "v": (0.496, 0.194)},
    "phantom": {"norm": (0.82, 0.059), "u": (0.647, 0.207), "v": (0.461, 0.204)},
    "exvivo": {"norm": (0.866, 0.079), "u": (0.58, 0.106), "v": (0.592, 0.117)},
}


def summarise(values: Sequence[float]) -> dict[str, float | int | None]:
    """Mean, population std, max, min and count (None entries when there are no values)."""
    v = np.asarray(list(values), np.float64)
    if v.size == 0:
        return {"mean": None, "std": None, "max": None, "min": None, "n": 0}
    r = lambda x: round(float(x), 6)  # noqa: E731 - stable JSON
    return {"mean": r(v.mean()), "std": r(v.std()), "max": r(v.max()), "min": r(v.min()), "n": int(v.size)}


def _table(columns: list[tuple[str, str, list[Any]]]) -> dict[str, Any]:
    """{"columns": [{key, label, n}], "cells": {metric: {component: {column key: summary}}}}."""
    cells: dict[str, dict[str, dict[str, Any]]] = {}
    for _, field in METRICS:
        cells[field] = {}
        for _, comp in COMPONENTS:
            cells[field][comp] = {
                key: summarise([s.metrics[comp][field] for s in group]) for key, _, group in columns
            }
    return {"columns": [{"key": k, "label": lab, "n": len(g)} for k, lab, g in columns], "cells": cells}


def overall_table(scores: Sequence[Any]) -> dict[str, Any]:
    """Complete + one column per environment (paper Table "metrics")."""
    envs = sorted(
        {s.environment for s in scores},
        key=lambda e: (list(ENV_LABELS).index(e) if e in ENV_LABELS else 99, e),
    )
    cols = [("complete", "Complete", list(scores))]
    cols += [(e, ENV_LABELS.get(e, e), [s for s in scores if s.environment == e]) for e in envs]
    return _table(cols)


def environment_table(scores: Sequence[Any], environment: str) -> dict[str, Any]:
    """Static / Pumping × Normal / Shear columns of one environment (paper Tables "phantom", "ex-vivo")."""
    mine = [s for s in scores if s.environment == environment]
    cols = []
    for variant, force in CONDITIONS:
        group = [s for s in mine if s.variant == variant and s.force_type == force]
        if group:
            cols.append((f"{variant}_{force}", f"{variant.title()} {force.title()}", group))
    return _table(cols)


def _fmt(x: float | None, nd: int = 3) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def render_markdown(table: dict[str, Any], title: str) -> str:
    """One table in the paper's layout: metric | component | statistic | one column per group."""
    cols = table["columns"]
    head = (
        "| Metric | Component | Statistic | " + " | ".join(f"{c['label']} (n={c['n']})" for c in cols) + " |"
    )
    lines = [f"### {title}", "", head, "|" + "---|" * (3 + len(cols))]
    for mlab, field in METRICS:
        for i, (clab, comp) in enumerate(COMPONENTS):
            row = table["cells"][field][comp]
            ms = [f"{_fmt(row[c['key']]['mean'])} ± {_fmt(row[c['key']]['std'])}" for c in cols]
            mm = [f"{_fmt(row[c['key']]['max'])} – {_fmt(row[c['key']]['min'])}" for c in cols]
            lines.append(
                f"| {'**' + mlab + '**' if i == 0 else ''} | {clab} | Mean ± Std | " + " | ".join(ms) + " |"
            )
            lines.append("|  |  | Max – Min | " + " | ".join(mm) + " |")
    return "\n".join(lines) + "\n"


def _clip_rows(scores: Sequence[Any]) -> str:
    lines = ["| Clip | Env | Experiment | Condition | Frames | CC norm | lag s | CC u | CC v | CS norm | RMSE norm | "
             "MAE norm | CC norm, no pump comp. |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for s in scores:
        m = s.metrics
        lines.append(f"| {s.clip_id} | {s.environment} | {s.experiment} | {s.variant} {s.force_type} | {s.n_frames} | "
                     f"{m['norm']['ncc']:.3f} | {m['norm']['lag_s']:+.2f} | {m['u']['ncc']:.3f} | {m['v']['ncc']:.3f} | "
                     f"{m['norm']['cosine']:.3f} | {m['norm']['rmse']:.3f} | {m['norm']['mae']:.3f} | "
                     f"{'–' if s.metrics_raw is None else format(s.metrics_raw['norm']['ncc'], '.3f')} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def paper_comparison(overall: dict[str, Any]) -> str:
    """Markdown: our CC (mean ± std) beside the paper's, per column of the overall table."""
    lines = ["| CC (mean ± std) | " + " | ".join(f"{c['label']} ours | paper" for c in overall["columns"]) + " |",
             "|---|" + "---|---|" * len(overall["columns"])]  # fmt: skip
    for clab, comp in COMPONENTS:
        cells = []
        for c in overall["columns"]:
            s = overall["cells"]["ncc"][comp][c["key"]]
            p = PAPER_CC.get(c["key"], {}).get(comp)
            cells.append(
                f"{_fmt(s['mean'])} ± {_fmt(s['std'])} | " + (f"{p[0]:.3f} ± {p[1]:.3f}" if p else "–")
            )
        lines.append(f"| {clab} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _controls_md(controls: Sequence[Any]) -> str:
    if not controls:
        return "No control session in this dataset.\n"
    lines = ["Statistics over the second half of each control clip (a pumping control learns its pump compensation "
             "on the first half).", "",
             "| Session | Env | Condition | Frames | pred. norm std | pred. norm ptp | std / pokes' std | "
             "std without pump comp. | sensor |F| std (N) |", "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for c in controls:
        ratio = "–" if c.std_ratio is None else f"{c.std_ratio:.4f}"
        raw = f"{c.pred_norm_std_raw:.4g}" if c.compensated else "–"
        lines.append(f"| {c.session} | {c.environment} | {c.variant}, no contact | {c.n_frames} | {c.pred_norm_std:.4g} | "
                     f"{c.pred_norm_ptp:.4g} | {ratio} | {raw} | {c.sensor_norm_std_n:.4f} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def write_report(ev: Any, manifest: dict[str, Any]) -> dict[str, Path]:
    """Write tables.md, tables.json, run.json and (with ``ev.config.plots``) the figures; returns the paths."""
    out = Path(ev.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scores = list(ev.scores)
    overall = overall_table(scores)
    envs = {c["key"]: environment_table(scores, c["key"]) for c in overall["columns"][1:]}
    cfg = ev.config
    doc = {
        "format": "surgemod-evaluation",
        "version": 1,
        "dataset": {"size": manifest.get("size"), "seed": manifest.get("seed"), "image_hw": manifest.get("image_hw")},
        "config": {"k": cfg.k, "method": cfg.method, "max_lag_s": cfg.max_lag_s, "roi_size_mm": cfg.roi_size_mm,
                   "roi_offset_mm": cfg.roi_offset_mm, "settle_s": cfg.settle_s, "pump_compensation": cfg.pump_compensation,
                   "paint_tool": cfg.paint_tool, "flow": cfg.flow.method, "dis_preset": cfg.flow.dis_preset},
        "std": "population (ddof = 0) across clips",
        "overall": overall,
        "environments": envs,
        "clips": [asdict(s) for s in scores],
        "controls": [asdict(c) for c in ev.controls],
        "modes": {e: {"k": int(m.n_modes), "freqs_hz": [round(float(f), 6) for f in m.freqs_hz]} for e, m in ev.modes.items()},
        "paper_cc": PAPER_CC,
        "skipped": list(ev.skipped),
    }  # fmt: skip
    paths = {"json": out / "tables.json", "md": out / "tables.md", "run": out / "run.json"}
    paths["json"].write_text(
        json.dumps(_rounded(doc), indent=2, sort_keys=True, ensure_ascii=False) + "\n", encoding="utf-8"
    )
    md = [f"# SurgeMOD evaluation: {manifest.get('size')} dataset, seed {manifest.get('seed')}", "",
          f"Method {cfg.method}, K = {cfg.k}, lag window ±{cfg.max_lag_s:g} s, ROI {cfg.roi_size_mm:g} mm square "
          f"{cfg.roi_offset_mm:g} mm in front of the contact, tool {'painted out and ' if cfg.paint_tool else ''}masked, "
          f"pump compensation: {cfg.pump_compensation} (pumping sessions; uncompensated CC in the clip table); "
          f"{len(scores)} clips. Std: population, across clips.", "",
          render_markdown(overall, "Validation metrics (paper Table: Complete / Phantom / Ex-Vivo)")]  # fmt: skip
    for e, t in envs.items():
        md += ["", render_markdown(t, f"{ENV_LABELS.get(e, e)}: Static / Pumping × Normal / Shear")]
    md += ["", "### CC beside the paper", "", paper_comparison(overall), "", "### No-contact control", "",
           _controls_md(ev.controls), "", "### Clips", "", _clip_rows(scores)]  # fmt: skip
    if ev.skipped:
        md += ["", "Skipped: " + "; ".join(ev.skipped)]
    paths["md"].write_text("\n".join(md), encoding="utf-8")
    paths["run"].write_text(json.dumps({"wall_s": round(ev.wall_s, 2)}, indent=2) + "\n", encoding="utf-8")
    if cfg.plots:
        from surgemod.evaluation.figures import write_figures

        paths.update(write_figures(ev, out / "figures"))
    return paths


def _rounded(obj: Any) -> Any:
    """Floats rounded to 9 significant digits, so the JSON is stable and readable."""
    if isinstance(obj, float):
        return float(f"{obj:.9g}") if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _rounded(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_rounded(v) for v in obj]
    return obj
