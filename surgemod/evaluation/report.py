"""The paper's tables and figures from an :class:`surgemod.evaluation.evaluate.Evaluation`.

Tables (``tables.md`` and ``tables.json``), as in the paper's §Results:

* **overall**: rows CC / CS / RMSE / MAE × Norm / u / v × (Mean ± Std, Max – Min); columns
  Complete and one per environment (Phantom, Ex-Vivo);
* **per environment**: the same rows; columns Static / Pumping × Normal / Shear (only the columns
  the dataset has, as the paper's ex-vivo table has no pumping shear).

**u and v where they exist.** A component is scored only over the clips whose projected sensor
component has signal: its std at least ``signal_fraction`` (EvaluateConfig, default 0.1) of the
projected norm's std, and its 5–95 % range that fraction of the norm's range too (so that a
one-frame stick-slip spike does not count as signal). A vertical push on the x = 0 line projects
onto v only (the camera looks along y), so its u is sensor noise against estimator noise, and
averaging those clips into "u" hid what the estimator does where u exists. The rows "u (→), all clips" and "v (↑), all clips"
keep the paper's convention (every clip) beside them, and a "left out" table names each clip left
out of u or v and its std ratio.

**Beside a naive baseline.** Every clip is also scored for the mean flow in its ROI (no modes, no
solve; pump-compensated the same way), in the same run: the "baseline" table gives both CCs per
component and column and how many clips the estimate wins, so that no figure of the estimator is
read without what plain optical flow would have scored.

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
    "baseline_table",
    "environment_table",
    "has_signal",
    "left_out",
    "overall_table",
    "paper_comparison",
    "render_markdown",
    "summarise",
    "write_report",
]

#: (row label, ForceMetrics field)
METRICS: tuple[tuple[str, str], ...] = (("CC", "ncc"), ("CS", "cosine"), ("RMSE", "rmse"), ("MAE", "mae"))
#: (row label, component key); u and v over the clips where the projected component has signal,
#: the "_all" rows over every clip (the paper's convention)
COMPONENTS: tuple[tuple[str, str], ...] = (("Norm", "norm"), ("u (→)", "u"), ("v (↑)", "v"),
                                           ("u (→), all clips", "u_all"), ("v (↑), all clips", "v_all"))  # fmt: skip
#: the rows an RGB-D evaluation adds: n (along the camera ray, into the tissue) and |(u, v, n)|
DEPTH_COMPONENTS: tuple[tuple[str, str], ...] = (("n (into the tissue)", "n"), ("Norm3 (u, v, n)", "norm3"))
_LABELS = {comp: label for label, comp in COMPONENTS + DEPTH_COMPONENTS}


def components_of(scores: Sequence[Any]) -> tuple[tuple[str, str], ...]:
    """The table rows of these clips: :data:`COMPONENTS`, plus :data:`DEPTH_COMPONENTS` when every clip has n."""
    rgbd = bool(scores) and all("n" in s.metrics for s in scores)
    return COMPONENTS + (DEPTH_COMPONENTS if rgbd else ())
#: default share of the projected norm's std a component needs to be scored (EvaluateConfig.signal_fraction)
SIGNAL_FRACTION = 0.1
ENV_LABELS = {"phantom": "Phantom", "exvivo": "Ex-Vivo", "inclusion": "Inclusion"}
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


def has_signal(score: Any, comp: str, fraction: float = SIGNAL_FRACTION) -> bool:
    """True when the clip's projected sensor ``comp`` ("u" or "v") has std and 5–95 % range at least
    ``fraction`` × the norm's (:func:`surgemod.evaluation.scoring.signal_ratios`).

    Other components (norm, the "_all" rows) always count; a score without ``signal`` ratios too.
    """
    return _why_out(score, comp, fraction) is None


def _why_out(score: Any, comp: str, fraction: float) -> str | None:
    """Why ``comp`` of this clip is left out ("std", "spike"), or None when it is scored."""
    ratios = getattr(score, "signal", None)
    if comp not in ("u", "v") or not ratios:
        return None
    if float(ratios.get(comp, 0.0)) < fraction:
        return "std"
    if float(ratios.get(f"{comp}_range", ratios.get(comp, 0.0))) < fraction:
        return "spike"
    return None


def _table(columns: list[tuple[str, str, list[Any]]], fraction: float = SIGNAL_FRACTION) -> dict[str, Any]:
    """{"columns": [{key, label, n}], "cells": {metric: {component: {column key: summary}}}}; summaries hold n."""
    cells: dict[str, dict[str, dict[str, Any]]] = {}
    everyone = [s for _, _, group in columns for s in group]
    for _, field in METRICS:
        cells[field] = {}
        for _, comp in components_of(everyone):
            key_m = comp.removesuffix("_all")
            cells[field][comp] = {
                key: summarise([s.metrics[key_m][field] for s in group if has_signal(s, comp, fraction)])
                for key, _, group in columns
            }
    return {"columns": [{"key": k, "label": lab, "n": len(g)} for k, lab, g in columns], "cells": cells,
            "signal_fraction": fraction}  # fmt: skip


def left_out(scores: Sequence[Any], fraction: float = SIGNAL_FRACTION) -> dict[str, list[dict[str, Any]]]:
    """Per component (u, v): the clips left out of its rows, with the std ratio that put them out."""
    out: dict[str, list[dict[str, Any]]] = {}
    for comp in ("u", "v"):
        out[comp] = [
            {"clip_id": s.clip_id, "environment": s.environment, "contact_mm": list(s.contact_mm),
             "why": _why_out(s, comp, fraction), "std_ratio": round(float(s.signal[comp]), 6),
             "range_ratio": round(float(s.signal.get(f"{comp}_range", s.signal[comp])), 6), "ncc": s.metrics[comp]["ncc"]}
            for s in scores if not has_signal(s, comp, fraction)
        ]  # fmt: skip
    return out


def overall_table(scores: Sequence[Any], fraction: float = SIGNAL_FRACTION) -> dict[str, Any]:
    """Complete + one column per environment (paper Table "metrics")."""
    envs = sorted(
        {s.environment for s in scores},
        key=lambda e: (list(ENV_LABELS).index(e) if e in ENV_LABELS else 99, e),
    )
    cols = [("complete", "Complete", list(scores))]
    cols += [(e, ENV_LABELS.get(e, e), [s for s in scores if s.environment == e]) for e in envs]
    return _table(cols, fraction)


def environment_table(
    scores: Sequence[Any], environment: str, fraction: float = SIGNAL_FRACTION
) -> dict[str, Any]:
    """Static / Pumping × Normal / Shear columns of one environment (paper Tables "phantom", "ex-vivo")."""
    mine = [s for s in scores if s.environment == environment]
    cols = []
    for variant, force in CONDITIONS:
        group = [s for s in mine if s.variant == variant and s.force_type == force]
        if group:
            cols.append((f"{variant}_{force}", f"{variant.title()} {force.title()}", group))
    return _table(cols, fraction)


def _fmt(x: float | None, nd: int = 3) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def render_markdown(table: dict[str, Any], title: str) -> str:
    """One table in the paper's layout: metric | component | statistic | one column per group."""
    cols = table["columns"]
    head = (
        "| Metric | Component | Statistic | " + " | ".join(f"{c['label']} (n={c['n']})" for c in cols) + " |"
    )
    lines = [f"### {title}", "", head, "|" + "---|" * (3 + len(cols))]
    frac = table.get("signal_fraction", SIGNAL_FRACTION)
    for mlab, field in METRICS:
        for i, comp in enumerate(table["cells"][field]):
            clab, row = _LABELS[comp], table["cells"][field][comp]
            ms = [f"{_fmt(row[c['key']]['mean'])} ± {_fmt(row[c['key']]['std'])}"
                  + ("" if row[c["key"]]["n"] == c["n"] else f" (n={row[c['key']]['n']})") for c in cols]  # fmt: skip
            mm = [f"{_fmt(row[c['key']]['max'])} – {_fmt(row[c['key']]['min'])}" for c in cols]
            lines.append(
                f"| {'**' + mlab + '**' if i == 0 else ''} | {clab} | Mean ± Std | " + " | ".join(ms) + " |"
            )
            lines.append("|  |  | Max – Min | " + " | ".join(mm) + " |")
    lines += ["", f"u (→), v (↑): clips whose projected component's std and 5–95 % range are at least {frac:g} × the projected "
              "norm's; (n=…) where that is fewer than the column's clips. \"all clips\": every clip, as the paper."]  # fmt: skip
    return "\n".join(lines) + "\n"


def _clip_rows(scores: Sequence[Any]) -> str:
    lines = ["| Clip | Env | Experiment | Condition | Contact mm | Frames | CC norm | lag s | CC u (lag s) | u/norm std | "
             "CC v (lag s) | v/norm std | CS norm | RMSE norm | MAE norm | CC norm, no pump comp. | baseline CC norm / u / v |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for s in scores:
        m = s.metrics
        sig = getattr(s, "signal", None) or {}
        ratio = {c: f"{sig[c]:.2f}" if c in sig else "–" for c in ("u", "v")}
        lines.append(f"| {s.clip_id} | {s.environment} | {s.experiment} | {s.variant} {s.force_type} | "
                     f"({s.contact_mm[0]:g}, {s.contact_mm[1]:g}) | {s.n_frames} | "
                     f"{m['norm']['ncc']:.3f} | {m['norm']['lag_s']:+.2f} | {m['u']['ncc']:.3f} ({m['u']['lag_s']:+.2f}) | "
                     f"{ratio['u']} | {m['v']['ncc']:.3f} ({m['v']['lag_s']:+.2f}) | {ratio['v']} | "
                     f"{m['norm']['cosine']:.3f} | {m['norm']['rmse']:.3f} | {m['norm']['mae']:.3f} | "
                     f"{'–' if s.metrics_raw is None else format(s.metrics_raw['norm']['ncc'], '.3f')} | "
                     f"{_naive(s)} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def _naive(score: Any) -> str:
    b = getattr(score, "baseline", None)
    return "–" if not b else " / ".join(f"{b[c]['ncc']:.3f}" for c in ("norm", "u", "v"))


def paper_comparison(overall: dict[str, Any]) -> str:
    """Markdown: our CC (mean ± std) beside the paper's, per column of the overall table."""
    lines = ["| CC (mean ± std) | " + " | ".join(f"{c['label']} ours | paper" for c in overall["columns"]) + " |",
             "|---|" + "---|---|" * len(overall["columns"])]  # fmt: skip
    for comp in overall["cells"]["ncc"]:
        clab, cells = _LABELS[comp], []
        for c in overall["columns"]:
            s = overall["cells"]["ncc"][comp][c["key"]]
            p = PAPER_CC.get(c["key"], {}).get(comp.removesuffix("_all"))
            cells.append(
                f"{_fmt(s['mean'])} ± {_fmt(s['std'])} | " + (f"{p[0]:.3f} ± {p[1]:.3f}" if p else "–")
            )
        lines.append(f"| {clab} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def baseline_table(scores: Sequence[Any], fraction: float = SIGNAL_FRACTION) -> dict[str, Any]:
    """CC of the estimate beside the naive baseline (the mean flow in the ROI), per overall column.

    Component → column → {"estimate", "baseline"}: summaries over the clips both were scored on, and
    "wins": how many of those clips the estimate's CC is above the baseline's.
    """
    cols = overall_table(scores, fraction)["columns"]
    groups = {c["key"]: [s for s in scores if c["key"] in ("complete", s.environment)] for c in cols}
    out: dict[str, Any] = {"columns": cols, "cells": {}}
    for _, comp in COMPONENTS:  # the baseline is 2D flow: it has no n
        key = comp.removesuffix("_all")
        out["cells"][comp] = {}
        for k, group in groups.items():
            both = [s for s in group if getattr(s, "baseline", None) and has_signal(s, comp, fraction)]
            est = [s.metrics[key]["ncc"] for s in both]
            naive = [s.baseline[key]["ncc"] for s in both]
            out["cells"][comp][k] = {"estimate": summarise(est), "baseline": summarise(naive),
                                     "wins": int(sum(e > b for e, b in zip(est, naive, strict=True)))}  # fmt: skip
    return out


def _baseline_md(table: dict[str, Any]) -> str:
    cols = table["columns"]
    lines = ["CC of the estimate and of the naive baseline (the mean flow in the ROI, pump-compensated the same "
             "way, scored in the same run); wins: clips where the estimate's CC is the higher.", "",
             "| CC (mean ± std) | " + " | ".join(f"{c['label']} estimate | baseline | wins" for c in cols) + " |",
             "|---|" + "---|---|---|" * len(cols)]  # fmt: skip
    for clab, comp in COMPONENTS:
        cells = []
        for c in cols:
            cell = table["cells"][comp][c["key"]]
            e, b = cell["estimate"], cell["baseline"]
            cells.append(f"{_fmt(e['mean'])} ± {_fmt(e['std'])} | {_fmt(b['mean'])} ± {_fmt(b['std'])} | "
                         f"{cell['wins']}/{e['n']}")  # fmt: skip
        lines.append(f"| {clab} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def baseline_cells(scores: Sequence[Any]) -> list[dict[str, Any]]:
    """CC of the norm beside the naive baseline in every environment × condition cell, with the margin.

    One row per cell: environment, variant, force type, the estimate's and the baseline's summaries over
    the clips both were scored on, ``margin`` (difference of the means) and ``wins`` (clips where the
    estimate's CC is the higher).
    """
    rows = []
    for env in sorted({s.environment for s in scores}, key=lambda e: (list(ENV_LABELS).index(e) if e in ENV_LABELS else 99, e)):
        for variant, force in CONDITIONS:
            both = [s for s in scores if (s.environment, s.variant, s.force_type) == (env, variant, force)
                    and getattr(s, "baseline", None)]  # fmt: skip
            if not both:
                continue
            est, naive = summarise([s.metrics["norm"]["ncc"] for s in both]), summarise([s.baseline["norm"]["ncc"] for s in both])
            rows.append({"environment": env, "variant": variant, "force_type": force, "estimate": est, "baseline": naive,
                         "margin": round(float(est["mean"]) - float(naive["mean"]), 6),
                         "wins": int(sum(s.metrics["norm"]["ncc"] > s.baseline["norm"]["ncc"] for s in both))})  # fmt: skip
    return rows


def _baseline_cells_md(rows: list[dict[str, Any]]) -> str:
    lines = ["| Environment | Condition | Clips | CC norm, estimate | CC norm, baseline | margin | wins |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        e, b = r["estimate"], r["baseline"]
        lines.append(f"| {ENV_LABELS.get(r['environment'], r['environment'])} | {r['variant'].title()} {r['force_type'].title()} | "
                     f"{e['n']} | {_fmt(e['mean'])} ± {_fmt(e['std'])} | {_fmt(b['mean'])} ± {_fmt(b['std'])} | "
                     f"{r['margin']:+.3f} | {r['wins']}/{e['n']} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def _left_out_md(scores: Sequence[Any], fraction: float) -> str:
    """Markdown: how many clips each of u and v leaves out, why, and which."""
    gone = left_out(scores, fraction)
    lines = [f"A component is left out of a clip's u or v rows when the projected sensor component's std is below "
             f"{fraction:g} × the projected norm's (\"std\": there is no such force to see, e.g. a vertical push on "
             "the x = 0 line projects onto v only), or when its std passes but its 5–95 % range is below that "
             "fraction of the norm's (\"spike\": a few frames of stick-slip). Their CC is in the clip table and in "
             "the \"all clips\" rows.", "",
             "| Component | Left out | Of | Clips (why, std ratio, range ratio, CC) |", "|---|---|---|---|"]  # fmt: skip
    for comp, rows in gone.items():
        names = ", ".join(f"{r['clip_id']} ({r['why']}, {r['std_ratio']:.2f}, {r['range_ratio']:.2f}, {r['ncc']:.2f})"
                          for r in rows) or "–"  # fmt: skip
        lines.append(f"| {comp} | {len(rows)} | {len(scores)} | {names} |")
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
    cfg = ev.config
    frac = float(getattr(cfg, "signal_fraction", SIGNAL_FRACTION))
    overall = overall_table(scores, frac)
    envs = {c["key"]: environment_table(scores, c["key"], frac) for c in overall["columns"][1:]}
    doc = {
        "format": "surgemod-evaluation",
        "version": 1,
        "dataset": {"size": manifest.get("size"), "seed": manifest.get("seed"), "image_hw": manifest.get("image_hw")},
        "config": {"k": cfg.k, "method": cfg.method, "max_lag_s": cfg.max_lag_s, "roi_size_mm": cfg.roi_size_mm,
                   "roi_offset_mm": cfg.roi_offset_mm, "settle_s": cfg.settle_s, "pump_compensation": cfg.pump_compensation,
                   "paint_tool": cfg.paint_tool, "flow": cfg.flow.method, "dis_preset": cfg.flow.dis_preset,
                   "flow_window_px": cfg.flow.window_margin_px, "fb_coarser": cfg.flow.fb_coarser,
                   "residual": cfg.residual, "signal_fraction": frac, "depth": cfg.depth,
                   "depth_roi_scale": cfg.depth_roi_scale if cfg.depth else None, "robust": asdict(cfg.robust)},
        "std": "population (ddof = 0) across clips",
        "overall": overall,
        "environments": envs,
        "clips": [asdict(s) for s in scores],
        "controls": [asdict(c) for c in ev.controls],
        "left_out": left_out(scores, frac),
        "baseline": baseline_table(scores, frac),
        "baseline_cells": baseline_cells(scores),
        "modes": {e: {"k": int(m.n_modes), "freqs_hz": [round(float(f), 6) for f in m.freqs_hz]} for e, m in ev.modes.items()},
        "paper_cc": PAPER_CC,
        "skipped": list(ev.skipped),
        "normal_gain": dict(getattr(ev, "normal_gains", {}) or {}),
    }  # fmt: skip
    paths = {"json": out / "tables.json", "md": out / "tables.md", "run": out / "run.json"}
    paths["json"].write_text(
        json.dumps(_rounded(doc), indent=2, sort_keys=True, ensure_ascii=False) + "\n", encoding="utf-8"
    )
    md = [f"# SurgeMOD evaluation: {manifest.get('size')} dataset, seed {manifest.get('seed')}", "",
          f"Method {cfg.method}, K = {cfg.k}, lag window ±{cfg.max_lag_s:g} s, ROI {cfg.roi_size_mm:g} mm square "
          f"{cfg.roi_offset_mm:g} mm in front of the contact, tool {'painted out and ' if cfg.paint_tool else ''}masked, "
          f"pump compensation: {cfg.pump_compensation} (pumping sessions; uncompensated CC in the clip table); "
          f"residual compliance ρ = {cfg.residual:g} (surgemod.solve); u and v over the clips where the projected "
          f"component's std and 5–95 % range are at least {frac:g} × the norm's; "
          f"{len(scores)} clips. Std: population, across clips.", "",
          render_markdown(overall, "Validation metrics (paper Table: Complete / Phantom / Ex-Vivo)")]  # fmt: skip
    if doc["normal_gain"]:
        md += ["", "RGB-D: n (the force along the camera ray, into the tissue) has its own arbitrary unit; norm3 is "
               "|(u, v, g·n)| with g fitted once per environment on one clip (surgemod.evaluation.normal_gain): "
               + "; ".join(f"{ENV_LABELS.get(e, e)} g = {v['gain']:.4g} ({v['clip']})" for e, v in doc["normal_gain"].items())
               + f". n is solved from the depth change of a region {cfg.depth_roi_scale:g}× the ROI's size about its "
               "centre (surgemod.solve). The clip metrics keep the unit-weight figure as norm3_raw."]  # fmt: skip
    for e, t in envs.items():
        md += ["", render_markdown(t, f"{ENV_LABELS.get(e, e)}: Static / Pumping × Normal / Shear")]
    md += ["", "### CC beside the paper", "", paper_comparison(overall), "",
           "### CC beside the naive baseline (mean flow in the ROI)", "", _baseline_md(doc["baseline"]), "",
           "In every environment × condition cell:", "", _baseline_cells_md(doc["baseline_cells"]), "",
           "### u and v: clips left out", "",
           _left_out_md(scores, frac), "", "### No-contact control", "",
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
