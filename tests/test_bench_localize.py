"""splatloc-bench --against: another checkout's runtime timed side by side (run as
the CLI: the benchmark asserts that its process never loads torch)."""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_against_this_checkout_agrees_with_itself(e2e_map, e2e_scene, tmp_path):
    cmd = [sys.executable, "-m", "splatloc_eval.bench_localize", str(e2e_map)]
    cmd += [str(e2e_scene.root), "--frames", "2", "--warmup", "0"]
    cmd += ["--keypoints", "256", "--against", str(REPO), "--out", str(tmp_path)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    theirs = s["against"]["256"]
    assert theirs["latency_ms"]["after_extract"]["n"] == 2
    assert theirs["poses_moved"]["verdict_differs"] == 0
    assert theirs["poses_moved"]["max_t_m"] == 0.0
    assert theirs["accuracy"] == s["settings"]["256"]["accuracy"]
    report = (tmp_path / "report.md").read_text()
    assert "after extraction / extraction" in report and f"{REPO.name} @ " in report


def test_sift_side_by_side_options_and_the_glibc_memory_row(
    e2e_map, e2e_scene, tmp_path
):
    cmd = [sys.executable, "-m", "splatloc_eval.bench_localize", str(e2e_map)]
    cmd += [str(e2e_scene.root), "--frames", "2", "--warmup", "0", "--sift"]
    cmd += ["--keypoints", "256", "--option", "latency_budget_ms=100"]
    cmd += ["--out", str(tmp_path)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["options"] == ["latency_budget_ms=100"]
    assert s["sift"]["latency_ms"]["total"]["n"] == 2
    assert [(m["memory_arena"], m["mmap_threshold"]) for m in s["memory_arena"]] == [
        (True, None),
        (False, None),
        (False, "1048576"),
    ]
    report = (tmp_path / "report.md").read_text()
    assert "| SIFT | total |" in report and "x |" in report
    assert "Options: `latency_budget_ms=100`." in report


def test_a_bad_option_is_named(e2e_map, e2e_scene, tmp_path):
    cmd = [sys.executable, "-m", "splatloc_eval.bench_localize", str(e2e_map)]
    cmd += [str(e2e_scene.root), "--option", "latency_budget_ms=-3"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "latency_budget_ms must be > 0" in out.stderr
