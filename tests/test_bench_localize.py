"""splatloc-bench --against: another checkout's runtime timed side by side (run as
the CLI: the benchmark asserts that its process never loads torch)."""

import json
import subprocess
import sys
from pathlib import Path

from splatloc_rt.mapfile import MapFile

REPO = Path(__file__).resolve().parents[1]


def test_against_this_checkout_agrees_with_itself(e2e_map, e2e_scene, tmp_path):
    cmd = [sys.executable, "-m", "splatloc_eval.bench_localize", str(e2e_map)]
    cmd += [str(e2e_scene.root), "--frames", "2", "--warmup", "0"]
    cmd += ["--keypoints", "256", "--against", str(REPO), "--out", str(tmp_path)]
    cmd += ["--option", "memory_arena=false"]  # the child runs the same options
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    theirs = s["against"]["256"]
    assert theirs["latency_ms"]["after_extract"]["n"] == 2
    assert "release" in theirs["latency_ms"]  # the arena-off stage, as in ours
    assert theirs["poses_moved"]["verdict_differs"] == 0
    assert theirs["poses_moved"]["max_t_m"] == 0.0
    assert theirs["accuracy"] == s["settings"]["256"]["accuracy"]
    report = (tmp_path / "report.md").read_text()
    assert "after extraction / extraction" in report and f"{REPO.name} @ " in report


def test_sift_side_by_side_options_and_both_memory_rows(e2e_map, e2e_scene, tmp_path):
    cmd = [sys.executable, "-m", "splatloc_eval.bench_localize", str(e2e_map)]
    cmd += [str(e2e_scene.root), "--frames", "2", "--warmup", "0", "--sift"]
    cmd += ["--option", "latency_budget_ms=100", "--out", str(tmp_path)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    # no --keypoints: the map's own max_keypoints (what users get), half, quarter
    top = MapFile.open(e2e_map).budgets.max_keypoints
    assert sorted(map(int, s["settings"])) == [top // 4, top // 2, top]
    assert s["options"] == ["latency_budget_ms=100"]
    assert s["sift"]["latency_ms"]["total"]["n"] == 2
    assert [m["memory_arena"] for m in s["memory_arena"]] == [True, False]
    report = (tmp_path / "report.md").read_text()
    assert "| SIFT | total |" in report and "x |" in report
    assert "Options: `latency_budget_ms=100`." in report


def test_a_bad_option_is_named(e2e_map, e2e_scene, tmp_path):
    cmd = [sys.executable, "-m", "splatloc_eval.bench_localize", str(e2e_map)]
    cmd += [str(e2e_scene.root), "--option", "latency_budget_ms=-3"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "latency_budget_ms must be > 0" in out.stderr


def test_video_times_the_whole_stream_and_counts_tracked_frames(
    e2e_map, e2e_scene, tmp_path
):
    cmd = [sys.executable, "-m", "splatloc_eval.bench_localize", str(e2e_map)]
    cmd += [str(e2e_scene.root), "--video", "--warmup", "0", "--keypoints", "512"]
    cmd += ["--out", str(tmp_path)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    n = len(e2e_scene.test)
    assert s["video"] and s["frames"] == n  # every frame, --frames ignored
    acc = s["settings"]["512"]["accuracy"]
    assert 0 < acc["tracked"] < n  # the first frame is a full localization
    # tracking ran on these frames, and more (those a full localization followed)
    assert s["settings"]["512"]["latency_ms"]["track"]["n"] >= acc["tracked"]
    assert "as a 30 fps stream" in (tmp_path / "report.md").read_text()
    bad = cmd[:-2] + ["--against", str(REPO), "--out", str(tmp_path / "x")]
    out = subprocess.run(bad, capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and "--video with --against" in out.stderr
