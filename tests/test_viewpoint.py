"""Viewpoint-change measurement, the viewpoint test frames and the per-bin recall."""

import json

import numpy as np
import pytest

from splatloc_eval.evaluate import score_viewpoints
from splatloc_eval.metrics import view_bins
from splatloc_rt.camera import Camera
from splatloc_rt.geometry import look_at
from splatloc_train.synth import build
from splatloc_train.synth.coverage import ViewChangeMeter
from splatloc_train.synth.raycast import make_quads
from splatloc_train.synth.trajectory import TrajectoryConfig, make_trajectory

CAM = Camera(100.0, 100.0, 39.5, 29.5, 80, 60)
inf = np.inf
UP = np.array([0.0, -1.0, 0.0])  # world y down, so look_at keeps OpenCV-like axes
WALL = make_quads([-50.0, -50.0, 5.0], [100.0, 0.0, 0.0], [0.0, 100.0, 0.0])
"""The plane z = 5, facing the cameras at z < 5."""


def pose_at(eye, target=(0.0, 0.0, 5.0)):
    return look_at(np.asarray(eye, float), np.asarray(target, float), UP)


def test_a_frontal_view_twice_as_close_is_a_2x_scale_change():
    meter = ViewChangeMeter(WALL, CAM, pose_at([0, 0, 1])[None], width=80)
    cov, _, scale_log2, angle = meter.measure(pose_at([0, 0, 3]))
    assert cov == pytest.approx(1.0)
    assert scale_log2 == pytest.approx(1.0, abs=0.02)  # 4 m vs 2 m: closer by 2x
    # 0 at the centre; off-axis points are seen from 2 m and 4 m at other angles
    assert angle < 10.0
    # a training footprint 1.9x the query's is resolved (<= 2x) ...
    assert meter.measure(pose_at([0, 0, 2.9]))[1] > 0.95
    # ... 2.5x closer is not, and a farther view is always resolved
    assert meter.measure(pose_at([0, 0, 3.4]))[1] == 0.0
    farther = ViewChangeMeter(WALL, CAM, pose_at([0, 0, 3])[None], width=80)
    c2, r2, s2, _ = farther.measure(pose_at([0, 0, 1]))
    assert s2 == pytest.approx(-1.0, abs=0.02) and r2 == pytest.approx(c2)


def test_an_oblique_view_measures_angle_and_foreshortened_footprint():
    meter = ViewChangeMeter(WALL, CAM, pose_at([0, 0, 3])[None], width=80)
    a = np.radians(30)
    _, _, scale_log2, angle = meter.measure(
        pose_at([2 * np.sin(a), 0, 5 - 2 * np.cos(a)])
    )
    assert angle == pytest.approx(30.0, abs=2.0)
    # same distance, but up to 1 / cos(30) coarser per pixel: slightly farther
    assert np.log2(np.cos(a)) - 0.02 < scale_log2 < -0.03


def test_a_view_the_training_never_saw_has_no_coverage():
    meter = ViewChangeMeter(WALL, CAM, pose_at([0, 0, 1])[None], width=80)
    # looks at a far-off part of the wall, outside the training view
    assert meter.measure(pose_at([20, 0, 3], [20, 0, 5]))[0] == 0.0


def test_viewpoint_frames_keep_the_training_frames_and_spread_over_bins():
    vp = build("tiny", 0, overlap="viewpoint")
    ref = build("tiny", 0)
    np.testing.assert_array_equal(vp.splits["train"].T_wc, ref.splits["train"].T_wc)
    n = len(vp.splits["test"])
    m = vp.meta
    for k in ("test_coverage", "test_resolved", "test_scale_log2", "test_angle_deg"):
        assert len(m[k]) == n
    scale = np.array(m["test_scale_log2"], float)
    angle = np.array(m["test_angle_deg"], float)
    assert (np.exp2(scale) >= 2).sum() >= 3  # close-ups
    assert (angle >= 15).sum() >= n // 3  # oblique views
    assert min(m["test_coverage"]) >= 0.5
    # a path-following test split of the same scene stays near the training views
    assert np.median(np.abs(ref.meta["test_scale_log2"])) < np.median(np.abs(scale))


def test_viewpoint_is_not_a_path_mode():
    ref = build("tiny", 0, with_coverage=False)
    with pytest.raises(ValueError, match="viewpoint_poses"):
        make_trajectory(
            ref.scene.plan,
            TrajectoryConfig(frames=5),
            np.random.default_rng(0),
            overlap="viewpoint",
            train=ref.splits["train"].T_wc,
        )


def test_view_bins_count_failures_and_keep_infeasible_frames_apart():
    inf = np.inf
    t = np.array([0.01, inf, 0.5, 0.01, 0.02, 0.01, 3.0])
    r = np.array([0.5, inf, 1.0, 0.5, 0.5, 0.5, 40.0])
    s = np.log2([1.2, 1.3, 1.4, 2.5, 1 / 2.5, 3.5, 3.5])
    a = np.array([5.0, 20.0, 20.0, 35.0, 10.0, 50.0, 10.0])
    res = np.array([0.9, 0.9, 0.9, 0.5, 0.9, 0.4, 0.1])  # the last is infeasible
    rows = {(x["axis"], x["bin"]): x for x in view_bins(t, r, s, a, res)}
    low = rows[("scale", "1-1.5x")]
    # a failure (inf) and a wrong pose (50 cm) both count as misses
    assert (low["frames"], low["correct"], low["wrong"]) == (3, 1, 1)
    assert low["recall"] == pytest.approx(1 / 3)
    mid = rows[("scale", "2-3x")]
    assert (mid["frames"], mid["closer"], mid["farther"], mid["correct"]) == (
        2,
        1,
        1,
        2,
    )
    assert rows[("scale", "3-4x")]["frames"] == 1
    assert np.isnan(rows[("scale", "1.5-2x")]["recall"])  # empty, not 0 or 100
    assert rows[("angle", ">45°")]["frames"] == 1
    bad = rows[("infeasible", "infeasible")]
    assert (bad["frames"], bad["wrong"]) == (1, 1)
    # the target box crosses the bins: 2.5x at 35 deg is in the 2-3x row, not in it
    cells = [b for axis, b in rows if axis == "target"]
    assert cells == [
        f"{sc}, {an}"
        for sc in ("1-1.5x", "1.5-2x", "2-3x")
        for an in ("0-15°", "15-30°")
    ] + ["≤3x, ≤30°"]
    oblique = rows[("target", "1-1.5x, 15-30°")]
    assert (oblique["frames"], oblique["correct"], oblique["wrong"]) == (2, 0, 1)
    far = rows[("target", "2-3x, 0-15°")]
    assert (far["frames"], far["correct"], far["farther"]) == (1, 1, 1)
    assert rows[("target", "2-3x, 15-30°")]["frames"] == 0
    box = rows[("target", "≤3x, ≤30°")]
    assert (box["frames"], box["correct"], box["wrong"]) == (4, 2, 1)
    assert (box["closer"], box["farther"], box["recall"]) == (3, 1, 0.5)
    # half-open bins, as everywhere here: exactly 30 deg off is in 30-45, not the box
    edge = {
        (x["axis"], x["bin"]): x for x in view_bins([0.01], [0.5], [0.2], [30.0], [0.9])
    }
    assert edge[("angle", "30-45°")]["frames"] == 1
    assert edge[("target", "≤3x, ≤30°")]["frames"] == 0
    with pytest.raises(ValueError, match="five"):
        view_bins(t, r, s, a, res[:-1])


def test_score_viewpoints_reads_the_generators_meta(tmp_path):
    records = [{"t_err_m": 0.001, "r_err_deg": 0.1}, {"t_err_m": inf, "r_err_deg": inf}]
    summary = {}
    assert score_viewpoints(records, summary, tmp_path, "test") is None  # no meta
    meta = {
        "test_scale_log2": [0.1, None],
        "test_angle_deg": [3.0, None],
        "test_resolved": [0.9, 0.0],
    }
    (tmp_path / "meta.json").write_text(json.dumps(meta))
    assert score_viewpoints(records, summary, tmp_path, "train") is None
    rows = score_viewpoints(records, summary, tmp_path, "test")
    assert summary["view_bins"] == rows
    assert rows[0]["bin"] == "1-1.5x" and rows[0]["correct"] == 1
    assert rows[-1]["frames"] == 1  # the frame that saw nothing is infeasible
    assert records[0]["scale_log2"] == pytest.approx(0.1)


def test_report_section_and_plot_show_every_method(tmp_path):
    from splatloc_eval.demo import _viewpoint_section
    from splatloc_eval.report import plot_view_bins

    t = np.array([0.01, inf, 0.01])
    r = np.array([0.5, inf, 0.5])
    s = np.log2([1.2, 2.5, 3.5])
    a = np.array([5.0, 20.0, 35.0])
    res = np.array([0.9, 0.5, 0.1])
    results = {"ours": view_bins(t, r, s, a, res), "SIFT": view_bins(t, r, s, a, res)}
    text = _viewpoint_section(results)
    assert "| scale | 1-1.5x | 1 | 1 | 100.0 | 0 | 100.0 |" in text
    assert "ours 5cm/5° %" in text and "SIFT wrong" in text
    assert "| scale | 3-4x | 0 | 1 | – | 0 | 100.0 |" in text  # infeasible, shown
    assert "| target | ≤3x, ≤30° | 2 | 2 | 50.0 | 0 | 50.0 |" in text
    plot_view_bins(results, tmp_path / "bins.png")
    assert (tmp_path / "bins.png").stat().st_size > 10_000
    assert _viewpoint_section({}) == ""


def test_cli_writes_a_test_only_viewpoint_split(tmp_path, capsys):
    from splatloc_train.data import open_dataset
    from splatloc_train.synth.cli import main

    out = tmp_path / "vp"
    args = ["--preset", "tiny", "--overlap", "viewpoint", "--test-only", "--quiet"]
    assert main([str(out), *args]) == 0
    assert "frames per sequence: test 20" in capsys.readouterr().out
    ds = open_dataset(out)
    assert set(ds.splits) == {"test"} and not (out / "Sequence_1").exists()
    meta = json.loads((out / "meta.json").read_text())
    assert meta["overlap"] == "viewpoint" and len(meta["test_angle_deg"]) == 20


def test_viewpoint_poses_refuse_no_frames():
    from splatloc_train.synth.viewpoint import viewpoint_poses

    ref = build("tiny", 0, with_coverage=False)
    with pytest.raises(ValueError, match="frames must be >= 1"):
        viewpoint_poses(
            ref.scene, ref.splits["train"].camera, ref.splits["train"].T_wc, 0,
            np.random.default_rng(0),
        )  # fmt: skip
