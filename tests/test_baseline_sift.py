"""The classical SIFT + PnP baseline: exact lifting, near-perfect poses on mapping
keyframes, centimetre poses on the test split, reasons on failure, clear errors."""

from dataclasses import replace

import numpy as np
import pytest

from splatloc_eval.baselines.classical_sift import (
    SiftLocalizer,
    SiftMap,
    SiftMapConfig,
    lift_keypoints,
    root_sift,
)
from splatloc_eval.evaluate import evaluate_sequence
from splatloc_rt.camera import Camera
from splatloc_rt.geometry import invert_pose, make_pose, pose_error
from splatloc_train.keyframes import select_keyframes


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from splatloc_train.data import open_dataset
    from splatloc_train.synth.generate import generate

    out = tmp_path_factory.mktemp("sift") / "tiny"
    generate(out, "tiny", seed=0)
    return open_dataset(out)


@pytest.fixture(scope="module")
def sift_map(tiny):
    return SiftMap.build(tiny.train, progress=False)


@pytest.fixture(scope="module")
def loc(sift_map):
    return SiftLocalizer(sift_map)


def test_map_lifts_keypoints_onto_the_keyframe_depth(tiny, sift_map):
    m, seq = sift_map, tiny.train
    kf = select_keyframes(seq, 5)
    assert m.keyframe_names == tuple(seq.names[i] for i in kf)
    assert m.offsets[0] == 0 and m.offsets[-1] == m.num_points
    assert np.all(np.diff(m.offsets) > 50)
    assert m.descriptors.dtype == np.uint8 and m.descriptors.shape == (
        m.num_points,
        128,
    )
    for k, i in enumerate(kf):
        f = seq[int(i)]
        a, b = m.offsets[k], m.offsets[k + 1]
        T = invert_pose(f.T_wc)
        pc = m.points[a:b].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        uv, z = f.camera.project(pc)
        assert np.abs(uv - m.uv[a:b]).max() < 0.5
        u, v = np.rint(m.uv[a:b]).astype(int).T
        assert np.abs(z - f.depth[v, u]).max() < 0.05 * z.max()
        assert np.median(np.abs(z - f.depth[v, u])) < 0.005


def test_lift_is_bilinear_and_drops_edges_invalid_and_border():
    cam = Camera(100.0, 100.0, 9.5, 7.5, 20, 16)
    depth = np.full((16, 20), 2.0, np.float32)
    depth[:, 12:] = 3.0  # a depth step between columns 11 and 12
    depth[3, 4] = 0.0  # one invalid pixel
    T_wc = make_pose(np.eye(3), np.array([1.0, 2.0, 3.0]))
    uv = np.array(
        [[6.25, 9.5], [11.5, 5.0], [4.4, 2.6], [-0.2, 5.0], [19.2, 5.0], [12.5, 5.0]]
    )
    xyz, ok = lift_keypoints(uv, depth, T_wc, cam, 0.05)
    assert ok.tolist() == [True, False, False, False, False, True]
    expect = cam.backproject(uv[ok], np.array([2.0, 3.0])) + [1.0, 2.0, 3.0]
    np.testing.assert_allclose(xyz, expect, atol=1e-12)
    # With a large tolerance the edge keypoint gets the bilinear mix 2.5 m.
    xyz, ok = lift_keypoints(uv[1:2], depth, np.eye(4), cam, 1.0)
    assert ok.all() and xyz[0, 2] == pytest.approx(2.5)


def test_root_sift_is_unit_hellinger():
    rng = np.random.default_rng(0)
    d = rng.integers(0, 256, size=(5, 128)).astype(np.uint8)
    d[4] = 0
    r = root_sift(d)
    np.testing.assert_allclose(np.linalg.norm(r[:4], axis=1), 1.0, rtol=1e-6)
    assert not r[4].any()
    p = d[:2].astype(np.float64) / d[:2].sum(1, keepdims=True)
    hellinger = np.sqrt(2 - 2 * np.sqrt(p[0] * p[1]).sum())
    assert np.linalg.norm(r[0] - r[1]) == pytest.approx(hellinger, rel=1e-5)


def test_size_counts_what_a_device_stores(sift_map):
    m = sift_map
    n, k = m.num_points, m.num_keyframes
    g = m.config.codebook_size * 128
    expect = n * (128 + 12) + 4 * (k + 1) + 2 * k * g + 4 * m.config.codebook_size * 128
    assert m.size_bytes == expect
    assert m.memory_bytes() > m.size_bytes


def test_keyframes_localize_to_millimetres(tiny, loc, sift_map):
    seq = tiny.train
    for k, i in enumerate(select_keyframes(seq, 5)[::3]):
        f = seq[int(i)]
        res = loc.localize(f.rgb, f.camera)
        assert res.success, res.reason
        dt, dr = pose_error(res.cam_from_world, invert_pose(f.T_wc))
        # its own lifted keypoints: a pose to 1e-7 m here
        assert dt < 0.001 and dr < 0.05, (i, dt, dr)
        assert res.retrieved[0] == 3 * k  # a keyframe retrieves itself first
        assert set(res.timings_ms) == {
            "extract",
            "retrieve",
            "match",
            "pnp",
            "accept",
            "total",
        }
        assert res.num_keypoints >= res.num_matches >= res.num_inliers >= 30
        assert res.num_candidates == sum(
            sift_map.offsets[j + 1] - sift_map.offsets[j] for j in res.retrieved
        )
        assert 0 <= res.reprojection_error_px < 2.5 and res.reason == ""
        rows = res.inliers
        assert rows.shape == (res.num_matches, 4)
        assert rows[:, 3].sum() == res.num_inliers
        assert rows[:, 2].min() >= 0 and rows[:, 2].max() < sift_map.num_points


def test_gray_input_gives_the_same_pose(tiny, loc):
    import cv2

    f = tiny.train[10]
    rgb = loc.localize(f.rgb, f.camera)
    gray = loc.localize(cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY), f.camera)
    assert gray.success
    np.testing.assert_allclose(gray.cam_from_world, rgb.cam_from_world, atol=1e-9)


def test_close_stops_the_match_threads_and_keeps_the_pose(tiny, sift_map):
    f = tiny.train[10]
    with SiftLocalizer(sift_map, replace(sift_map.config, threads=2)) as two:
        pooled = two.localize(f.rgb, f.camera)
        assert two._pool is not None
    assert two._pool is None  # the threads are gone; one-thread matching is exact
    after = two.localize(f.rgb, f.camera)
    assert pooled.success and after.success
    np.testing.assert_array_equal(after.cam_from_world, pooled.cam_from_world)


def test_test_split_localizes_to_centimetres(tiny, loc):
    records, summary = evaluate_sequence(loc, tiny.test, progress=False)
    assert summary["queries"] == len(tiny.test)
    assert summary["recall_5cm_5deg"] >= 0.9
    assert summary["median_t_cm"] < 2.0 and summary["median_r_deg"] < 1.0
    assert all(r["timings_ms"]["total"] > 0 for r in records)


def test_blank_and_noise_images_fail_with_a_reason(tiny, loc):
    cam = tiny.train.camera
    rng = np.random.default_rng(0)
    for image in (
        np.full((240, 320, 3), 128, np.uint8),
        np.zeros((240, 320), np.uint8),
        rng.integers(0, 256, size=(240, 320, 3), dtype=np.uint8),
    ):
        res = loc.localize(image, cam)
        assert not res.success and res.reason
        assert np.array_equal(res.cam_from_world, np.eye(4))
        assert "total" in res.timings_ms


def test_over_exposed_frames_get_the_localizers_reason(tiny, loc):
    img = np.clip(tiny.test[0].rgb.astype(np.float32) * 8, 0, 255).astype(np.uint8)
    res = loc.localize(img, tiny.test.camera)
    assert not res.success and res.reason.startswith("over-exposed: ")
    assert "extract" not in res.timings_ms


def test_bad_input_is_explained(tiny, loc, sift_map):
    cam = tiny.train.camera
    f = tiny.train[0]
    with pytest.raises(ValueError, match="uint8"):
        loc.localize(f.rgb.astype(np.float32) / 255, cam)
    with pytest.raises(ValueError, match="camera.scaled"):
        loc.localize(f.rgb[:100], cam)
    with pytest.raises(ValueError, match="camera must be"):
        loc.localize(f.rgb, cam.K)
    with pytest.raises(ValueError, match="SiftMap"):
        SiftLocalizer("map.npz")
    with pytest.raises(ValueError, match="Sequence"):
        SiftMap.build([f], progress=False)
    with pytest.raises(ValueError, match="n_features"):
        SiftMapConfig(n_features=0)
    with pytest.raises(ValueError, match="ratio_test"):
        SiftMapConfig(ratio_test=0)
    with pytest.raises(ValueError, match="threshold_px"):
        SiftMapConfig(ransac_threshold_px=-1)
    with pytest.raises(ValueError, match="backend"):
        SiftMapConfig(pnp_backend="epnp")
    with pytest.raises(TypeError):
        SiftMapConfig(nfeatures=100)


def test_mutual_check_keeps_a_subset_and_still_localizes(tiny, sift_map, loc):
    mutual = SiftLocalizer(sift_map, replace(sift_map.config, mutual=True))
    f = tiny.test[5]
    a, b = loc.localize(f.rgb, f.camera), mutual.localize(f.rgb, f.camera)
    assert b.success, b.reason
    assert b.num_matches <= a.num_matches
    dt, dr = pose_error(b.cam_from_world, invert_pose(f.T_wc))
    assert dt < 0.05 and dr < 2.0
