"""Landmark saliency (known-answer geometry) and the greedy shrinking-radius spread."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import look_at
from splatloc_train.landmarks import (
    SaliencyConfig,
    SelectionConfig,
    initial_radius,
    saliency,
    select_landmarks,
)

CAM = Camera(150.0, 150.0, 59.5, 44.5, 120, 90)
UP = np.array([0.0, -1.0, 0.0])


def plane_depths(T_wc, offset=2.0):
    """Planar depth maps (V, H, W) of the plane z = offset seen from poses (V, 4, 4)."""
    v, u = np.mgrid[0 : CAM.height, 0 : CAM.width].astype(np.float64)
    rays = np.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, np.ones_like(u)], -1)
    dz = np.einsum("hwk,vk->vhw", rays, T_wc[:, 2, :3])
    return ((offset - T_wc[:, 2, 3, None, None]) / dz).astype(np.float32)


def views(eyes, target=(0.0, 0.0, 2.0)):
    return np.stack([look_at(np.array(e, float), np.array(target), UP) for e in eyes])


def test_generalisation_term_is_the_largest_viewing_angle():
    # Three cameras on a circle around the point, 20 and 60 degrees apart.
    p = np.array([[0.0, 0.0, 2.0]])
    angles = np.radians([-20.0, 0.0, 40.0])
    eyes = [(1.5 * np.sin(a), 0.0, 2.0 - 1.5 * np.cos(a)) for a in angles]
    T = views(eyes)
    # Depth maps consistent with the point (a sphere of radius 1.5 would do; a
    # constant z-depth equal to the point's depth in each view is enough here).
    depths = np.stack([np.full((CAM.height, CAM.width), 1.5, np.float32)] * 3)
    s = saliency(p, np.array([0.25]), T, CAM, depths)
    assert s.n_views[0] == 3
    np.testing.assert_allclose(s.gen[0], np.radians(60.0), atol=1e-9)
    # Exact depths: both consistency terms saturate at their cap of 2.
    assert s.geo[0] == 4.0
    np.testing.assert_allclose(s.total[0], 2 * 0.25 + min(2.0, s.gen[0]) + 4.0)


def test_depth_consistency_prefers_points_seen_consistently():
    rng = np.random.default_rng(0)
    T = views(
        [(rng.uniform(-0.6, 0.6), rng.uniform(-0.4, 0.4), 0.0) for _ in range(12)]
    )
    depths = plane_depths(T)
    noisy = depths + rng.normal(0, 0.08, depths.shape).astype(np.float32)
    xy = rng.uniform(-0.3, 0.3, (50, 2))
    on = np.c_[xy, np.full(50, 2.0)]
    off = np.c_[xy, np.full(50, 1.9)]  # 10 cm in front of the surface
    sig = np.zeros(50)
    s_on = saliency(on, sig, T, CAM, depths)
    s_off = saliency(off, sig, T, CAM, depths)
    s_noisy = saliency(on, sig, T, CAM, noisy)
    assert np.all(s_on.n_views == 12) and np.all(s_off.n_views == 12)
    assert np.all(s_on.geo > s_off.geo)
    assert np.all(s_on.geo > s_noisy.geo)
    np.testing.assert_allclose(s_off.geo, 0.5 + 2.0, atol=0.05)  # mean 0.1, std ~0
    # Beyond tr the view does not see the point at all.
    far = saliency(off, sig, T, CAM, depths, SaliencyConfig(depth_threshold=0.05))
    assert np.all(far.n_views == 0) and np.all(far.geo == 0) and np.all(far.gen == 0)


def test_points_seen_by_too_few_views_get_no_depth_credit():
    T = views([(0.0, 0.0, 0.0)])
    depths = plane_depths(T)
    s = saliency(
        np.array([[0.0, 0.0, 2.0], [0.0, 0.0, -1.0]]), [1.0, 1.0], T, CAM, depths
    )
    assert s.n_views.tolist() == [1, 0]
    assert s.geo.tolist() == [0.0, 0.0] and s.gen.tolist() == [0.0, 0.0]
    assert s.total.tolist() == [2.0, 2.0]


def reference_greedy(points, h, n, r0, min_radius):
    """Algorithm 1 as written, O(N^2), for parity on small inputs."""
    order = np.argsort(-h, kind="stable")
    picked, r = [], r0
    while len(picked) < n:
        if r < min_radius:
            rest = [i for i in order if i not in picked]
            return picked + rest[: n - len(picked)]
        for i in order:
            if len(picked) == n:
                break
            if i in picked:
                continue
            if all(np.linalg.norm(points[i] - points[j]) >= r for j in picked):
                picked.append(i)
        r *= 0.5
    return picked


def room_points(rng, n):
    """Points on the walls, floor and ceiling of a 5 x 4 x 2.6 m room."""
    p = rng.uniform([0, 0, 0], [5, 4, 2.6], (n, 3))
    axis = rng.integers(0, 3, n)
    side = rng.integers(0, 2, n)
    p[np.arange(n), axis] = side * np.array([5, 4, 2.6])[axis]
    return p


def test_selection_matches_the_reference_algorithm():
    rng = np.random.default_rng(1)
    p = room_points(rng, 400)
    h = rng.random(400)
    for n in (1, 37, 150, 400):
        r0 = initial_radius(p, n)
        sel = select_landmarks(p, h, SelectionConfig(n_landmarks=n))
        assert sel.indices.tolist() == reference_greedy(p, h, n, r0, 1e-4)


def test_selection_returns_n_spread_salient_points_respecting_each_radius():
    rng = np.random.default_rng(2)
    p = room_points(rng, 30000)
    h = rng.random(30000) + 0.5 * (p[:, 2] > 2.0)  # ceiling points more salient
    n = 2000
    sel = select_landmarks(p, h, SelectionConfig(n_landmarks=n))
    idx = sel.indices
    assert len(idx) == n and len(np.unique(idx)) == n
    assert idx[0] == np.argmax(h)
    assert sel.radii[0] == pytest.approx(initial_radius(p, n))
    np.testing.assert_allclose(sel.radii[1:] / sel.radii[:-1], 0.5)
    q = p[idx]
    for k, r in enumerate(sel.radii):
        mine = sel.passes == k
        # Same pass: no two closer than the pass radius.
        assert len(cKDTree(q[mine]).query_pairs(r * (1 - 1e-12))) == 0
        # And nothing accepted in pass k lies within r of anything accepted before.
        if k:
            d, _ = cKDTree(q[sel.passes < k]).query(q[mine])
            assert np.all(d >= r * (1 - 1e-12))
    # Higher mean saliency than a uniform random subset, and well spread: a pass that
    # ran to the end left no candidate farther than its radius from a landmark.
    assert h[idx].mean() > h[rng.choice(len(p), n, replace=False)].mean() + 0.05
    assert len(sel.radii) >= 2
    gap, _ = cKDTree(q).query(p)
    assert gap.max() < sel.radii[-2]


def test_selection_of_more_than_available_and_of_duplicates():
    p = np.zeros((10, 3))
    h = np.arange(10.0)
    sel = select_landmarks(p, h, SelectionConfig(n_landmarks=5))
    assert sel.indices.tolist() == [9, 8, 7, 6, 5]  # below min_radius: by saliency
    assert sel.radii[-1] == 0.0
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 1, (50, 3))
    sel = select_landmarks(p, rng.random(50), SelectionConfig(n_landmarks=500))
    assert sorted(sel.indices.tolist()) == list(range(50))


def test_bad_input_is_rejected():
    T = views([(0.0, 0.0, 0.0)])
    depths = plane_depths(T)
    p = np.array([[0.0, 0.0, 2.0]])
    with pytest.raises(ValueError, match=r"scores must be finite and in \[0, 1\]"):
        saliency(p, [1.5], T, CAM, depths)
    with pytest.raises(ValueError, match="scores must have shape"):
        saliency(p, [0.5, 0.5], T, CAM, depths)
    with pytest.raises(ValueError, match="depths must have shape"):
        saliency(p, [0.5], T, CAM, depths[:, :10])
    with pytest.raises(ValueError, match="rigid"):
        saliency(p, [0.5], 2 * T, CAM, depths)
    with pytest.raises(ValueError, match="points must be"):
        saliency(p[:, :2], [0.5], T, CAM, depths)
    with pytest.raises(ValueError, match="saliency must be finite"):
        select_landmarks(p, [np.nan])
    with pytest.raises(ValueError, match="points must be"):
        select_landmarks(np.zeros((0, 3)), [])
    with pytest.raises(ValueError, match="n_landmarks"):
        SelectionConfig(n_landmarks=0)
