"""Evaluation metrics on hand-made cases: failures are counted, never dropped."""

import numpy as np
import pytest

from splatloc_eval.metrics import format_summary, summarize
from splatloc_rt.geometry import pose_error


def test_identity_pose_is_zero_error():
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    dt, dr = pose_error(T, T)
    s = summarize(np.array([dt]), np.array([dr]))
    assert s["median_t_cm"] == 0 and s["median_r_deg"] < 1e-6
    assert s["recall_1cm_1deg"] == 1.0 and s["localized"] == 1.0


def test_a_failure_counts_as_infinite_error():
    t = np.array([0.001, 0.004, np.inf])  # two good frames and one failure
    r = np.array([0.1, 0.2, np.inf])
    s = summarize(t, r)
    assert s["queries"] == 3 and s["localized"] == pytest.approx(2 / 3)
    assert s["recall_1cm_1deg"] == pytest.approx(2 / 3)
    assert s["median_t_cm"] == pytest.approx(0.4)
    # a majority of failures makes the median infinite instead of flattering it
    s2 = summarize(np.array([0.001, np.inf, np.inf]), np.array([0.1, np.inf, np.inf]))
    assert np.isinf(s2["median_t_cm"]) and s2["recall_5cm_5deg"] == pytest.approx(1 / 3)
    assert "localized 33.3% of 3" in format_summary(s2)


def test_thresholds_need_both_errors():
    s = summarize(np.array([0.005, 0.03]), np.array([2.0, 0.5]))
    assert s["recall_1cm_1deg"] == 0.0  # 0.5 cm but 2 deg; 3 cm but 0.5 deg
    assert s["recall_2cm_2deg"] == 0.5 and s["recall_5cm_5deg"] == 1.0


def test_bad_errors_are_refused():
    with pytest.raises(ValueError, match="NaN"):
        summarize(np.array([np.nan]), np.array([0.0]))
    with pytest.raises(ValueError, match="no queries"):
        summarize(np.zeros(0), np.zeros(0))


def test_eval_option_parses_localizer_fields_by_their_type():
    import argparse

    from splatloc_eval.evaluate import localizer_option

    assert localizer_option("retrieval_top_k=3") == ("retrieval_top_k", 3)
    assert localizer_option("pnp_backend=usac_magsac") == ("pnp_backend", "usac_magsac")
    assert localizer_option("mutual=true") == ("mutual", True)
    assert localizer_option("latency_budget_ms=100") == ("latency_budget_ms", 100.0)
    assert localizer_option("max_candidates=none") == ("max_candidates", None)
    assert localizer_option("query_warps=90:1,0:0.5,0:1:1.41") == (
        "query_warps",
        ((90.0, 1.0), (0.0, 0.5), (0.0, 1.0, 1.41)),
    )
    assert localizer_option("query_warps=") == ("query_warps", ())
    for bad, msg in (
        ("bogus=1", "NAME one of"),
        ("min_inliers=x", "takes a value of type int"),
        ("query_warps=90", "ANGLE:SCALE"),
        ("query_warps=0:1:1:1", "ANGLE:SCALE_X:SCALE_Y"),
    ):
        with pytest.raises(argparse.ArgumentTypeError, match=msg):
            localizer_option(bad)


def test_option_flag_checks_as_it_parses_and_keeps_the_text(capsys):
    import argparse

    from splatloc_eval.evaluate import add_option_argument, localizer_options

    p = argparse.ArgumentParser(prog="cmd")
    add_option_argument(p, "a field")
    texts = p.parse_args(["--option", "mutual=true", "--option=query_warps="]).option
    assert texts == ["mutual=true", "query_warps="]  # as typed: handed to children
    assert localizer_options(texts) == {"mutual": True, "query_warps": ()}
    with pytest.raises(SystemExit):
        p.parse_args(["--option", "min_inliers=x"])
    assert "argument --option: --option min_inliers takes" in capsys.readouterr().err


def test_is_right_is_the_5cm_5deg_rule_on_accepted_poses():
    from types import SimpleNamespace

    from splatloc_eval.metrics import is_right

    truth = np.eye(4)
    near, far = np.eye(4), np.eye(4)
    near[0, 3], far[0, 3] = 0.049, 0.051
    assert is_right(SimpleNamespace(success=True, cam_from_world=near), truth)
    assert not is_right(SimpleNamespace(success=True, cam_from_world=far), truth)
    assert not is_right(SimpleNamespace(success=False, cam_from_world=near), truth)


def test_within_is_inclusive_like_the_recalls_and_counts_failures_wrong():
    from splatloc_eval.metrics import summarize, within

    t = np.array([0.05, 0.0501, 0.01, np.inf])
    r = np.array([5.0, 1.0, 5.01, np.inf])
    np.testing.assert_array_equal(within(t, r), [True, False, False, False])
    assert within(0.05, 5.0) and not within(np.inf, 0.0)
    # the one rule: the 5cm/5deg recall counts exactly the poses within it
    assert summarize(t, r)["recall_5cm_5deg"] == within(t, r).mean()
