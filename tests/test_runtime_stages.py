"""Runtime stages against references: culling vs brute force, matching vs a loop,
PnP on synthetic correspondences with outliers."""

import numpy as np
import pytest

from splatloc_rt.camera import Camera
from splatloc_rt.cull import in_frustum, limit, visible_from_keyframes
from splatloc_rt.geometry import invert_pose, look_at, pose_error
from splatloc_rt.match import match_descriptors
from splatloc_rt.pnp import PnPOptions, estimate_pose, refine_pose, reprojection_errors

CAM = Camera(320, 320, 319.5, 239.5, 640, 480)


def unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def test_frustum_matches_brute_force_loop():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-4, 4, size=(3000, 3))
    T_cw = invert_pose(look_at([0, 0, 0], [1, 0.3, 0.2], up=[0, 0, 1]))
    got = in_frustum(pts, T_cw, CAM, margin_px=10, near=0.1, far=5)
    want = []
    for p in pts:
        x, y, z = T_cw[:3, :3] @ p + T_cw[:3, 3]
        if not 0.1 < z < 5:
            want.append(False)
            continue
        u, v = 320 * x / z + 319.5, 320 * y / z + 239.5
        want.append(-10.5 <= u <= 649.5 and -10.5 <= v <= 489.5)
    assert got.tolist() == want and 0 < got.sum() < len(pts)


def test_keyframe_union_and_limit():
    offsets = np.array([0, 3, 5, 5, 8], np.uint32)
    indices = np.array([4, 1, 7, 7, 2, 0, 1, 9], np.uint32)
    ids, counts = visible_from_keyframes(offsets, indices, np.array([0, 1, 2]))
    assert ids.tolist() == [1, 2, 4, 7] and counts.tolist() == [1, 1, 1, 2]
    assert visible_from_keyframes(offsets, indices, np.array([], int))[0].size == 0
    with pytest.raises(ValueError, match="keyframe ids"):
        visible_from_keyframes(offsets, indices, np.array([4]))
    kept = limit(np.array([1, 2, 4, 7]), np.array([0.5, 0.9, 0.1, 0.9]), 2)
    assert kept.tolist() == [2, 7]


def reference_matches(q, lm, ratio, min_sim, mutual=True):
    out = []
    sim = q @ lm.T
    for i in range(len(q)):
        order = np.argsort(-sim[i], kind="stable")
        j = order[0]
        if (mutual and np.argmax(sim[:, j]) != i) or sim[i, j] < min_sim:
            continue
        d1 = np.sqrt(max(2 - 2 * sim[i, j], 0))
        d2 = np.sqrt(max(2 - 2 * sim[i, order[1]], 0))
        if d1 < ratio * d2:
            out.append((i, j))
    return out


def test_matching_equals_reference():
    rng = np.random.default_rng(1)
    lm = unit(rng.normal(size=(400, 64))).astype(np.float32)
    truth = rng.choice(400, 150, replace=False)
    noisy = lm[truth] + 0.15 * rng.normal(size=(150, 64))
    q = unit(np.r_[noisy, rng.normal(size=(50, 64))]).astype(np.float32)
    qi, li, sim, margin = match_descriptors(
        q, lm, mutual=True, ratio=0.9, min_similarity=0.3
    )
    pairs = list(zip(qi.tolist(), li.tolist(), strict=True))
    assert pairs == reference_matches(q, lm, 0.9, 0.3)
    assert np.allclose(sim, np.sum(q[qi] * lm[li], 1), atol=1e-6)
    second = np.sort(q[qi] @ lm.T, axis=1)[:, -2]
    assert np.allclose(margin, sim - second, atol=1e-6) and np.all(margin >= 0)
    correct = np.mean(li[qi < 150] == truth[qi[qi < 150]])
    assert correct > 0.95 and (qi >= 150).sum() < 5
    qi2, li2, _, _ = match_descriptors(q, lm, min_similarity=0.3)  # the defaults:
    pairs2 = list(zip(qi2.tolist(), li2.tolist(), strict=True))  # plain NN
    assert pairs2 == reference_matches(q, lm, 1.0, 0.3, mutual=False)
    assert len(qi2) >= len(qi)


def test_matching_degenerate_inputs():
    e = np.zeros((0, 8), np.float32)
    assert match_descriptors(e, unit(np.ones((3, 8))))[0].size == 0
    one = unit(np.ones((1, 8), np.float32))
    assert match_descriptors(one, one)[0].tolist() == [0]  # a single landmark: no ratio
    assert np.allclose(match_descriptors(one, one).margin, 2.0)  # no competitor: 1 + 1
    twins = unit(np.array([[1.0, 1.0, 0.0], [1.0, 0.0, 1.0]], np.float32))
    halfway = unit(np.array([[2.0, 1.0, 1.0]], np.float32))
    assert np.allclose(match_descriptors(halfway, twins).margin, 0.0, atol=1e-6)
    with pytest.raises(ValueError, match="one D"):
        match_descriptors(np.zeros((2, 8)), np.zeros((2, 7)))


def test_view_descriptors_match_a_landmark_by_its_most_similar_descriptor():
    from splatloc_rt.decode import view_layers

    e = np.eye(4, dtype=np.float32)
    landmarks = e[:3]  # landmark j's own descriptor: axis j
    close = np.zeros((3, 4), np.float32)
    close[1] = e[3]  # landmark 1 also looks like axis 3 from close up
    query = unit(np.array([[0.1, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0, 0.0]], np.float32))
    plain = match_descriptors(query, landmarks, min_similarity=0.5)
    assert plain.query.tolist() == [1]  # the close-up query matches nothing
    m = match_descriptors(query, landmarks, min_similarity=0.5, views=[close])
    assert (m.query.tolist(), m.landmark.tolist()) == ([0, 1], [1, 2])
    assert m.similarity[0] == pytest.approx(query[0, 3])  # the view's similarity
    assert m.margin[0] == pytest.approx(query[0, 3] - query[0, 0])  # vs landmark 0
    with pytest.raises(ValueError, match="views must be"):
        match_descriptors(query, landmarks, views=[close[:2]])
    # rows of the map's view section -> one layer per extra descriptor of a landmark
    layers = view_layers(np.array([0, 0, 2]), 4)
    np.testing.assert_array_equal(layers, [[0, -1, 2, -1], [1, -1, -1, -1]])
    assert view_layers(np.zeros(0, np.uint32), 4).shape == (0, 4)


@pytest.mark.parametrize("mutual", [False, True])
def test_chunked_and_pooled_matching_equals_the_whole_matrix(monkeypatch, mutual):
    # The rule on one similarity matrix, written out; chunks of 7 rows, in a pool
    # or not, must give the same pairs in the same order (similarities to float32
    # rounding: a chunk's product may round the last bit differently).
    from concurrent.futures import ThreadPoolExecutor

    import splatloc_rt.match as match

    rng = np.random.default_rng(5)
    lm = unit(rng.standard_normal((40, 16)).astype(np.float32))
    q = unit(lm[rng.integers(0, 40, 23)] + 0.3 * rng.standard_normal((23, 16)))
    view = unit(rng.standard_normal((40, 16)).astype(np.float32))
    sim = np.maximum(q @ lm.T, q @ view.T)
    nn = sim.argmax(1)
    best = sim.max(1)
    second = np.sort(sim, 1)[:, -2]
    keep = (best >= 0.1) & (np.sqrt(2 - 2 * best) < 0.95 * np.sqrt(2 - 2 * second))
    if mutual:
        keep &= sim.argmax(0)[nn] == np.arange(len(q))
    want = np.flatnonzero(keep)
    assert 5 <= len(want) < 23  # the rule keeps some pairs and drops others
    monkeypatch.setattr(match, "CHUNK_ROWS", 7)
    kw = {"mutual": mutual, "ratio": 0.95, "min_similarity": 0.1, "views": [view]}
    with ThreadPoolExecutor(3) as pool:
        for p in (None, pool):
            m = match_descriptors(q, lm, pool=p, **kw)
            np.testing.assert_array_equal(m.query, want)
            np.testing.assert_array_equal(m.landmark, nn[want])
            np.testing.assert_allclose(m.similarity, best[want], atol=1e-6)
            np.testing.assert_allclose(m.margin, (best - second)[want], atol=1e-6)


def synthetic_scene(n=300, outliers=0.5, noise_px=0.5, seed=2):
    rng = np.random.default_rng(seed)
    T_wc = look_at([0.3, -0.2, 1.4], [3, 0.5, 1.0], up=[0, 0, 1])
    T_cw = invert_pose(T_wc)
    uv = rng.uniform([0, 0], [639, 479], size=(n, 2))
    z = rng.uniform(1, 6, size=n)
    pc = CAM.backproject(uv, z)
    pw = pc @ T_wc[:3, :3].T + T_wc[:3, 3]
    obs = uv + rng.normal(0, noise_px, size=uv.shape)
    bad = rng.random(n) < outliers
    obs[bad] = rng.uniform([0, 0], [639, 479], size=(bad.sum(), 2))
    return obs, pw, T_cw, ~bad


@pytest.mark.parametrize("lo", [True, False])
@pytest.mark.parametrize("backend", ["usac_magsac", "usac_prosac", "ransac_p3p"])
def test_pnp_recovers_pose_with_half_outliers(backend, lo):
    p2, p3, T_cw, good = synthetic_scene()
    opt = PnPOptions(backend=backend, threshold_px=3, local_optimization=lo)
    res = estimate_pose(p2, p3, CAM, opt)
    assert res.success
    dt, dr = pose_error(res.cam_from_world, T_cw)
    assert dt < 0.01 and dr < 0.1
    # inliers are the true correspondences (a random outlier may land within 3 px)
    assert res.inlier_mask[good].mean() > 0.97
    assert res.inlier_mask[~good].mean() < 0.03
    err = reprojection_errors(res.cam_from_world, p2, p3, CAM)[res.inlier_mask]
    assert res.reprojection_error_px == pytest.approx(err.mean())


def test_prosac_finds_a_pose_among_few_inliers_sorted_first():
    # 8 % inliers: uniform sampling needs ~1e5 draws, PROSAC starts at the top
    p2, p3, T_cw, good = synthetic_scene(n=1500, outliers=0.92, seed=3)
    order = np.argsort(~good, kind="stable")  # inliers first, as by similarity
    p2, p3 = p2[order], p3[order]
    opts = {"threshold_px": 3, "iterations": 500}
    prosac = estimate_pose(p2, p3, CAM, PnPOptions(backend="usac_prosac", **opts))
    assert prosac.success and prosac.num_inliers >= 0.95 * good.sum()
    dt, dr = pose_error(prosac.cam_from_world, T_cw)
    assert dt < 0.01 and dr < 0.1
    no_lo = PnPOptions(backend="usac_prosac", local_optimization=False, **opts)
    fast = estimate_pose(p2, p3, CAM, no_lo)
    assert fast.success and fast.num_inliers >= 0.95 * good.sum()
    assert pose_error(fast.cam_from_world, T_cw)[0] < 0.01
    magsac = estimate_pose(p2, p3, CAM, PnPOptions(backend="usac_magsac", **opts))
    assert not magsac.success or magsac.num_inliers < 0.5 * good.sum()


def test_pnp_exact_data_is_exact_and_refinement_helps():
    p2, p3, T_cw, _ = synthetic_scene(outliers=0.0, noise_px=0.0)
    res = estimate_pose(p2, p3, CAM)
    dt, dr = pose_error(res.cam_from_world, T_cw)
    assert dt < 1e-6 and dr < 1e-5 and res.num_inliers == len(p2)
    p2, p3, T_cw, _ = synthetic_scene(outliers=0.3, noise_px=1.0, seed=5)
    raw = estimate_pose(p2, p3, CAM, PnPOptions(refine=False))
    ref = estimate_pose(p2, p3, CAM, PnPOptions(refine=True))
    assert (
        pose_error(ref.cam_from_world, T_cw)[0]
        <= pose_error(raw.cam_from_world, T_cw)[0] * 1.05
    )


def test_refine_from_a_nearby_pose_recovers_the_pose_and_its_inliers():
    p2, p3, T_cw, good = synthetic_scene(outliers=0.3, noise_px=0.0, seed=4)
    rng = np.random.default_rng(0)
    near = T_cw.copy()
    near[:3, 3] += rng.normal(0, 0.005, 3)  # 5 mm off: ~1-2 px at 1-6 m
    res = refine_pose(near, p2, p3, CAM, threshold_px=4.0)
    assert res.success
    dt, dr = pose_error(res.cam_from_world, T_cw)
    assert dt < 1e-6 and dr < 1e-5
    assert res.inlier_mask[good].all() and res.inlier_mask[~good].mean() < 0.03
    # no match within the threshold of the start: nothing to refine on
    far = T_cw.copy()
    far[:3, 3] += [1.0, 0, 0]
    assert not refine_pose(far, p2[:50], p3[:50], CAM, threshold_px=1.0).success


def test_refine_polish_ignores_matches_a_few_pixels_off():
    # exact matches, plus a quarter of "neighbour" matches 3 px off to one side
    # (within the 4 px threshold): they pull the plain refinement, not the polish
    p2, p3, T_cw, _ = synthetic_scene(outliers=0.0, noise_px=0.0, seed=6)
    n = len(p2) // 4
    p2 = np.vstack([p2, p2[:n] + [3.0, 0.0]])
    p3 = np.vstack([p3, p3[:n]])
    plain = refine_pose(T_cw, p2, p3, CAM, threshold_px=4.0)
    polished = refine_pose(T_cw, p2, p3, CAM, threshold_px=4.0, polish_px=2.0)
    assert pose_error(plain.cam_from_world, T_cw)[1] > 0.01
    dt, dr = pose_error(polished.cam_from_world, T_cw)
    assert dt < 1e-6 and dr < 1e-5
    # inliers are still counted at the threshold: the neighbours stay in
    assert polished.num_inliers == len(p2)
    off = refine_pose(T_cw, p2, p3, CAM, threshold_px=4.0, polish_px=0.0)
    assert off.num_inliers == plain.num_inliers
    np.testing.assert_array_equal(off.cam_from_world, plain.cam_from_world)


def test_pnp_fails_cleanly_on_garbage():
    rng = np.random.default_rng(3)
    res = estimate_pose(np.zeros((3, 2)), np.zeros((3, 3)), CAM)
    assert not res.success and res.num_inliers == 0
    p2 = rng.uniform(0, 480, size=(40, 2))
    p3 = rng.uniform(-1, 1, size=(40, 3)) + [0, 0, 3]
    res = estimate_pose(p2, p3, CAM, PnPOptions(threshold_px=1.0))
    assert not res.success or res.num_inliers < 10
    with pytest.raises(ValueError, match="NaN"):
        estimate_pose(np.full((5, 2), np.nan), np.zeros((5, 3)), CAM)
    with pytest.raises(ValueError, match="backend"):
        PnPOptions(backend="magic")


def test_guided_matching_picks_the_best_nearby_landmark():
    from splatloc_rt.match import match_guided

    lm = unit(np.eye(4, 8, dtype=np.float32) + 0.01)
    luv = np.array([[10, 10], [12, 10], [100, 100], [np.nan, np.nan]], np.float32)
    q = lm[[1, 2, 3]].copy()  # descriptors of landmarks 1, 2 and 3
    quv = np.array([[11, 10], [300, 300], [50, 50]], np.float32)
    qi, li, sim = match_guided(q, quv, lm, luv, radius_px=5.0)
    # keypoint 0 sits between landmarks 0 and 1 and takes the similar one (1);
    # keypoint 1 is far from landmark 2; landmark 3 is behind the camera
    assert qi.tolist() == [0] and li.tolist() == [1] and sim[0] > 0.99
    # one keypoint per landmark: two keypoints on landmark 1 keep the better one
    q2 = np.stack([lm[1], unit(lm[1] + 0.3 * lm[0])])
    qi, li, _ = match_guided(
        q2, np.array([[12, 10], [12, 11]], np.float32), lm, luv, radius_px=5.0
    )
    assert qi.tolist() == [0] and li.tolist() == [1]
    # a keypoint near landmarks 0 and 1 that only landmark 0's view row resembles:
    # with the view layer it takes 0, its similarity the view row's
    odd = unit(np.eye(1, 8, 6, dtype=np.float32))
    view = np.zeros_like(lm)
    view[0] = odd[0]
    quv0 = np.array([[11, 10]], np.float32)
    _, li, _ = match_guided(odd, quv0, lm, luv, radius_px=5.0, min_similarity=0.5)
    assert li.tolist() == []
    _, li, sim = match_guided(
        odd, quv0, lm, luv, radius_px=5.0, min_similarity=0.5, views=[view]
    )
    assert li.tolist() == [0] and sim[0] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="views must be"):
        match_guided(odd, quv0, lm, luv, radius_px=5.0, views=[view[:2]])


def _pairs_dense(a, b, radius):
    """The dense test pairs_within replaced: every pair, float32, behind = 1e9."""
    b = np.where(np.isfinite(b), b, np.float32(1e9))
    dx = a[:, 0, None] - b[None, :, 0]
    dy = a[:, 1, None] - b[None, :, 1]
    return np.nonzero(dx * dx + dy * dy <= np.float32(radius * radius))


@pytest.mark.parametrize("seed", range(6))
def test_pairs_within_equals_the_dense_test(seed):
    from splatloc_rt.match import pairs_within

    rng = np.random.default_rng(seed)
    radius = [6.0, 0.5, 40.0, 6.0, 3.0, 1e-3][seed]
    a = rng.uniform(-20, 660, (300, 2)).astype(np.float32)
    b = rng.uniform(-50, 700, (900, 2)).astype(np.float32)
    # pairs exactly at, just inside and just outside the radius; shared points
    b[:100] = a[:100] + np.float32(radius) * rng.choice([-1, 1], (100, 1)) * [1, 0]
    b[100:200] = np.nextafter(b[:100], np.float32(1e9))
    b[200:220] = a[200:220]
    b[220:240] = np.nan
    b[240:250] = [1e9, 1e9]
    b[250:255] = np.inf
    a[290:] = np.nan
    want = _pairs_dense(a, b, radius)
    got = pairs_within(a, b, radius)
    assert len(want[0]) > 60  # the test has pairs to get wrong
    for w, g in zip(want, got, strict=True):
        np.testing.assert_array_equal(g, w)
        assert g.dtype == np.int64


def test_pairs_within_clustered_and_degenerate():
    from splatloc_rt.match import pairs_within

    rng = np.random.default_rng(9)
    a = np.repeat(rng.uniform(0, 10, (3, 2)), 50, 0).astype(np.float32)
    b = (a[::2] + rng.normal(0, 2, (75, 2))).astype(np.float32)
    for r in (0.0, 2.0, 1e4):
        for w, g in zip(_pairs_dense(a, b, r), pairs_within(a, b, r), strict=True):
            np.testing.assert_array_equal(g, w)
    one = np.zeros((1, 2), np.float32)
    assert [x.tolist() for x in pairs_within(one, one, 0.0)] == [[0], [0]]
    assert [len(x) for x in pairs_within(one[:0], one, 5.0)] == [0, 0]
    assert [len(x) for x in pairs_within(one, one[:0], 5.0)] == [0, 0]
