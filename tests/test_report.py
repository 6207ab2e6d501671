"""The demo report: prose from templates, numbers from the code, and neither can
name a slot the other lacks."""

import pytest

from splatloc_eval.demo import write_index
from splatloc_eval.report import render
from splatloc_rt.localizer import STAGES


def test_render_fills_every_slot_and_refuses_a_mismatch():
    text = render("viewpoint.md", bins_table="| a |")
    assert "| a |" in text and "$" not in text
    assert text.startswith("## Views the mapping never took")
    with pytest.raises(KeyError, match=r"slots without a field \['bins_table'\]"):
        render("viewpoint.md")
    with pytest.raises(KeyError, match=r"fields without a slot \['extra'\]"):
        render("viewpoint.md", bins_table="", extra="x")


def _row(name):
    row = {f"ms_{k}": 1.25 for k in STAGES}
    row.update(name=name, description=f"what {name} is", map_mb=3.65,
               landmarks=5000, median_t_cm=0.22, median_r_deg=0.071, r1=100.0,
               r2=100.0, r5=99.3, loc=100.0, extract=248.0, other=53.0,
               total=302.0, rss=515.0)  # fmt: skip
    return row


def _mem(arena, steady, peak):
    return {"memory_arena": arena, "steady_mb": steady, "peak_mb": peak}


def test_index_holds_every_number_and_no_slot(tmp_path):
    (tmp_path / "report").mkdir()
    lat = {k: {"median": 7.5, "p90": 8.5, "p99": 9.5} for k in (*STAGES, "total")}
    bench = {
        "settings": {"512": {"latency_ms": {}}, "1536": {"latency_ms": lat}},
        "startup": {
            "map_open_ms": 12.34,
            "localizer_create_ms": 150.2,
            "first_frame_ms": 400.7,
        },
        "peak_rss_mb": 612.3,
        "options": [],
        "sift": {"latency_ms": {"total": {"median": 120.0, "p99": 140.0}}},
        "memory_arena": [
            _mem(True, 515.2, 515.4),
            _mem(False, 137.0, 289.0),
        ],
    }
    meta = {"preset": "room", "seed": 3, "train_frames": 300, "test_frames": 150}
    rows = [_row("ours"), _row("classical SIFT")]
    edge = {**bench, "options": ["latency_budget_ms=100"], "memory_arena": []}
    benches = {"ours": bench, "ours, edge": edge}
    write_index(tmp_path, rows, benches, ["0", "75"], meta, [], {}, "## Rejection X")
    text = (tmp_path / "report" / "index.md").read_text()
    assert "$" not in text
    assert "`room` preset (seed 3), 300 training frames, 150 held-out" in text
    assert "| ours | 3.65 | 5000 | 0.22 | 0.071 | 100.0 | 100.0 | 99.3 |" in text
    assert "- **classical SIFT**: what classical SIFT is" in text
    assert "| total | 7.5 | 8.5 | 9.5 |" in text  # the largest keypoint setting
    assert "map open + validation 12.3 ms, localizer creation 150 ms" in text
    assert "## Rejection X" in text and "run `splatloc-demo --gaussians`" in text
    assert "![matches 75](matches_75.png)" in text and "![ar 0](ar_0.png)" in text
    assert "Views the mapping never took" not in text  # no viewpoint results given
    # the budget table: each benchmarked map beside SIFT, memory per process
    assert (
        "| ours | – | 8 / 8 / 10 | 120 / 140 | 0.06x | 515 / 515 | 137 / 289 |" in text
    )
    assert "| ours, edge | latency_budget_ms=100 | 8 / 8 / 10 | 120 / 140 |" in text
