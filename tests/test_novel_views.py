"""Novel-view landmark descriptors: the forward warp, the virtual cameras, merging,
and a known answer: descriptors from a warped view are closer to those of a real
render from that viewpoint than the keyframe's own are."""

import numpy as np
import pytest
import torch

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import look_at
from splatloc_train.novel_views import (
    CLOSE_UPS,
    NOVEL_VIEW_YAWS,
    NovelViewConfig,
    forward_warp,
    merge_descriptors,
    novel_view_descriptors,
    virtual_poses,
)
from splatloc_train.synth import build
from splatloc_train.synth.raycast import cast

CAM = Camera(100.0, 100.0, 39.5, 29.5, 80, 60)
UP = np.array([0.0, 0.0, 1.0])


def test_warp_to_the_same_pose_is_the_identity():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    depth = np.full((60, 80), 2.0, np.float32)
    T = look_at(np.zeros(3), np.array([0.0, 1.0, 0.0]), UP)
    img, d, hole = forward_warp(rgb, depth, CAM, T, T)
    assert not hole.any()
    np.testing.assert_array_equal(img, rgb)
    np.testing.assert_allclose(d, 2.0, atol=1e-5)


def test_warp_twice_as_close_magnifies_without_holes():
    # a fronto-parallel plane at 2 m; the target camera moves to 1 m
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    depth = np.full((60, 80), 2.0, np.float32)
    T = look_at(np.zeros(3), np.array([0.0, 1.0, 0.0]), UP)
    T2 = look_at(np.array([0.0, 1.0, 0.0]), np.array([0.0, 2.0, 0.0]), UP)
    img, d, hole = forward_warp(rgb, depth, CAM, T, T2)
    assert not hole[5:-5, 5:-5].any()  # splats as large as the magnification
    np.testing.assert_allclose(d[~hole], 1.0, atol=1e-5)
    # the target's pixel (u, v) shows the source's pixel at half the offset
    assert (img[29, 39] == rgb[29, 39]).all() and (img[49, 59] == rgb[39, 49]).all()


def test_virtual_poses_orbit_the_looked_at_point():
    T = look_at(np.array([0.0, 0.0, 1.5]), np.array([0.0, 3.0, 1.5]), UP)
    depth = np.full((60, 80), 3.0, np.float32)
    cfg = NovelViewConfig(yaw_deg=(35.0, -35.0), close_ups=((0.0, 0.5), (30.0, 0.6)))
    *orbits, close, oblique = virtual_poses(T, depth, cfg)
    target = np.array([0.0, 3.0, 1.5])
    for P in orbits:
        assert np.linalg.norm(P[:3, 3] - target) == pytest.approx(3.0)
        ray = (target - P[:3, 3]) / 3.0
        assert ray @ P[:3, 2] == pytest.approx(1.0)  # the point stays centred
        assert np.degrees(np.arccos(ray @ T[:3, 2])) == pytest.approx(35.0)
    # the close-up: halfway along the keyframe's own line of sight
    np.testing.assert_allclose(close[:3, 3], [0.0, 1.5, 1.5], atol=1e-12)
    np.testing.assert_allclose(close[:3, :3], T[:3, :3], atol=1e-12)
    # the oblique close-up: 30 degrees round, at 0.6 of the distance, still centred
    assert np.linalg.norm(oblique[:3, 3] - target) == pytest.approx(1.8)
    ray = (target - oblique[:3, 3]) / 1.8
    assert ray @ oblique[:3, 2] == pytest.approx(1.0)
    assert np.degrees(np.arccos(ray @ T[:3, 2])) == pytest.approx(30.0)
    blank = np.zeros((60, 80), np.float32)
    on = NovelViewConfig()
    assert on.yaw_deg == NOVEL_VIEW_YAWS and on.close_ups == CLOSE_UPS  # defaults
    assert virtual_poses(T, blank, on) == [None] * 5
    down = look_at(np.array([0.0, 0.0, 1.5]), np.array([0.0, 0.0, 0.0]), [0, 1, 0])
    assert virtual_poses(down, depth, on)[:2] == [None, None]
    off = NovelViewConfig(yaw_deg=(), close_ups=())
    assert virtual_poses(T, depth, off) == [] and off.views == ()


def test_merge_keeps_unseen_landmarks_and_unit_norm():
    fused = np.eye(3, dtype=np.float32)
    views = np.zeros((2, 3, 3), np.float32)
    views[0, 0] = [0.0, 1.0, 0.0]
    counts = np.array([[1, 0, 0], [0, 0, 0]])
    m = merge_descriptors(fused, views, counts, 1.0)
    np.testing.assert_allclose(m[0], [2**-0.5, 2**-0.5, 0.0], atol=1e-6)
    np.testing.assert_allclose(m[1:], fused[1:])  # no view saw them
    with pytest.raises(ValueError, match="yaw_deg"):
        NovelViewConfig(yaw_deg=(95.0,))
    with pytest.raises(ValueError, match="weight"):
        NovelViewConfig(weight=0.0)
    for bad in (((0.0, 1.0),), ((0.0, 0.0),), ((float("nan"), 0.5),), ((95.0, 0.5),),
                (0.5,), ((0.5,),)):  # fmt: skip
        with pytest.raises(ValueError, match="close_ups must be"):
            NovelViewConfig(close_ups=bad)


@pytest.mark.parametrize(
    "cfg",
    [
        NovelViewConfig(yaw_deg=(30.0,), close_ups=()),
        NovelViewConfig(yaw_deg=(), close_ups=((0.0, 0.5),)),  # twice as close
        NovelViewConfig(yaw_deg=(), close_ups=((30.0, 0.6),)),  # oblique close-up
    ],
    ids=["orbit", "close-up", "oblique-close-up"],
)
def test_warped_view_descriptors_approach_the_real_view(cfg):
    from splatloc_train.features.aliked import Aliked

    synth = build("tiny", 0, with_coverage=False)
    train = synth.splits["train"]
    cam = train.camera
    f = train[10]
    (T_v,) = virtual_poses(f.T_wc, f.depth, cfg)
    s = synth.scene
    real = cast(
        s.quads, cam, T_v, materials=s.materials, atlas=s.atlas, lights=s.lights,
        supersample=2,
    )  # fmt: skip
    # points the keyframe sees on a grid, kept where the real view sees them too
    _, idx = cam.backproject_depth(f.depth)
    pick = idx[:: max(1, len(idx) // 1600)]
    v, u = np.divmod(pick, cam.width)
    xyz = cam.backproject(np.c_[u, v].astype(float), f.depth.ravel()[pick])
    xyz = xyz @ f.T_wc[:3, :3].T + f.T_wc[:3, 3]
    net = Aliked.pretrained("aliked-n16")
    views, counts = novel_view_descriptors(
        [(f.rgb, f.depth, f.T_wc, np.arange(len(xyz)))], cam, xyz, net, cfg
    )
    seen = np.flatnonzero(counts[0] > 0)
    assert len(seen) > 100

    def describe(rgb, T, ids):
        pc = (xyz[ids] - T[:3, 3]) @ T[:3, :3]
        uv, _ = cam.project(pc)
        with torch.inference_mode():
            x = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0
            return net.describe(net.encode(x), torch.from_numpy(uv).float()).numpy()

    # the real view, developed with a plain gamma (both others share the keyframe's)
    real_rgb = (255 * np.clip(real.radiance, 0, 1) ** (1 / 2.2)).astype(np.uint8)
    truth = describe(real_rgb, T_v, seen)
    own = describe(f.rgb, f.T_wc, seen)
    warped = views[0, seen]
    gain = np.einsum("nd,nd->n", warped, truth) - np.einsum("nd,nd->n", own, truth)
    # own vs real: median cosine 0.97; the warp closes about 40 % of the gap
    assert np.median(gain) > 0.005 and (gain > 0).mean() > 0.7
