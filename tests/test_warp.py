"""Warped queries: keypoints come back in the given image's pixels, the fill's edge
is dropped, a query turned in-plane localizes through the retry, and the retry's
rules (most support wins, rivals make it ambiguous, a zoom must agree with the
landmarks' distances) hold on hand-made results."""

import cv2
import numpy as np
import pytest

from splatloc_eval.evaluate import judged_fields
from splatloc_rt.extract import Features
from splatloc_rt.geometry import invert_pose, pose_error
from splatloc_rt.localizer import Localizer, LocalizeResult, LocalizerOptions
from splatloc_rt.warp import BORDER_PX, extract_warped, warp_matrix

ALL_REJECTED = (
    "(also rejected after retrieval of 20, turn 45 deg, turn -45 deg, zoom x0.5, "
    "stretch down x1.41)"
)


class BrightestPixel:
    """Fake extractor: one keypoint at the brightest pixel, plus the four corners
    (which a turned image fills with black)."""

    def __call__(self, image: np.ndarray) -> Features:
        g = image[..., 0].astype(np.float64)
        y, x = np.unravel_index(np.argmax(g), g.shape)
        h, w = g.shape
        kp = np.array([[x, y], [0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]])
        d = np.eye(5, 4, dtype=np.float32)
        return Features(kp.astype(np.float32), np.ones(5, np.float32), d)


@pytest.mark.parametrize(
    "angle, scale",
    [(90.0, 1), (-90.0, 1), (45.0, 1), (-30.0, 1), (180.0, 1), (0.0, 0.5), (30.0, 0.5)],
)
def test_keypoints_map_back_to_the_given_image(angle, scale):
    img = np.zeros((120, 160, 3), np.uint8)
    x0, y0 = 97, 41
    img[y0 - 1 : y0 + 2, x0 - 1 : x0 + 2] = 255  # 3x3: survives a x0.5 zoom
    feats = extract_warped(BrightestPixel(), img, angle, scale)
    # the dot comes back (integer peak of the warped image: within 1 warped px);
    # every corner of the warped frame lies in the fill or within the border
    assert len(feats) == 1
    assert np.abs(feats.keypoints[0] - (x0, y0)).max() <= 1.0 / scale + 0.5
    assert np.array_equal(feats.descriptors[0], np.eye(5, 4, dtype=np.float32)[0])


@pytest.mark.parametrize(
    "angle, sx, sy", [(0.0, 1.0, 1.5), (0.0, 1.5, 1.0), (0.0, 0.5, 1.0), (90.0, 1, 1.4)]
)
def test_a_stretched_query_maps_back_and_stretches_the_turned_image(angle, sx, sy):
    img = np.zeros((120, 160, 3), np.uint8)
    x0, y0 = 97, 51
    img[y0 - 1 : y0 + 2, x0 - 1 : x0 + 2] = 255
    feats = extract_warped(BrightestPixel(), img, angle, sx, sy)
    assert len(feats) == 1
    assert np.abs(feats.keypoints[0] - (x0, y0)).max() <= 1.0 / min(sx, sy) + 0.5
    # known answer: the turn first, then the stretch along the turned image's axes
    M = warp_matrix(160, 120, angle, sx, sy)
    c = np.array([79.5, 59.5])
    a = np.radians(angle)
    R = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
    turned = R @ ([x0, y0] - c)
    assert np.allclose(M[:, :2] @ [x0, y0] + M[:, 2], c + [sx, sy] * turned)
    # equal scales are OpenCV's own matrix, exactly (the zoom's poses unchanged)
    zoom = cv2.getRotationMatrix2D(tuple(c), 30, 0.5)
    assert np.array_equal(warp_matrix(160, 120, 30.0, 0.5, 0.5), zoom)


def test_keypoints_near_the_image_edge_are_dropped():
    img = np.zeros((120, 160, 3), np.uint8)
    img[BORDER_PX // 2, 80] = 255  # inside the image but within the border
    assert len(extract_warped(BrightestPixel(), img, 90.0)) == 0
    # a zoom's margin is in the warped image's pixels: twice as wide at x0.5
    img[:] = 0
    img[60, BORDER_PX + 2] = 255
    assert len(extract_warped(BrightestPixel(), img, 0.0, 1.0)) == 1  # kept at x1
    assert len(extract_warped(BrightestPixel(), img, 0.0, 0.5)) == 0


@pytest.mark.parametrize(
    "value, match",
    [
        (((0.0, 1.0),), "not \\(0, 1, 1\\)"),
        (((0.0, 1.0, 1.0),), "not \\(0, 1, 1\\)"),
        (((200.0, 1.0),), "angle in"),
        (((90.0, 0.1),), "scales in"),
        (((90.0, 2.0),), "equal scales at most 1"),
        (((0.0, 1.0, 2.5),), "scales in"),
        (((0.0, 1.0, 1.0, 1.0),), "scale_x, scale_y"),
        (((float("nan"), 1.0),), "angle_deg"),
        ((90.0,), "angle_deg"),
        ([(90.0, 1.0)], "tuple"),
        (((90.0, 1.0), (90.0, 1.0, 1.0)), "repeats"),
    ],
)
def test_bad_warps_are_explained(value, match):
    with pytest.raises(ValueError, match=match):
        LocalizerOptions(query_warps=value)


def test_warps_take_one_form_inside():
    o = LocalizerOptions(query_warps=((90, 1), (0.0, 0.5), (0, 1, 1.5)))
    assert o.query_warps == ((90.0, 1.0, 1.0), (0.0, 0.5, 0.5), (0.0, 1.0, 1.5))


def _turned(frame, angle):
    """The frame turned by ``angle`` (counter-clockwise) and the pose of a camera
    rolled to see it so (the principal point is the image centre)."""
    h, w = frame.rgb.shape[:2]
    M = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), angle, 1.0)
    img = cv2.warpAffine(frame.rgb, M, (w, h))
    a = np.radians(angle)  # image turned ccw = camera rolled cw about +z
    roll = np.eye(4)
    roll[:2, :2] = [[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]]
    return img, roll @ invert_pose(frame.T_wc)


def test_a_turned_query_localizes_through_the_retry(e2e_map, e2e_scene):
    f = e2e_scene.train[10]
    cam = f.camera
    assert abs(cam.cx - (cam.width - 1) / 2) < 1 and abs(cam.fx - cam.fy) < 1e-6
    img, cam_from_world = _turned(f, 90.0)
    # the turn alone: with every default warp, -45 deg also accepts a pose 10 cm off
    # with 2/3 of the support on this test-sized map, and the rule for rival warps
    # (tested below) rejects the frame as ambiguous
    with Localizer.from_file(
        e2e_map, LocalizerOptions(query_warps=((-90.0, 1.0),))
    ) as loc:
        res = loc.localize(img, cam)
    assert res.success, res.reason
    assert res.query_warp == (-90.0, 1.0, 1.0)
    dt, dr = pose_error(res.cam_from_world, cam_from_world)
    assert dt < 0.02 and dr < 1.0, (dt, dr)
    # the retry ran a second extraction, and its time is in the frame's timings
    assert res.timings_ms["extract"] <= res.timings_ms["total"]
    # every try is kept for the confidence's calibration, and the eval records it
    # with its error against the ground truth
    # (the wide retrieval, then the turn)
    assert [r.query_warp for r in res.retries] == [(0, 1, 1), (-90, 1, 1)]
    wide, retry = res.retries
    assert not wide.success and retry.success
    assert retry.inliers is None and retry.num_inliers == res.num_inliers
    rec = judged_fields(res, invert_pose(cam_from_world))
    tried = rec["retries"][1]
    assert tried["query_warp"] == [-90.0, 1.0, 1.0] and tried["h_t_err_m"] < 0.02
    assert tried["evidence"] == res.evidence and "retries" not in tried
    with Localizer.from_file(e2e_map, LocalizerOptions(query_warps=())) as loc:
        plain = loc.localize(img, cam)
    assert (
        not plain.success or pose_error(plain.cam_from_world, cam_from_world)[0] < 0.02
    )


def test_a_foreshortened_query_localizes_through_the_stretch(e2e_map, e2e_scene):
    """A frame squeezed to half its height is the view of a camera with half the
    vertical focal length: the try stretched down by 2 gives the extractor the
    mapped texture back, and its pose comes out in the squeezed image's pixels."""
    from dataclasses import replace

    from splatloc_rt.localizer import _Timer

    f = e2e_scene.train[10]
    cam = f.camera
    h, w = f.rgb.shape[:2]
    M = warp_matrix(w, h, 0.0, 1.0, 0.5)
    img = cv2.warpAffine(f.rgb, M, (w, h), flags=cv2.INTER_AREA)
    squeezed = replace(cam, fy=cam.fy / 2, cy=0.5 * cam.cy + 0.25 * (h - 1))
    with Localizer.from_file(e2e_map) as loc:
        img, squeezed = loc._prepare(img, squeezed)
        res = loc._attempt(img, squeezed, None, None, _Timer(), 0.0, (1.0, 2.0))
    assert res.success, res.reason
    assert res.query_warp == (0.0, 1.0, 2.0)
    dt, dr = pose_error(res.cam_from_world, invert_pose(f.T_wc))
    assert dt < 0.02 and dr < 1.0, (dt, dr)


def test_failed_retries_are_reported_and_blank_frames_not_retried(e2e_map, e2e_scene):
    cam = e2e_scene.train.camera
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 255, size=(cam.height, cam.width, 3), dtype=np.uint8)
    with Localizer.from_file(e2e_map) as loc:
        res = loc.localize(noise, cam)
        assert not res.success and ALL_REJECTED in res.reason
        # one rejected result per try named in the reason, each with its warp
        tried = res.reason.split("also rejected after ")[1].rstrip(")").split(", ")
        assert len(res.retries) == len(tried) > 1
        assert not any(r.success for r in res.retries)
        turns = [r.query_warp[0] for r in res.retries if r.query_warp[1:] == (1, 1)]
        assert {45.0, -45.0} <= set(turns), [r.query_warp for r in res.retries]
        blank = loc.localize(np.zeros_like(noise), cam)
        assert not blank.success and "also rejected" not in blank.reason
        assert blank.retries == ()
    # a latency budget already spent stops the retries
    opts = LocalizerOptions(latency_budget_ms=1e-3)
    with Localizer.from_file(e2e_map, opts) as loc:
        res = loc.localize(noise, cam)
    assert not res.success and "also rejected" not in res.reason
    assert "latency budget 0.001 ms: no room for a retry" in res.reason
    # a warp starts only if one more attempt fits (a budget no real frame nears,
    # so that the test does not depend on this machine's speed): with attempts
    # of twice the budget none does
    opts = LocalizerOptions(latency_budget_ms=1e6)
    with Localizer.from_file(e2e_map, opts) as loc:
        loc._attempt_ms.extend([2e6] * 8)
        res = loc.localize(noise, cam)
        assert "also rejected" not in res.reason and "no room for a retry" in res.reason
        # attempts of 1 ms leave room for every warp
        loc._attempt_ms.extend([1.0] * 8)
        res = loc.localize(noise, cam)
    assert ALL_REJECTED in res.reason and "no room" not in res.reason


def _pose(x):
    T = np.eye(4)
    T[0, 3] = x
    return T


@pytest.mark.parametrize(
    "tries, want",
    [
        # two turns accept poses 37 cm apart with comparable support: ambiguous
        ({45.0: (213, 0.37), -45.0: (352, 0.0)}, "ambiguous"),
        # the rival has under half the support: the best pose stands
        ({45.0: (150, 0.37), -45.0: (352, 0.0)}, -45.0),
        # two turns agree on the pose: the one with more inliers
        ({-45.0: (300, 0.01), 45.0: (200, 0.0)}, -45.0),
        ({}, ALL_REJECTED),
    ],
)
def test_turn_with_most_support_wins_unless_a_rival_pose_is_close(
    e2e_map, e2e_scene, monkeypatch, tries, want
):

    def attempt(
        image, cam, prior, gravity, timer, angle=0.0, scale=(1, 1), quick=False,
        top_k=None,
    ):  # fmt: skip
        if top_k is None and scale == (1, 1) and angle in tries:
            n, x = tries[angle]
            return LocalizeResult(
                True, _pose(x), num_inliers=n, query_warp=(angle, *scale)
            )
        return LocalizeResult(False, np.eye(4), reason="9 inliers < min_inliers 30")

    f = e2e_scene.train[0]
    with Localizer.from_file(e2e_map) as loc:
        monkeypatch.setattr(loc, "_attempt", attempt)
        res = loc.localize(f.rgb, f.camera)
    if isinstance(want, str):
        assert not res.success and want in res.reason, res.reason
        assert res.reason.startswith("ambiguous") or res.reason.startswith("9 inliers")
    else:
        assert res.success and res.query_warp == (want, 1.0, 1.0)


def test_the_wide_try_reuses_the_keypoints_and_finds_the_place_retrieval_missed(
    e2e_map, e2e_scene, monkeypatch
):
    """A retrieval that misses the place (patched: one keyframe sees nothing)
    leaves the first attempt nothing to match; the wide try retrieves every
    keyframe on the same keypoints, without a second extraction."""
    import splatloc_rt.localizer as localizer
    from splatloc_rt.extract import Extractor

    real_visible, real_call = localizer.visible_from_keyframes, Extractor.__call__

    def blind_alone(offsets, indices, retrieved):
        ids, seen_by = real_visible(offsets, indices, retrieved)
        return (ids[:0], seen_by[:0]) if len(retrieved) == 1 else (ids, seen_by)

    runs = []

    def counted(self, image):
        runs.append(1)
        return real_call(self, image)

    monkeypatch.setattr(localizer, "visible_from_keyframes", blind_alone)
    monkeypatch.setattr(Extractor, "__call__", counted)
    f = e2e_scene.train[10]
    narrow = {"retrieval_top_k": 1, "query_warps": (), "quick_keypoints": 0}
    results = {}
    for wide in (0, 1, 10_000):  # off; not above retrieval_top_k: off; every one
        with Localizer.from_file(
            e2e_map, LocalizerOptions(wide_top_k=wide, **narrow)
        ) as loc:
            runs.clear()
            results[wide] = loc.localize(f.rgb, f.camera)
            n_kf = loc._map.keyframes.count
        assert len(runs) == 1  # one extraction in every case
    for off in (0, 1):
        assert results[off].reason == (
            "no landmarks visible from the retrieved keyframes or the prior"
        )
    res = results[10_000]
    assert res.success, res.reason
    assert len(res.retrieved) == n_kf and res.query_warp == (0.0, 1.0, 1.0)
    assert pose_error(res.cam_from_world, invert_pose(f.T_wc))[0] < 0.01


@pytest.mark.parametrize("bad", [-1, 2.5])
def test_a_bad_wide_top_k_is_explained(bad):
    with pytest.raises(ValueError, match="wide_top_k must be an int >= 0"):
        LocalizerOptions(wide_top_k=bad)


@pytest.mark.parametrize("ratio, agrees", [(0.4, True), (0.6, True), (0.8, False)])
def test_a_zoomed_pose_must_be_closer_than_the_keyframes(e2e_map, ratio, agrees):

    with Localizer.from_file(e2e_map) as loc:
        dist = loc._keyframe_distance()
        lm = int(np.flatnonzero(np.isfinite(dist))[0])
        # its distance to the nearest keyframe that sees it, from the map itself
        kf = loc._map.keyframes
        seen = [
            k
            for k in range(kf.count)
            if lm
            in kf.visible_indices[kf.visible_offsets[k] : kf.visible_offsets[k + 1]]
        ]
        centres = np.asarray(kf.camera_to_world)[seen, :3, 3]
        x = loc._xyz[lm].astype(np.float64)
        assert np.isclose(
            dist[lm], np.linalg.norm(centres - x, axis=1).min(), rtol=1e-5
        )
        T = np.eye(4)
        T[:3, 3] = -(x + np.array([0.0, 0.0, ratio * dist[lm]]))  # R = I
        rows = np.array([[10.0, 10.0, lm, 1.0]], np.float32)
        res = LocalizeResult(True, T, num_inliers=1, inliers=rows)
        assert loc._zoom_agrees(res, 0.5) is agrees


def test_the_upright_turn_brings_gravity_onto_the_image_down():
    from splatloc_rt.localizer import _wrapped, upright_turn_deg

    assert upright_turn_deg(None) == 0.0
    assert upright_turn_deg(np.array([0.0, 1.0, 0.0])) == 0.0
    assert upright_turn_deg(np.array([0.2, 0.98, 0.0])) == 0.0  # 11.5 deg: kept
    assert upright_turn_deg(np.array([0.0, 0.1, 0.995])) == 0.0  # looking down
    for angle in (90.0, -90.0, 45.0, 150.0, -170.0):
        M = warp_matrix(640, 480, angle)
        # a level view turned by `angle`: gravity turns with the image
        g = np.r_[M[:, :2] @ np.array([0.0, 1.0]), 0.0]
        turn = upright_turn_deg(g)
        assert abs(_wrapped(turn + angle)) < 1e-9, (angle, turn)
        back = warp_matrix(640, 480, turn)[:, :2] @ g[:2]
        np.testing.assert_allclose(back, [0.0, 1.0], atol=1e-9)
    assert _wrapped(270.0) == -90.0 and _wrapped(-180.0) == 180.0


def test_a_zoomed_pose_farther_than_its_keyframes_is_kept_as_a_rejected_retry(
    e2e_map, e2e_scene, monkeypatch
):
    def attempt(image, cam, prior, gravity, timer, angle=0.0, scale=(1, 1), **kw):
        if scale == (0.5, 0.5):
            return LocalizeResult(
                True, _pose(0.3), num_inliers=80, query_warp=(angle, *scale)
            )
        return LocalizeResult(False, np.eye(4), reason="9 inliers < min_inliers 30")

    f = e2e_scene.train[0]
    with Localizer.from_file(e2e_map) as loc:
        monkeypatch.setattr(loc, "_attempt", attempt)
        monkeypatch.setattr(loc, "_zoom_agrees", lambda res, scale: False)
        res = loc.localize(f.rgb, f.camera)
    assert not res.success and res.reason.startswith("9 inliers"), res.reason
    (zoom,) = [r for r in res.retries if r.query_warp[1:] == (0.5, 0.5)]
    assert not zoom.success and zoom.reason.startswith("zoomed out")
    assert zoom.num_inliers == 80 and np.array_equal(zoom.cam_from_world, np.eye(4))
