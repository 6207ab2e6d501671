"""Acceptance rules on hand-made correspondences (splatloc_rt.accept), the rejection
evaluation's arithmetic (splatloc_eval.rejection), and must-reject frames end to end."""

import json
import sys
from functools import partial

import numpy as np
import pytest

from splatloc_eval.evaluate import SimulatedImu
from splatloc_eval.rejection import (
    KINDS,
    OTHER,
    SIGNS,
    choose_weights,
    clopper_pearson,
    evaluate_must_reject,
    every_try,
    fit_weights,
    held_out_counts,
    must_reject_items,
    perturb,
    rejection_summary,
    wrong_accepts,
)
from splatloc_eval.rejection import main as rejection_main
from splatloc_rt.accept import (
    FEATURES,
    AcceptConfig,
    KeyframeIndex,
    assess,
    confidence_of,
    exposure_reason,
    level_down,
    unit_gravity,
)
from splatloc_rt.camera import Camera
from splatloc_rt.geometry import invert_pose, make_pose
from splatloc_rt.localizer import LocalizerOptions
from splatloc_rt.pnp import PnPOptions, estimate_pose

CAM = Camera(320.0, 320.0, 319.5, 239.5, 640, 480)
PNP = PnPOptions(threshold_px=4.0, backend="usac_magsac")
# "accept whenever the floor holds and nothing is ambiguous"
RULES_ONLY = AcceptConfig(min_confidence=0.0)


def _pose_at(x: float) -> np.ndarray:
    """World-to-camera of a camera at (x, 0, 0) looking along +y (world z up)."""
    R_wc = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # cam x, y, z in world
    return invert_pose(make_pose(R_wc, np.array([x, 0.0, 0.0])))


def _scene_points(rng, n, x0=0.0, spread=(-1.5, 1.5)):
    """Points 2-4 m in front of a camera at x0 (looking +y), spread over its view."""
    return np.c_[
        rng.uniform(*spread, n) + x0, rng.uniform(2, 4, n), rng.uniform(-1.0, 1.0, n)
    ]


def _project(T, X):
    uv, z = CAM.project(X @ T[:3, :3].T + T[:3, 3])
    assert np.all(z > 0)
    return uv


def _twins(seed: int, n: int = 200):
    """One object twice, 4 m apart along x; the camera at the origin sees the first
    copy: (the generator, the (2n, 3) world points, the first copy's pixels)."""
    rng = np.random.default_rng(seed)
    obj = _scene_points(rng, n)
    p2 = _project(_pose_at(0.0), obj) + rng.normal(0, 0.3, (n, 2))
    return rng, np.r_[obj, obj + np.array([4.0, 0.0, 0.0])], p2


def _judge(p2, lid, xyz, cfg=RULES_ONLY, **kw):
    pnp = estimate_pose(p2, xyz[lid], CAM, PNP)
    return pnp, assess(pnp, p2, lid, xyz, CAM, cfg, PNP, **kw)


def test_a_clean_spread_pose_is_accepted_with_full_evidence():
    rng = np.random.default_rng(0)
    T = _pose_at(0.0)
    xyz = _scene_points(rng, 300)
    p2 = _project(T, xyz) + rng.normal(0, 0.3, (300, 2))
    kf = KeyframeIndex.from_poses(
        invert_pose(T)[None], np.array([0, 300]), np.arange(300)
    )
    pnp, v = _judge(p2, np.arange(300), xyz, keyframes=kf, retrieved=(0,))
    assert pnp.success and v.reason == "" and not v.ambiguous
    ev = v.evidence
    assert set(FEATURES) <= set(ev)
    assert ev["coverage"] > 0.4 and ev["second_ratio"] == 0
    assert ev["keyframe_agreement"] == 1.0 and ev["predicted_recall"] > 0.95
    assert ev["retrieval_agrees"] == 1.0
    assert 0.0 <= v.confidence <= 1.0


def test_a_twin_configuration_with_two_consistent_poses_is_ambiguous():
    # The same object twice, 4 m apart; the query keypoints split their nearest
    # neighbours between the two copies: both poses explain half the matches.
    rng, xyz, p2 = _twins(1)
    lid = np.where(rng.random(200) < 0.5, np.arange(200), np.arange(200) + 200)
    pnp, v = _judge(p2, lid, xyz)
    assert pnp.success and v.ambiguous
    assert v.reason.startswith("ambiguous")
    assert v.evidence["second_distance_m"] > 3.5
    assert v.evidence["second_ratio"] > 0.5
    # one copy only (no twin among the matches): not ambiguous
    _, v1 = _judge(p2, np.arange(200), xyz)
    assert not v1.ambiguous and v1.reason == ""
    # the test can be switched off, and a strict ratio keeps the twin unflagged
    _, off = _judge(p2, lid, xyz, AcceptConfig(min_confidence=0, ambiguity_ratio=2))
    assert not off.ambiguous


def test_the_second_hypothesis_runs_on_the_first_round_matches():
    # Guided re-matching leaves only matches consistent with pose A: the twin is
    # found among the first-round (nearest-neighbour) matches that A left out.
    rng, xyz, p2 = _twins(2)
    lid = np.where(rng.random(200) < 0.5, np.arange(200), np.arange(200) + 200)
    pnp = estimate_pose(p2, xyz[lid], CAM, PNP)
    keep = pnp.inlier_mask  # "guided" matches: A's inliers only
    guided = estimate_pose(p2[keep], xyz[lid[keep]], CAM, PNP)
    alone = assess(guided, p2[keep], lid[keep], xyz, CAM, RULES_ONLY, PNP)
    assert not alone.ambiguous
    both = assess(
        guided, p2[keep], lid[keep], xyz, CAM, RULES_ONLY, PNP,
        first_points2d=p2, first_landmark_ids=lid,
    )  # fmt: skip
    assert both.ambiguous


def test_a_rival_found_only_over_the_whole_map_makes_the_frame_ambiguous():
    # Every first-round match went to one copy (the retrieved keyframes showed
    # only it): no rival among them. Matched over the map without A's inliers,
    # the keypoints find the other copy 4 m away, and the frame is ambiguous.
    _, xyz, p2 = _twins(7)
    asked = []

    def rivals(inliers):
        asked.append(inliers)
        rest = np.setdiff1d(np.arange(400), inliers)
        twin = rest[rest >= 200]
        return p2[twin - 200], twin

    pnp, alone = _judge(p2, np.arange(200), xyz)
    assert not alone.ambiguous and "map_second_inliers" not in alone.evidence
    _, v = _judge(p2, np.arange(200), xyz, rivals=rivals)
    np.testing.assert_array_equal(asked[0], np.flatnonzero(pnp.inlier_mask))
    assert v.ambiguous and "map-wide rivals" in v.reason
    assert v.evidence["map_second_distance_m"] > 3.5
    assert v.evidence["map_second_inliers"] > 0.5 * pnp.num_inliers
    assert v.evidence["second_ratio"] == 0  # the confidence model's input is unchanged
    # a rejected pose asks for no rivals
    asked.clear()
    _judge(p2[:20], np.arange(20), xyz, rivals=rivals)
    assert asked == []


def test_clustered_inliers_have_low_coverage():
    rng = np.random.default_rng(3)
    T = _pose_at(0.0)
    spread = _scene_points(rng, 200)
    patch = _scene_points(rng, 200, spread=(-0.1, 0.1))
    patch[:, 2] = rng.uniform(-0.1, 0.1, 200)
    out = {}
    for name, xyz in (("spread", spread), ("patch", patch)):
        p2 = _project(T, xyz) + rng.normal(0, 0.3, (200, 2))
        _, v = _judge(p2, np.arange(200), xyz)
        out[name] = v
    assert out["patch"].evidence["coverage"] < 0.1 < out["spread"].evidence["coverage"]


def test_visibility_evidence_flags_a_pose_whose_keyframes_see_other_landmarks():
    rng = np.random.default_rng(4)
    T = _pose_at(0.0)
    xyz = np.r_[_scene_points(rng, 200), _scene_points(rng, 200)]
    p2 = _project(T, xyz[:200]) + rng.normal(0, 0.3, (200, 2))
    # the keyframe at this pose saw landmarks 200..399, none of the inliers
    kf = KeyframeIndex.from_poses(
        invert_pose(T)[None], np.array([0, 200]), np.arange(200, 400)
    )
    _, v = _judge(p2, np.arange(200), xyz, keyframes=kf, retrieved=(5,))
    assert v.evidence["keyframe_agreement"] == 0.0
    assert v.evidence["predicted_recall"] == 0.0
    assert v.evidence["retrieval_agrees"] == 0.0
    # no retrieval (video prior): nothing to disagree with
    _, v = _judge(p2, np.arange(200), xyz, keyframes=kf, retrieved=None)
    assert v.evidence["retrieval_agrees"] == 1.0


def test_floor_rules_give_their_reasons_and_confidence_threshold_rejects():
    rng = np.random.default_rng(5)
    T = _pose_at(0.0)
    xyz = _scene_points(rng, 20)
    p2 = _project(T, xyz)
    _, v = _judge(p2, np.arange(20), xyz)
    assert "min_inliers" in v.reason
    xyz = _scene_points(rng, 100)
    p2 = _project(T, xyz)
    _, v = _judge(p2, np.arange(100), xyz, AcceptConfig(min_confidence=1.0))
    assert v.reason.startswith("confidence") and "min_confidence" in v.reason


def test_confidence_is_a_logistic_of_the_evidence():
    ev = dict.fromkeys(FEATURES, 0.0)
    w = (0.0,) * (len(FEATURES) + 1)
    assert confidence_of(ev, w) == 0.5
    w = [0.0] * (len(FEATURES) + 1)
    w[1 + FEATURES.index("coverage")] = 100.0
    assert confidence_of({**ev, "coverage": 1.0}, w) > 0.99


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"min_confidence": 1.5}, "min_confidence must be in"),
        ({"min_inliers": 0}, "min_inliers must be an integer"),
        ({"ambiguity_ratio": -1}, "ambiguity_ratio must be a finite"),
        ({"ambiguity_distance_m": float("nan")}, "ambiguity_distance_m"),
        ({"grid": (8,)}, "grid must be"),
        ({"weights": (1.0, 2.0)}, "weights must be"),
    ],
)
def test_bad_accept_config_is_explained(kw, match):
    with pytest.raises(ValueError, match=match):
        AcceptConfig(**kw)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"min_confidence": -0.1}, "LocalizerOptions.min_confidence"),
        ({"ambiguity_ratio": 0}, "LocalizerOptions.ambiguity_ratio"),
        ({"rival_search": "all"}, "rival_search must be 'candidates', 'map' or None"),
        ({"prosac_order": "ratio"}, "prosac_order must be 'margin' or 'similarity'"),
    ],
)
def test_bad_localizer_options_are_explained(kw, match):
    with pytest.raises(ValueError, match=match):
        LocalizerOptions(**kw)


def test_keyframe_index_checks_its_csr():
    with pytest.raises(ValueError, match="offsets must have one entry"):
        KeyframeIndex.from_poses(np.eye(4)[None], np.array([0]), np.zeros(0))


def test_clopper_pearson_matches_the_rule_of_three():
    lo, hi = clopper_pearson(0, 300)
    assert lo == 0.0 and abs(hi - (1 - 0.025 ** (1 / 300))) < 1e-9
    assert hi < 0.0125
    lo, hi = clopper_pearson(5, 36)
    assert lo < 5 / 36 < hi


def test_clopper_pearson_equals_the_beta_quantiles_without_scipy(monkeypatch):
    from scipy.stats import beta

    cases = [(k, n) for n in (1, 7, 36, 350, 2000) for k in sorted({0, 1, n // 3, n})]
    want = [
        (0.0 if k == 0 else beta.ppf(0.025, k, n - k + 1),
         1.0 if k == n else beta.ppf(0.975, k + 1, n - k))
        for k, n in cases
    ]  # fmt: skip
    monkeypatch.setitem(sys.modules, "scipy", None)  # the [eval] install has none
    monkeypatch.setitem(sys.modules, "scipy.stats", None)
    got = [clopper_pearson(k, n) for k, n in cases]
    assert np.allclose(got, want, rtol=0, atol=1e-10), (cases, got, want)
    assert all(np.isnan(clopper_pearson(0, 0)))


def test_perturbations_are_what_they_say():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    assert np.ptp(perturb(img, "blank", rng)) == 0
    assert perturb(img, "noise", rng).std() > 50
    assert perturb(img, "blur", rng).std() < img.std() / 3
    assert perturb(img, "underexposed", rng).max() <= 13
    assert (perturb(img, "overexposed", rng) == 255).mean() > 0.7
    with pytest.raises(ValueError, match="kind must be one of"):
        perturb(img, "sepia", rng)


def test_synthetic_queries_beyond_the_split_are_new_frames_not_copies(e2e_scene):
    seq = e2e_scene.test
    n = 2 * len(seq)  # every source frame used twice
    items = [it for it in must_reject_items(seq, [], n) if it["kind"] != "blank"]
    assert len({it["name"] for it in items}) == len(items)
    for kind in ("noise", "blur", "overexposed", "underexposed"):
        a, b = [it for it in items if it["kind"] == kind][:2]  # one source frame
        assert a["name"].split("/")[-1] == b["name"].split("/")[-1]
        assert not np.array_equal(a["load"](), b["load"]()), kind
        assert np.array_equal(a["load"](), a["load"]()), kind  # same on each load


def test_exposure_reason_names_the_clipping_and_its_share():
    rng = np.random.default_rng(0)
    img = rng.integers(1, 255, (48, 64, 3), dtype=np.uint8)  # nothing clipped
    assert exposure_reason(img, 0.85) == ""
    bright = np.clip(img.astype(np.float32) * 8, 0, 255).astype(np.uint8)
    assert exposure_reason(bright, 0.85).startswith("over-exposed: 9")
    assert exposure_reason(bright, 1.0) == ""  # 1 disables
    dark = img.copy()
    dark[:40] = 0
    assert exposure_reason(dark, 0.8).startswith("under-exposed: 83 %")
    assert exposure_reason(dark[..., 0], 0.8).startswith("under-exposed")  # gray
    one_channel = img.copy()
    one_channel[..., 1] = 255  # a channel at 255 is clipped, whatever the others
    assert "100 % of the pixels" in exposure_reason(one_channel, 0.85)
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="max_clipped_fraction must be in"):
            AcceptConfig(max_clipped_fraction=bad)
        with pytest.raises(ValueError, match="max_clipped_fraction must be in"):
            LocalizerOptions(max_clipped_fraction=bad)


def test_over_exposed_frames_are_rejected_before_extraction(loc, e2e_scene):
    seq = e2e_scene.test
    img = np.clip(seq[0].rgb.astype(np.float32) * 8, 0, 255).astype(np.uint8)
    for res in (
        loc.localize(img, seq.camera),
        loc.localize_for_video(img, seq.camera, 1e9),
    ):
        assert not res.success and res.reason.startswith("over-exposed"), res.reason
        assert "extract" not in res.timings_ms and res.timings_ms["total"] > 0
    assert loc.localize(seq[0].rgb, seq.camera).success  # the frame itself is fine


def test_fit_weights_separates_labels():
    rng = np.random.default_rng(0)

    def rec(good: bool) -> dict:
        ev = {f: float(rng.normal()) for f in FEATURES}
        ev["coverage"] = float(rng.normal(0.6 if good else 0.1, 0.1))
        err = 0.001 if good else 1.0
        return {"has_hypothesis": True, "evidence": ev, "h_t_err_m": err,
                "h_r_err_deg": 0.1}  # fmt: skip

    pos = [rec(True) for _ in range(100)] + [rec(False) for _ in range(30)]
    neg = [rec(False) for _ in range(100)]
    w = fit_weights(pos, neg)
    assert len(w) == len(FEATURES) + 1
    assert w[1 + FEATURES.index("coverage")] > 1.0
    # a dropped feature gets weight 0, the others fit as if it read 0 everywhere
    w = fit_weights(pos, neg, drop=("coverage",))
    assert w[1 + FEATURES.index("coverage")] == 0.0

    def blind(recs: list[dict]) -> list[dict]:
        return [{**r, "evidence": {**r["evidence"], "coverage": 0.0}} for r in recs]

    assert w == fit_weights(blind(pos), blind(neg))
    with pytest.raises(ValueError, match=r"cannot drop \['bogus'\]: the features"):
        fit_weights(pos, neg, drop=("bogus",))


def _hypothesis(rng, good: bool, coverage: float) -> dict:
    """A recorded hypothesis past the floor, told apart by its coverage alone."""
    ev = {f: float(rng.normal(0, 0.1)) for f in FEATURES}
    ev["coverage"] = float(rng.normal(coverage, 0.05))
    return {"has_hypothesis": True, "evidence": ev, "ambiguous": False,
            "h_t_err_m": 0.001 if good else 1.0, "h_r_err_deg": 0.1,
            "num_inliers": 100, "num_matches": 200,
            "reprojection_error_px": 1.0, "success": True}  # fmt: skip


def test_a_wrong_pose_costs_more_until_none_is_accepted():
    rng = np.random.default_rng(1)
    rec = partial(_hypothesis, rng)

    right = [rec(True, 0.6) for _ in range(100)]
    # wrong poses that look almost right (far views a few cm off): a cost-1 fit
    # accepts some of them
    near = [rec(False, 0.5) for _ in range(15)]
    neg = [rec(False, 0.1) for _ in range(100)]
    opts = LocalizerOptions()
    assert wrong_accepts(right + near + neg, fit_weights(right + near, neg), opts)[1]
    cost, w = choose_weights(right + near, neg, opts)
    kept, wrong = wrong_accepts(right + near + neg, w, opts)
    assert cost > 1 and wrong == 0 and kept >= 50


def test_blank_and_noise_frames_are_rejected_with_a_reason(loc, e2e_scene):
    seq = e2e_scene.test
    items = must_reject_items(seq, [], 2)
    assert [it["kind"] for it in items] == [k for k in KINDS for _ in range(2)]
    blank_noise = [it for it in items if it["kind"] in ("blank", "noise")]
    recs = evaluate_must_reject(loc, blank_noise, progress=False)
    for r in recs:
        assert not r["success"] and r["reason"], r
        assert r["confidence"] < loc.options.min_confidence or not r["has_hypothesis"]


def test_must_reject_frames_with_content_are_scored_against_their_source(e2e_scene):
    seq = e2e_scene.test
    items = must_reject_items(seq, [], 1)
    assert {it["kind"]: it["T_wc"] is None for it in items} == {
        "blank": True, "noise": True, "blur": False, "overexposed": False,
        "underexposed": False,
    }  # fmt: skip

    def rec(kind, ok, err_m):
        return {"kind": kind, "success": ok, "num_inliers": 200, "num_matches": 400,
                "reprojection_error_px": 1.0, "has_hypothesis": True,
                "ambiguous": False, "confidence": 0.9, "h_t_err_m": err_m,
                "h_r_err_deg": 0.1, "timings_ms": {}}  # fmt: skip

    rejects = [
        rec("overexposed", True, 0.01),  # right about its source: accepted, not wrong
        rec("overexposed", True, 0.30),  # 30 cm off: wrong
        rec("blur", False, 0.01),
        rec(OTHER, True, float("inf")),  # another place: always wrong
    ]
    s = rejection_summary([rec("test", True, 0.01)], rejects, LocalizerOptions())
    over, every = s["must_reject"]["overexposed"]["new"], s["must_reject"]["all"]["new"]
    assert (over["k"], over["accepted"], over["n"]) == (1, 2, 2)
    assert (every["k"], every["accepted"], every["n"]) == (2, 3, 4)
    op = min(s["curve"], key=lambda c: abs(c["threshold"] - 0.5))
    assert op["must_reject_wrong"] == 2


def test_rejection_summary_reproduces_the_localizer(loc, e2e_scene):
    # The summary recomputes accept decisions from the records; at the localizer's
    # own threshold the curve must agree with what the localizer returned.
    from splatloc_eval.evaluate import evaluate_sequence

    seq = e2e_scene.test
    frames, _ = evaluate_sequence(loc, seq, progress=False)
    rejects = evaluate_must_reject(loc, must_reject_items(seq, [], 1), progress=False)
    s = rejection_summary(frames, rejects, loc.options)
    op = min(s["curve"], key=lambda c: abs(c["threshold"] - loc.options.min_confidence))
    assert op["accepted"] == s["new"]["accepted"] == sum(f["success"] for f in frames)
    assert s["must_reject"]["all"]["new"]["n"] == len(KINDS)
    assert s["legacy"]["accepted"] >= s["new"]["accepted"]


def _level_poses(headings_deg, pitch_deg=0.0, roll_deg=0.0):
    """Camera-to-world poses in a z-up world: level (x axis horizontal) at each
    heading, pitched and rolled by the given angles (scalars or per pose)."""
    n = len(headings_deg)
    out = np.tile(np.eye(4), (n, 1, 1))
    for k, (h, p, r) in enumerate(
        zip(
            np.radians(headings_deg),
            np.radians(np.broadcast_to(pitch_deg, n)),
            np.radians(np.broadcast_to(roll_deg, n)),
            strict=True,
        )
    ):
        base = np.array(  # columns: x right, y down, z forward
            [[np.sin(h), 0, np.cos(h)], [-np.cos(h), 0, np.sin(h)], [0, -1, 0]]
        )
        pitch = np.array(
            [[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]]
        )
        roll = np.array(
            [[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]]
        )
        out[k, :3, :3] = base @ pitch @ roll
        out[k, :3, 3] = [0.1 * k, 0.0, 1.2]
    return out


def test_level_down_finds_gravity_from_level_keyframes():
    rng = np.random.default_rng(5)
    heads = rng.uniform(0, 360, 40)
    T = _level_poses(heads, rng.uniform(-40, 40, 40))  # any pitch, no roll
    down, why = level_down(T)
    assert why == "" and np.allclose(down, [0, 0, -1], atol=1e-9)
    wobbly = _level_poses(heads, rng.uniform(-40, 40, 40), rng.uniform(-3, 3, 40))
    down, _ = level_down(wobbly)
    assert np.degrees(np.arccos(-down[2])) < 1.0
    # one heading (pitch only), rolled keyframes, too few: no down, and why
    assert "one way" in level_down(_level_poses(np.zeros(10), np.arange(10.0)))[1]
    assert "not held level" in level_down(_level_poses(heads, 0.0, 30.0))[1]
    assert "too few" in level_down(_level_poses([0.0, 90.0]))[1]
    assert level_down(_level_poses(heads, 0.0, 30.0))[0] is None


def _gravity_case():
    """A clean pose of :func:`_pose_at` (level) and keyframes that fix down."""
    rng = np.random.default_rng(6)
    T = _pose_at(0.0)
    xyz = _scene_points(rng, 300)
    p2 = _project(T, xyz) + rng.normal(0, 0.3, (300, 2))
    poses = np.r_[invert_pose(T)[None], _level_poses(np.arange(0.0, 360.0, 45.0))]
    kf = KeyframeIndex.from_poses(
        poses, np.r_[0, np.full(len(poses), 300)], np.arange(300)
    )
    return p2, xyz, kf


def test_the_gravity_rule_rejects_a_pose_rolled_off_the_measured_gravity():
    p2, xyz, kf = _gravity_case()
    lid = np.arange(300)
    _, level = _judge(p2, lid, xyz, keyframes=kf, gravity=np.array([0.0, 1.0, 0.0]))
    assert level.reason == "" and level.evidence["gravity_deg"] < 0.5
    # the device says it is held in portrait (gravity along +x): the level pose
    # that the matches give is 90 deg off it
    _, rolled = _judge(p2, lid, xyz, keyframes=kf, gravity=np.array([1.0, 0.0, 0.0]))
    assert "tilts 90 deg from the measured gravity" in rolled.reason
    assert abs(rolled.evidence["gravity_deg"] - 90) < 0.5
    tol = AcceptConfig(min_confidence=0.0, max_gravity_deg=95.0)
    _, loose = _judge(p2, lid, xyz, tol, keyframes=kf, gravity=np.array([1.0, 0, 0]))
    assert loose.reason == ""
    # no gravity, or keyframes that leave down unknown: no rule, no evidence
    one = KeyframeIndex.from_poses(
        invert_pose(_pose_at(0.0))[None], np.array([0, 300]), lid
    )
    for kw in ({"keyframes": kf}, {"keyframes": one, "gravity": np.array([1.0, 0, 0])}):
        _, v = _judge(p2, lid, xyz, **kw)
        assert v.reason == "" and "gravity_deg" not in v.evidence


@pytest.mark.parametrize(
    "bad", [(0, 0, 0), (1.0, 2.0), (np.nan, 1, 0), (np.inf, 0, 0), "down"]
)
def test_bad_gravity_is_named(bad):
    with pytest.raises(ValueError, match="gravity must be a finite, nonzero 3-vector"):
        unit_gravity(bad)
    np.testing.assert_allclose(unit_gravity([0, 2.0, 0]), [0, 1, 0])
    assert unit_gravity(None) is None


def test_the_simulated_imu_tilts_the_true_gravity_by_its_noise():
    T_wc = invert_pose(_pose_at(0.0))  # level: gravity is the image's down
    np.testing.assert_allclose(SimulatedImu(0.0)(T_wc), [0, 1, 0], atol=1e-12)
    imu = SimulatedImu(2.0)
    for _ in range(5):
        g = imu(T_wc)
        assert abs(np.linalg.norm(g) - 1) < 1e-12
        assert abs(np.degrees(np.arccos(g[1])) - 2.0) < 1e-9
    for bad in (-1.0, 90.0, np.nan):
        with pytest.raises(ValueError, match="IMU noise"):
            SimulatedImu(bad)


def test_a_monotone_fit_never_lets_more_inliers_lower_the_confidence():
    rng = np.random.default_rng(2)

    def rec(good: bool) -> dict:
        ev = dict.fromkeys(FEATURES, 0.0)
        ev["coverage"] = float(rng.normal(0.6 if good else 0.4, 0.1))
        # right poses here have slightly fewer inliers at the same coverage: an
        # unbounded fit gives log_inliers a negative weight
        ev["log_inliers"] = (
            4 * ev["coverage"] - (0.4 if good else 0) + rng.normal(0, 0.1)
        )
        return {"has_hypothesis": True, "evidence": ev,
                "h_t_err_m": 0.001 if good else 1.0, "h_r_err_deg": 0.1}  # fmt: skip

    pos = [rec(True) for _ in range(200)] + [rec(False) for _ in range(50)]
    neg = [rec(False) for _ in range(100)]
    i = 1 + FEATURES.index("log_inliers")
    assert fit_weights(pos, neg, monotone=False)[i] < -0.5
    w = fit_weights(pos, neg)
    assert w[i] == 0.0 and w[1 + FEATURES.index("coverage")] > 1.0
    # pinned at 0, the rest is the optimum without it (the active set's answer)
    assert w == fit_weights(pos, neg, drop=("log_inliers",))
    for f, s in SIGNS.items():
        assert s * w[1 + FEATURES.index(f)] >= 0, f


def test_leaving_a_scene_out_shows_the_wrong_poses_only_it_has(tmp_path, capsys):
    rec = partial(_hypothesis, np.random.default_rng(3))

    plain = [[rec(True, 0.6) for _ in range(60)] + [rec(False, 0.1) for _ in range(20)]
             for _ in range(2)]  # fmt: skip
    # only the third scene has wrong poses that look right (a repeated wall)
    odd = [rec(True, 0.6) for _ in range(60)] + [rec(False, 0.55) for _ in range(10)]
    runs = [(fr, []) for fr in (*plain, odd)]
    opts = LocalizerOptions()
    counts = held_out_counts(runs, opts)
    assert [c[2] for c in counts[:2]] == [0, 0] and counts[2][2] > 0
    w = choose_weights([r for fr, _ in runs for r in fr], [], opts)[1]
    assert wrong_accepts(odd, w, opts)[1] == 0  # in sample it rejects them
    dirs = []
    for i, (fr, _) in enumerate(runs):
        (d := tmp_path / f"run{i}").mkdir()
        (d / "frames.jsonl").write_text("".join(json.dumps(r) + "\n" for r in fr))
        dirs.append(str(d))
    with pytest.raises(SystemExit):
        rejection_main(["fit", *dirs, str(tmp_path / "typo")])
    assert (
        "typo has no frames.jsonl: pass splatloc-eval --out" in capsys.readouterr().err
    )
    with pytest.raises(SystemExit):
        rejection_main(["fit", *dirs, "--cost", "0"])
    assert "--cost must be > 0, got 0" in capsys.readouterr().err
    assert rejection_main(["fit", *dirs, "--held-out"]) == 0
    out = capsys.readouterr().out
    assert f"run2: cost {counts[2][0]:g}x; of 70 frames {counts[2][1]} right, " \
        f"{counts[2][2]} wrong accepted" in out  # fmt: skip


def test_a_frame_is_counted_once_by_the_try_the_localizer_would_pick():
    rec = partial(_hypothesis, np.random.default_rng(4))
    first = rec(True, 0.1)  # rejected: the coverage of a wrong pose
    wrong = {**rec(False, 0.6), "num_inliers": 150}
    right = {**rec(True, 0.6), "num_inliers": 120}
    frame = {**first, "retries": [right, wrong]}
    assert every_try([frame]) == [frame, right, wrong]
    opts = LocalizerOptions()
    w = fit_weights([rec(True, 0.6) for _ in range(50)], [rec(False, 0.1)] * 50)
    # the passing retry with most inliers wins, wrong here; one frame, one verdict
    assert wrong_accepts([frame], w, opts) == (0, 1)
    assert wrong_accepts([{**frame, "retries": [right]}], w, opts) == (1, 0)
    accepted_first = {**rec(True, 0.6), "retries": [wrong]}  # no retry would run
    assert wrong_accepts([accepted_first], w, opts) == (1, 0)
