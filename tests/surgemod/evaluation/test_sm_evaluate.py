"""`surgemod evaluate`: its pieces against hand-computed cases, and a simulated phantom dataset end to end.

The metric definitions themselves (self-score 1, lag and its sign, non-circular overlap, bounded
window, anti-aliased resampling) are tested in test_sm_metrics.py; here: what the evaluation adds.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from surgemod.clip import Clip
from surgemod.evaluation.config import EnvContext, EvaluateConfig
from surgemod.evaluation.groundtruth import CameraModel, SessionStreams, ToolGeometry, tool_masks
from surgemod.evaluation.report import (
    COMPONENTS,
    METRICS,
    environment_table,
    left_out,
    overall_table,
    render_markdown,
    summarise,
)
from surgemod.evaluation.scoring import signal_ratios
from surgemod.evaluation.segments import groups, pressure_response, pump_template, roi_box
from surgemod.flow import ArrayToolMask, FlowConfig, iter_flow
from surgemod.window import DEFAULT_MARGIN_PX


def _score(env: str, variant: str, force: str, ncc: float) -> SimpleNamespace:
    m = {"ncc": ncc, "cosine": ncc, "rmse": 1 - ncc, "mae": (1 - ncc) / 2}
    return SimpleNamespace(
        environment=env, variant=variant, force_type=force, metrics={c: dict(m) for _, c in COMPONENTS}
    )


def test_summary_uses_the_population_std() -> None:
    s = summarise([0.7, 0.8, 0.9, 1.0])
    assert s["mean"] == pytest.approx(0.85, abs=1e-6) and s["std"] == pytest.approx(
        np.sqrt(0.0125), abs=1e-6
    )  # ddof 0 (ddof 1: 0.129)
    assert (s["max"], s["min"], s["n"]) == (1.0, 0.7, 4)
    assert summarise([])["n"] == 0


def test_tables_have_the_papers_layout() -> None:
    scores = [_score("phantom", "static", "normal", 0.9), _score("phantom", "pumping", "shear", 0.7),
              _score("exvivo", "static", "shear", 0.8), _score("exvivo", "pumping", "normal", 0.6),
              _score("exvivo", "static", "normal", 1.0)]  # fmt: skip
    overall = overall_table(scores)
    assert [c["label"] for c in overall["columns"]] == ["Complete", "Phantom", "Ex-Vivo"]
    assert [c["n"] for c in overall["columns"]] == [5, 2, 3]
    assert overall["cells"]["ncc"]["norm"]["exvivo"]["mean"] == pytest.approx(0.8)
    md = render_markdown(overall, "t").splitlines()
    body = [line for line in md if line.startswith("| ") and "Statistic" not in line]
    assert (
        len(body) == len(METRICS) * len(COMPONENTS) * 2
    )  # Mean ± Std and Max – Min per metric and component
    assert (
        body[0].startswith("| **CC** | Norm | Mean ± Std | 0.800 ± 0.141")
        and "Max – Min | 1.000 – 0.600" in body[1]
    )
    per_metric = 2 * len(COMPONENTS)
    assert [b.split("|")[1].strip() for b in body[::per_metric]] == [
        "**CC**",
        "**CS**",
        "**RMSE**",
        "**MAE**",
    ]
    # per environment: Static / Pumping × Normal / Shear, only the columns present (ex-vivo has no pumping shear)
    assert [c["label"] for c in environment_table(scores, "phantom")["columns"]] == [
        "Static Normal",
        "Pumping Shear",
    ]
    assert [c["label"] for c in environment_table(scores, "exvivo")["columns"]] == [
        "Static Normal", "Static Shear", "Pumping Normal"]  # fmt: skip


def test_u_and_v_are_scored_only_where_the_projected_component_has_signal() -> None:
    """Issue 22: a push on the x = 0 line has no u; a stick-slip spike is no u either; both stay in "all clips"."""
    t = np.linspace(0, 1, 200)
    push = np.clip(np.sin(np.pi * t) * 1.2, 0, 1)
    centre = np.stack([0.01 * np.sin(37 * t), -push], axis=1)  # vertical push at x = 0: v only
    side = np.stack([0.2 * push, -push], axis=1)  # at x = 15 mm: u is a fifth of v
    spike = centre.copy()
    spike[100, 0] = -0.9  # one frame of stick-slip in u
    r = {k: signal_ratios(v) for k, v in (("centre", centre), ("side", side), ("spike", spike))}
    assert (
        r["centre"]["u"] < 0.05
        and r["side"]["u"] == pytest.approx(0.2 / np.hypot(0.2, 1.0), rel=1e-6)
        and r["side"]["v"] > 0.98
    )
    assert (
        r["spike"]["u"] > 0.1 > r["spike"]["u_range"]
    )  # the std counts the spike, the 5–95 % range does not
    scores = []
    for name, ncc_u in (("centre", 0.1), ("side", 0.9), ("spike", 0.2)):
        sc = _score("phantom", "static", "normal", 0.95)
        sc.metrics["u"] = {**sc.metrics["u"], "ncc": ncc_u}
        scores.append(SimpleNamespace(**vars(sc), clip_id=name, contact_mm=(0.0, 0.0), signal=r[name]))
    cells = overall_table(scores, 0.1)["cells"]["ncc"]
    assert cells["u"]["complete"]["n"] == 1 and cells["u"]["complete"]["mean"] == pytest.approx(0.9)
    assert cells["u_all"]["complete"]["n"] == 3 and cells["u_all"]["complete"]["mean"] == pytest.approx(0.4)
    assert cells["v"]["complete"]["n"] == 3
    gone = left_out(scores, 0.1)
    assert [(g["clip_id"], g["why"]) for g in gone["u"]] == [
        ("centre", "std"),
        ("spike", "spike"),
    ] and not gone["v"]
    assert "(n=1)" in render_markdown(overall_table(scores, 0.1), "t")


def test_pump_template_recovers_the_periodic_part() -> None:
    fps, hz = 30.0, 2.0
    t_ns = np.round(np.arange(240) / fps * 1e9).astype(np.int64)
    periodic = np.stack([np.sin(2 * np.pi * hz * t_ns / 1e9), np.cos(2 * np.pi * hz * t_ns / 1e9)], axis=1)
    push = np.zeros((240, 2))
    push[100:160, 1] = -5.0  # the contact force, away from rest
    rest = np.ones(240, bool)
    rest[90:170] = False
    tmpl = pump_template(periodic + push, t_ns, rest, pump_hz=hz, t_pump_ns=0, fps=fps)
    np.testing.assert_allclose(
        tmpl, periodic, atol=1e-9
    )  # 15 frames per period: every phase bin is seen at rest
    np.testing.assert_allclose(periodic + push - tmpl, push, atol=1e-9)


def test_the_pressure_response_follows_beats_that_vary_where_a_template_cannot() -> None:
    """Pumping with beat-to-beat jitter and breathing: the filter of the recorded pressure removes it."""
    from drivers.regulator.physiological import PhysiologicalWave

    fps = 30.0
    t_ns = np.round(5e9 + np.arange(300) / fps * 1e9).astype(np.int64)  # the clip starts 5 s into the pumping
    wave = PhysiologicalWave(seed=2)
    p_t = np.arange(0, 15.5e9, 5e6).astype(np.int64)  # the regulator's 200 Hz pressure stream
    p_bar = np.array([wave.value(t / 1e9) for t in p_t])
    alpha = 1 - np.exp(-1 / (0.08 * 200))  # the tissue follows the pressure with a 80 ms lag
    lagged = np.zeros_like(p_bar)
    for i in range(1, len(p_bar)):
        lagged[i] = lagged[i - 1] + alpha * (p_bar[i] - lagged[i - 1])
    free = np.interp(t_ns, p_t, lagged)[:, None] * np.array([[0.3, -1.0]])
    push = np.zeros((300, 2))
    push[120:200, 1] = -0.2
    rest = np.ones(300, bool)
    rest[110:210] = False
    got = pressure_response(free + push, t_ns, rest, pressure_t_ns=p_t, pressure_bar=p_bar, fps=fps)
    assert got is not None
    left = free + push - got
    assert np.abs(left - push).max() < 0.1 * 0.2  # the push is what is left, within 10 %
    tmpl = pump_template(free + push, t_ns, rest, pump_hz=2.0, t_pump_ns=0, fps=fps)
    folded = free + push - tmpl
    assert np.abs(folded - push).max() > 3 * np.abs(left - push).max()  # folding cannot follow
    assert pressure_response(free, t_ns, rest, pressure_t_ns=p_t[:1], pressure_bar=p_bar[:1], fps=fps) is None


def test_groups_split_sessions_at_each_new_contact_point() -> None:
    s = 1_000_000_000
    ev = [(0, "phase", "rest"), (2 * s, "trial", json.dumps({"point_mm": [0, 0]})), (2 * s, "phase", "approach"),
          (5 * s, "phase", "rest"), (7 * s, "trial", json.dumps({"point_mm": [0, 0]})), (10 * s, "phase", "rest"),
          (12 * s, "trial", json.dumps({"point_mm": [15, 0]})), (15 * s, "phase", "rest")]  # fmt: skip
    streams = SessionStreams(wrench_t_ns=np.array([0, 1]), force_n=np.zeros((2, 3)), arm_t_ns=np.array([0, 1]),
                             arm_pose=np.zeros((2, 6)), events=tuple(ev))  # fmt: skip
    out = groups(streams, s // 2, 30 * s, rest_s=2.0)
    # two trials at the centre form one clip from the first rest (after settling) to the next point's trial;
    # the last clip starts at the rest before its trial and ends rest_s after its final rest begins
    assert out == [((0.0, 0.0), s // 2, 12 * s), ((15.0, 0.0), 10 * s, 17 * s)]


def _down_camera(hw=(120, 160)) -> CameraModel:
    """A camera 20 cm above the origin looking straight down (image x = world x, image down = world −y)."""
    t = np.eye(4)
    t[:3, :3] = np.diag([1.0, -1.0, -1.0])
    t[:3, 3] = (0.0, -0.02, 0.2)
    k = np.array([[150.0, 0, (hw[1] - 1) / 2], [0, 150.0, (hw[0] - 1) / 2], [0, 0, 1]])
    return CameraModel(camera_matrix=k, dist_coeffs=np.zeros(0), T_base_cam=t, image_size=(hw[1], hw[0]))


def test_tool_mask_roi_and_painting() -> None:
    cam, hw = _down_camera(), (120, 160)
    tool = ToolGeometry()
    flange = np.array(
        [[0.0, 0.0, 180.0, 0.0, 0.0, 0.0]]
    )  # mm: tip 25 mm above the base origin, 17.5 cm below the camera
    streams = SessionStreams(wrench_t_ns=np.array([0, 10]), force_n=np.zeros((2, 3)), arm_t_ns=np.array([0, 10]),
                             arm_pose=np.repeat(flange, 2, axis=0))  # fmt: skip
    m = tool_masks(streams, np.array([0, 5]), cam, tool, hw=hw)
    tip = cam.project(np.array([[0.0, 0.0, 0.025]]))[0]
    assert m.shape == (2, *hw) and m[0, int(round(tip[1])), int(round(tip[0]))]
    r_px = 150.0 * 0.005 / 0.175  # the tool's radius at the tip's depth, ≈ 4.3 px
    row, col = int(round(tip[1])), int(round(tip[0]))
    assert m[0, row, col - int(r_px) + 1] and m[0, row, col + int(r_px) - 1]  # at least the tip's width
    assert not m[0, 5, 5]
    env = EnvContext(name="e", bundle=None, camera=cam, mask=np.ones(hw, bool), surface_z_m=0.025, tool=tool)
    x, y, w, h = roi_box(env, (0.0, 0.0), EvaluateConfig(roi_offset_mm=10.0, roi_size_mm=8.0))
    assert (
        y > tip[1] and abs(x + (w - 1) / 2 - tip[0]) <= 1
    )  # towards the camera (−y world = down in this image)
    assert w == pytest.approx(150 * 0.008 / 0.175, abs=1.5) and not m[0, y : y + h, x : x + w].any()
    # the estimator paints the tool with the reference frame's pixels: still tissue then shows no flow at all
    rng = np.random.default_rng(0)
    tissue = cv2.GaussianBlur(rng.integers(0, 255, (*hw, 3), dtype=np.uint8), (0, 0), 1.5)
    frames = np.stack([tissue, tissue])
    frames[1][m[1]] = rng.integers(0, 255, (int(m[1].sum()), 3), dtype=np.uint8)  # the tool came in
    clip, tool = Clip.from_array(frames, fps=30.0), ArrayToolMask(masks=m)
    painted = list(iter_flow(clip, config=FlowConfig(paint_tool=True, tool_dilate_px=0), tool_mask=tool))[1]
    dragged = list(iter_flow(clip, config=FlowConfig(paint_tool=False, tool_dilate_px=0), tool_mask=tool))[1]
    assert np.abs(painted.flow).max() == 0.0 and np.abs(dragged.flow[~m[1]]).max() > 0.1
    np.testing.assert_array_equal(painted.frame, frames[1])  # the frame handed on is the recorded one


# --------------------------------------------------------------------------- a simulated dataset end to end


@pytest.mark.slow
def test_phantom_pokes_correlate_with_the_ft_sensor(evaluation) -> None:
    """Modes from the natural-motion clip, then pokes, on realistic footage (the dataset default: noise, a
    swaying camera, glints, beats that vary): CC of the norm >= 0.85 and every clip >= 0.80 in v (issue 15's
    goals), and above the naive baseline, the ROI's mean flow, measured in the same run (issue 15's margin of
    0.15 is a paper-size figure: bench/bench_realism.py; these 5 s sessions give the camera less time to drift)."""
    by = {s.clip_id: s for s in evaluation.scores}
    assert set(by) == {"phantom_01_force_scale_static", "phantom_02_breathing_noise_pumping"}
    for s in by.values():
        m, naive = s.metrics, s.baseline
        print(f"{s.clip_id}: CC norm {m['norm']['ncc']:.3f} (lag {m['norm']['lag_s']:+.2f} s), "
              f"u {m['u']['ncc']:.3f}, v {m['v']['ncc']:.3f}; baseline norm {naive['norm']['ncc']:.3f}")  # fmt: skip
        assert m["norm"]["ncc"] >= 0.85 and abs(m["norm"]["lag_s"]) <= 1.0
        assert m["v"]["ncc"] >= 0.80  # a normal push is mostly vertical in this view; u is near noise at the centre
        assert m["norm"]["ncc"] >= naive["norm"]["ncc"] + 0.05  # the camera's sway is not force
    pumped = by["phantom_02_breathing_noise_pumping"]
    assert (
        pumped.metrics_raw is not None and pumped.metrics_raw["norm"]["ncc"] < pumped.metrics["norm"]["ncc"]
    )
    (control,) = evaluation.controls
    assert control.std_ratio is not None and control.std_ratio < 0.05  # no contact: the estimate stays flat


def test_the_naive_baseline_is_scored_beside_the_estimate(evaluation) -> None:
    """Every clip carries the ROI-mean-flow baseline's metrics; the report's baseline table counts them."""
    doc = json.loads((evaluation.out_dir / "tables.json").read_text())
    for s in evaluation.scores:
        assert s.baseline is not None and set(s.baseline) == {"norm", "u", "v"}
        assert -1.0 <= s.baseline["norm"]["ncc"] <= 1.0
    cell = doc["baseline"]["cells"]["norm"]["complete"]
    assert cell["estimate"]["n"] == cell["baseline"]["n"] == len(evaluation.scores)
    assert cell["baseline"]["mean"] == pytest.approx(np.mean([s.baseline["norm"]["ncc"] for s in evaluation.scores]), abs=1e-6)
    assert 0 <= cell["wins"] <= len(evaluation.scores)
    assert "CC beside the naive baseline" in (evaluation.out_dir / "tables.md").read_text()
    # and in every environment × condition cell, with the margin
    cells = {(r["environment"], r["variant"], r["force_type"]): r for r in doc["baseline_cells"]}
    assert set(cells) == {("phantom", "static", "normal"), ("phantom", "pumping", "normal")}
    for (env, variant, force), row in cells.items():
        (s,) = [s for s in evaluation.scores if (s.environment, s.variant, s.force_type) == (env, variant, force)]
        assert row["margin"] == pytest.approx(s.metrics["norm"]["ncc"] - s.baseline["norm"]["ncc"], abs=1e-5)
    assert "| Phantom | Static Normal | 1 |" in (evaluation.out_dir / "tables.md").read_text()


@pytest.mark.slow
def test_report_files_and_figures(evaluation) -> None:
    out = evaluation.out_dir
    md = (out / "tables.md").read_text()
    assert "| **CC** | Norm | Mean ± Std |" in md and "Complete (n=2)" in md and "Phantom (n=2)" in md
    assert "Static Normal (n=1)" in md and "Pumping Normal (n=1)" in md and "0.832 ± 0.068" in md
    figures = {p.name for p in (out / "figures").iterdir()}
    assert {"comparison_phantom_01_force_scale_static.png", "spectrum_mean.png", "textures_phantom.png",
            "control_phantom_control_static.png"} <= figures  # fmt: skip
    assert (out / "modes_phantom.npz").is_file() and (
        out / "series" / "phantom_01_force_scale_static.csv"
    ).is_file()


@pytest.mark.slow
@pytest.mark.subprocess
def test_cli_evaluate_twice_gives_identical_numbers(phantom_dataset, evaluation, tmp_path, capsys) -> None:
    from surgemod import cli

    assert (
        cli.main(
            ["evaluate", str(phantom_dataset), "--out", str(tmp_path / "again"), "--no-plots", "--quiet"]
        )
        == 0
    )
    assert "### Validation metrics" in capsys.readouterr().out
    first = (evaluation.out_dir / "tables.json").read_bytes()
    assert (tmp_path / "again" / "tables.json").read_bytes() == first
    assert json.loads(first)["config"]["pump_compensation"] == "pressure"
    assert json.loads(first)["config"]["flow_window_px"] == DEFAULT_MARGIN_PX  # the report says where the flow ran


def test_cli_evaluate_without_a_dataset_is_one_line_exit_2(tmp_path, capsys) -> None:
    from surgemod import cli

    assert cli.main(["evaluate", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "manifest" in err[0]


def test_a_session_with_a_calibration_gets_its_tool_mask_from_the_arm_pose(phantom_dataset) -> None:
    """`surgemod estimate` on a session carrying a calibration bundle and /arm/state masks the tool's capsule."""
    import argparse

    from surgemod.cli import _tool_mask
    from surgemod.clip import load_clip
    from surgemod.robust import InstrumentMask
    from surgemod.tool_pose import PoseToolMask, session_pose_tool_mask

    path = phantom_dataset / "phantom" / "phantom_01_force_scale_static.mcap"
    if not path.is_file():  # a flat dataset folder
        path = phantom_dataset / "phantom_01_force_scale_static.mcap"
    clip = load_clip(path)
    args = argparse.Namespace(input=str(path), tool_mask_video=None, tool_colour=None, no_tool_detect=False)
    mask = _tool_mask(args, clip)
    assert isinstance(mask, PoseToolMask) and isinstance(mask.also, InstrumentMask)
    pose_only = session_pose_tool_mask(path, clip.t_ns)
    appearance = InstrumentMask(dilate_px=0)
    for i in (0, clip.n_frames // 2, clip.n_frames - 1):
        frame = next(iter(clip.slice(i, i + 1).iter_frames()))
        p, a = pose_only(i, frame), appearance(i, frame)
        assert (p & a).sum() >= 0.9 * a.sum() > 0  # the grey shaft seen is inside the drawn capsule
        assert (p & a).sum() / (p | a).sum() >= 0.75
        assert np.array_equal(mask(i, frame), p | InstrumentMask()(i, frame))
    video = argparse.Namespace(input="clip.mp4", tool_mask_video=None, tool_colour=None, no_tool_detect=False)
    assert type(_tool_mask(video, clip)) is InstrumentMask  # plain video: appearance only


@pytest.mark.slow
def test_rgbd_evaluation_scores_n_and_norm3_beside_the_rgb_only_norm(phantom_dataset, evaluation, tmp_path) -> None:
    """The same sessions (recorded with depth, the dataset default) with RGB-D modes: every clip gains n and norm3,
    scored against the sensor projected along the camera ray; the tables gain their rows. A normal push seen from
    above is mostly along the ray, so n must follow the sensor's n (issue 16)."""
    from rig.session.reader import SessionReader
    from surgemod.evaluation.config import EvaluateConfig
    from surgemod.evaluation.evaluate import evaluate_dataset

    sessions = sorted(phantom_dataset.rglob("*.mcap"))
    assert len(sessions) == 4
    for path in sessions:
        r = SessionReader(path)  # every dataset session carries depth, frame for frame with colour
        assert np.array_equal(r.frame_times("/camera/depth")[0], r.frame_times("/camera/color")[0]), path
    rgbd = evaluate_dataset(phantom_dataset, tmp_path / "report", config=EvaluateConfig(depth=True, plots=False, only="phantom_0*"),
                            log=lambda line: None)  # fmt: skip
    assert all(m.has_depth for m in rgbd.modes.values()) and not any(m.has_depth for m in evaluation.modes.values())
    rgb = {s.clip_id: s for s in evaluation.scores}
    for s in rgbd.scores:
        m = s.metrics
        print(f"{s.clip_id}: RGB-D CC n {m['n']['ncc']:.3f} (lag {m['n']['lag_s']:+.2f}), norm3 {m['norm3']['ncc']:.3f}, "
              f"norm {m['norm']['ncc']:.3f}; RGB-only norm {rgb[s.clip_id].metrics['norm']['ncc']:.3f}")  # fmt: skip
        assert {"n", "norm3"} <= set(m) and set(s.baseline) == {"norm", "u", "v"}
        assert m["n"]["ncc"] >= 0.85 and abs(m["n"]["lag_s"]) <= 0.5
        series = (tmp_path / "report" / s.series).read_text().splitlines()
        assert series[0].endswith(",pred_n,sensor_n")
        sensor_n = np.array([float(line.split(",")[-1]) for line in series[1:]])
        assert np.nanmax(sensor_n) > 5 * abs(np.nanmin(sensor_n))  # the push is into the tissue: n > 0
    md = (tmp_path / "report" / "tables.md").read_text()
    assert "| n (into the tissue) |" in md and "| Norm3 (u, v, n) |" in md
    doc = json.loads((tmp_path / "report" / "tables.json").read_text())
    # n's own unit, calibrated once on the environment's first static normal poke, before norm3
    assert doc["normal_gain"]["phantom"]["clip"] == "phantom_01_force_scale_static" and doc["normal_gain"]["phantom"]["gain"] > 0
    assert "g = " in md and all("norm3_raw" in s.metrics for s in rgbd.scores)
    assert doc["overall"]["cells"]["ncc"]["n"]["complete"]["n"] == len(rgbd.scores)
    rgb_doc = json.loads((evaluation.out_dir / "tables.json").read_text())
    assert "n" not in rgb_doc["overall"]["cells"]["ncc"] and "| n (into" not in (evaluation.out_dir / "tables.md").read_text()
    from surgemod.evaluation.figures import write_figures

    figures = write_figures(rgbd, tmp_path / "figures")  # n against the sensor's, beside each clip's norm
    assert {f"comparison_{Path(s.series).stem}_n" for s in rgbd.scores} <= set(figures)
    assert all(figures[f"comparison_{Path(s.series).stem}_n"].stat().st_size > 1000 for s in rgbd.scores)
