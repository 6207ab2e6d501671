"""The torch-free Localizer on a map exported from the tiny scene: it localizes,
rejects what it cannot localize, explains bad input, and never loads torch."""

import subprocess
import sys
import textwrap
from dataclasses import replace

import cv2
import numpy as np
import pytest

from splatloc_rt import localizer
from splatloc_rt.accept import DEFAULT_WEIGHTS, EXTRACTOR_WEIGHTS
from splatloc_rt.camera import Camera
from splatloc_rt.geometry import invert_pose, pose_error
from splatloc_rt.localizer import (
    QUICK_KEYPOINTS,
    RATIO_TEST,
    STAGES,
    Localizer,
    LocalizerOptions,
)
from splatloc_rt.memory import release_free_heap


def test_keyframes_localize_within_a_centimetre(loc, e2e_scene):
    # A mapping keyframe is seen exactly as the map saw it: a near-perfect pose
    # (landmarks are fused surface points, not its pixels: 2.6-7.4 mm off here with
    # fp16 descriptors and one close-up, frame 25 10.9 mm with int8 and three).
    seq = e2e_scene.train
    for i in (0, 10, 25):
        f = seq[i]
        res = loc.localize(f.rgb, f.camera)
        assert res.success, res.reason
        dt, dr = pose_error(res.cam_from_world, invert_pose(f.T_wc))
        assert dt < 0.015 and dr < 0.5, (i, dt, dr)
        assert res.num_inliers >= 30 and res.retrieved
        assert set(res.timings_ms) >= {"extract", "retrieve", "match", "pnp", "total"}


def test_result_formats_and_pose_parts(loc, e2e_scene):
    f = e2e_scene.train[0]
    res = loc.localize(f.rgb, f.camera)
    line = res.to_hloc_line("q.png").split()
    assert line[0] == "q.png" and len(line) == 8
    q, t = np.array(line[1:5], float), np.array(line[5:], float)
    assert np.allclose(q, res.quat_wxyz) and np.allclose(t, res.cam_from_world[:3, 3])


def test_textureless_view_fails_with_a_reason(loc, e2e_scene):
    cam = e2e_scene.train.camera
    for image in (
        np.full((240, 320, 3), 128, np.uint8),
        np.zeros((240, 320, 3), np.uint8),
    ):
        res = loc.localize(image, cam)
        assert not res.success and res.reason
        assert np.array_equal(res.cam_from_world, np.eye(4))
        with pytest.raises(ValueError, match="no pose"):
            res.to_hloc_line("x")


def test_unseen_view_is_not_a_confident_wrong_pose(loc, e2e_scene):
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 255, size=(240, 320, 3), dtype=np.uint8)
    res = loc.localize(noise, e2e_scene.train.camera)
    assert not res.success and res.reason


def test_guided_rematching_only_refines_an_acceptable_pose(e2e_map, e2e_scene):
    f = e2e_scene.train[10]
    with Localizer.from_file(e2e_map) as loc:
        res = loc.localize(f.rgb, f.camera)
    assert res.success and "guided" in res.timings_ms
    # what evaluators report; "track" runs in video mode only, "release" with the
    # arena off only
    assert list(res.timings_ms) == [*STAGES[:-2], "total"]
    assert STAGES[-2:] == ("track", "release")
    opts = LocalizerOptions(min_inliers=res.num_inliers + 10_000)
    with Localizer.from_file(e2e_map, opts) as loc:
        plain = loc.localize(f.rgb, f.camera)
    assert "guided" not in plain.timings_ms and plain.num_inliers <= res.num_inliers


def test_the_map_wide_rival_search_leaves_a_unique_view_as_it_was(
    loc, e2e_map, e2e_scene, monkeypatch
):
    # The tiny scene has no twin: matched to the look-alikes of the pose's
    # inliers, the keypoints find no rival, and the pose is the default's.
    f = e2e_scene.train[10]
    assert loc.options.rival_search == "map"  # ALIKED's default (RIVAL_SEARCH)
    with Localizer.from_file(e2e_map, LocalizerOptions(rival_search="candidates")) as c:
        plain = c.localize(f.rgb, f.camera)
    seen = []
    rivals = Localizer._map_rivals

    def spy(self, t, inliers):
        p2, ids = rivals(self, t, inliers)
        seen.append((inliers, ids))
        return p2, ids

    monkeypatch.setattr(Localizer, "_map_rivals", spy)
    with Localizer.from_file(e2e_map, LocalizerOptions(rival_search="map")) as other:
        res = other.localize(f.rgb, f.camera)
        assert res.success and not res.ambiguous, res.reason
        np.testing.assert_allclose(res.cam_from_world, plain.cam_from_world, atol=1e-9)
        assert "map_second_inliers" not in plain.evidence
        assert res.evidence["map_second_inliers"] < 0.5 * res.num_inliers
        inliers, ids = seen[-1]
        assert len(ids) > 100 and not np.isin(ids, inliers).any()
        assert np.array_equal(inliers, np.unique(res.inliers[res.inliers[:, 3] > 0, 2]))
        # the rivals' landmarks are look-alikes of the inliers, and the table is the
        # brute-force one: per landmark, the most similar others over view layers
        table = other._lookalikes()
        assert np.isin(ids, table[inliers]).all()
        every = np.arange(len(table))
        desc = other._descriptors(every)
        sim = desc @ desc.T
        for v in other._descriptors.views(every):
            sim = np.maximum(sim, desc @ v.T)
        np.fill_diagonal(sim, -np.inf)
        rows = np.linspace(0, len(table) - 1, 25).astype(int)
        for i in rows:
            want = np.sort(sim[i])[-localizer.LOOKALIKES :]
            np.testing.assert_allclose(np.sort(sim[i, table[i]]), want, rtol=1e-5)


def test_quick_first_match_and_the_full_one_after_a_weak_quick_pose(
    e2e_map, e2e_scene, monkeypatch
):
    """The first attempt matches its best ``quick_keypoints`` against the fused
    descriptors alone and keeps that pose; a quick pose with fewer than
    QUICK_SUPPORT x min_inliers inliers is matched again in full, as with the
    cascade off: same pose. The quick pose's PnP is lean (no local optimisation),
    the full one's is not."""
    f = e2e_scene.train[10]
    calls, pnps = [], []
    real, real_pnp = localizer.match_descriptors, localizer.estimate_pose

    def spy(q, lm, **kw):
        calls.append((len(q), len(kw["views"])))
        return real(q, lm, **kw)

    def pnp_spy(p2, p3, cam, opt):
        pnps.append(opt.local_optimization)
        return real_pnp(p2, p3, cam, opt)

    monkeypatch.setattr(localizer, "match_descriptors", spy)
    monkeypatch.setattr(localizer, "estimate_pose", pnp_spy)
    # the cascade alone: the map-wide rival search would add its own match
    alone = {"rival_search": "candidates"}
    with Localizer.from_file(
        e2e_map, LocalizerOptions(quick_keypoints=0, **alone)
    ) as loc:
        full = loc.localize(f.rgb, f.camera)
    ((n, layers),) = calls
    assert full.success and n == full.num_keypoints > 200 and pnps == [True]
    calls.clear()
    pnps.clear()
    opts = LocalizerOptions(quick_keypoints=200, **alone)
    with Localizer.from_file(e2e_map, opts) as loc:
        quick = loc.localize(f.rgb, f.camera)
        assert calls == [(200, 0)] and quick.success and quick.quick
        assert pnps == [False]
        assert pose_error(quick.cam_from_world, invert_pose(f.T_wc))[0] < 0.01
        calls.clear()
        pnps.clear()
        monkeypatch.setattr(localizer, "QUICK_SUPPORT", 10_000)
        weak = loc.localize(f.rgb, f.camera)
    assert calls == [(200, 0), (n, layers)] and pnps == [False, True]
    assert np.array_equal(weak.cam_from_world, full.cam_from_world)
    assert weak.num_inliers == full.num_inliers and not (weak.quick or full.quick)


def test_guided_pose_wins_on_distinct_landmarks_not_repeated_ones(loc, e2e_scene):
    # nearest-neighbour matching lets several keypoints take one landmark; a first
    # pose whose inliers repeat landmarks must not outvote larger guided support
    from splatloc_rt.localizer import _Timer, _Try
    from splatloc_rt.pnp import estimate_pose

    f = e2e_scene.train[10]
    img, cam = loc._prepare(f.rgb, f.camera)
    o = loc.options
    kp, desc = loc._extract(img, 0.0, (1.0, 1.0), o.max_keypoints, _Timer())
    _, ids = loc._candidates(desc, cam, None, o.retrieval_top_k, _Timer())
    lm_desc, views = loc._descriptors(ids), loc._descriptors.views(ids)
    qi, li = loc._match(desc, lm_desc, views)
    qi, li = qi[::4], li[::4]  # a first round with a quarter of the matches
    first = estimate_pose(kp[qi], loc._xyz[ids[li]], cam, loc._pnp)
    t = _Try(kp, desc, cam, ids, lm_desc, views, _Timer(), (), None, None, (0, 1, 1))
    guided, _, _ = loc._guided(t, first, qi, li)
    assert guided.num_inliers > 2 * first.num_inliers  # re-matching recovers them
    # each first-round inlier seen 4 times: more inliers, the same landmarks
    inl = first.inlier_mask
    dup = np.tile(qi[inl], 3)
    kp2 = np.vstack([kp, kp[dup] + 0.25])
    desc2 = np.vstack([desc, desc[dup]])
    qi2 = np.r_[qi, len(kp) + np.arange(len(dup))]
    li2 = np.r_[li, np.tile(li[inl], 3)]
    repeated = replace(
        first, inlier_mask=np.r_[inl, np.ones(len(dup), bool)],
        num_inliers=4 * first.num_inliers,
    )  # fmt: skip
    assert repeated.num_inliers > guided.num_inliers
    again, gq, _ = loc._guided(replace(t, kp=kp2, desc=desc2), repeated, qi2, li2)
    assert again is not repeated
    assert again.num_inliers == pytest.approx(guided.num_inliers, rel=0.05)
    assert len(np.unique(gq)) == len(gq)  # one match per keypoint


def test_other_image_sizes_are_resized(loc, e2e_scene):
    import cv2

    f = e2e_scene.train[10]
    big = cv2.resize(f.rgb, (640, 480), interpolation=cv2.INTER_LINEAR)
    cam = f.camera.scaled(640, 480)
    res = loc.localize(big, cam)
    assert res.success, res.reason
    assert pose_error(res.cam_from_world, invert_pose(f.T_wc))[0] < 0.02


def test_video_mode_uses_the_prior(e2e_map, e2e_scene):
    seq = e2e_scene.train
    with Localizer.from_file(e2e_map) as loc:
        first = loc.localize_for_video(seq[10].rgb, seq.camera, 0.0)
        second = loc.localize_for_video(seq[11].rgb, seq.camera, 33.0)
        assert first.success and not first.used_prior
        # retrieval skipped: no keyframe retrieved (its stage is timed all the same)
        assert second.success and second.used_prior and second.retrieved == ()
        with pytest.raises(ValueError, match="must increase"):
            loc.localize_for_video(seq[12].rgb, seq.camera, 33.0)
        # a stale prior is not used
        late = loc.localize_for_video(seq[12].rgb, seq.camera, 10_000.0)
        assert not late.used_prior


def test_decoder_source_decodes_and_caches(e2e_map):
    from splatloc_export.onnx_decoder import run_decoder
    from splatloc_rt.decode import DescriptorSource
    from splatloc_rt.mapfile import MapFile

    with MapFile.open(e2e_map) as m:
        xyz = m.landmarks.positions().astype(np.float32)
        src = DescriptorSource(m, xyz, threads=1, cache_size=50, mode="decoder")
        want = run_decoder(bytes(m.decoder.model), xyz)
        a = np.arange(0, 40)
        assert np.allclose(src(a), want[a], atol=1e-6)
        b = np.arange(30, 70)  # 30 new ids: the 30 oldest slots not in use go
        assert np.allclose(src(b), want[b], atol=1e-6)
        assert np.allclose(src(a[:10]), want[a[:10]], atol=1e-6)  # re-decoded
        assert np.allclose(src(np.arange(200)), want[:200], atol=1e-6)  # > cache
        assert src.cache_bytes > 0
        with pytest.raises(ValueError, match="auto, baked or decoder"):
            DescriptorSource(m, xyz, 1, 10, mode="magic")


def test_decoder_maps_match_with_the_decoded_descriptors(e2e_map, e2e_scene):
    # The test-sized field is weak, so no pose is asked: the first-round matches
    # (no guided round, no warps, PnP from 4 matches so they are all reported) must
    # be those of the decoder graph's descriptors, not the baked table's.
    from splatloc_export.onnx_decoder import run_decoder
    from splatloc_rt.localizer import _Timer
    from splatloc_rt.match import match_descriptors

    f = e2e_scene.train[10]
    opts = LocalizerOptions(
        descriptors="decoder", guided_radius_px=0, query_warps=(), min_inliers=4,
        quick_keypoints=0,
    )  # fmt: skip
    with Localizer.from_file(e2e_map, opts) as dec:
        res = dec.localize(f.rgb, f.camera)
        img, cam = dec._prepare(f.rgb, f.camera)
        n_kp, top_k = dec.options.max_keypoints, dec.options.retrieval_top_k
        feats = dec._extractor(img)
        kp, desc = feats.keypoints[:n_kp], feats.descriptors[:n_kp]
        _, ids = dec._candidates(desc, cam, None, top_k, _Timer())
        decoded = run_decoder(bytes(dec._map.decoder.model), dec._xyz[ids])
        views = dec._descriptors.views(ids)  # the map's close-ups, baked either way
        assert dec.memory_report()["map.decoder"] > 0
    assert views  # the e2e map has close-up descriptors (the default)
    m = match_descriptors(
        desc, decoded, min_similarity=opts.min_similarity, views=views
    )
    assert res.num_candidates == len(ids) and res.num_matches == len(m.query) >= 4
    want = np.c_[kp[m.query], ids[m.landmark]].astype(np.float32)
    got = res.inliers[:, :3]
    assert sorted(map(tuple, got.tolist())) == sorted(map(tuple, want.tolist()))


def test_memory_report_components(loc):
    rep = loc.memory_report()
    assert rep["map.extractor"] > 100_000
    assert rep["process_resident"] > rep["map.extractor"]
    assert rep["landmark_positions"] == loc._xyz.nbytes
    assert rep["lookalike_table"] == loc._lookalikes().nbytes > 0  # rival_search map
    # extractor_session is measured in a fresh process: test_runtime_never_loads_torch


def test_arena_off_releases_memory_and_gives_the_same_pose(e2e_map, e2e_scene):
    f = e2e_scene.train[10]
    with Localizer.from_file(e2e_map) as loc:
        on = loc.localize(f.rgb, f.camera)
    with Localizer.from_file(e2e_map, LocalizerOptions(memory_arena=False)) as loc:
        off = loc.localize(f.rgb, f.camera)
    assert off.success and np.allclose(off.cam_from_world, on.cam_from_world)
    ms = off.timings_ms
    assert "release" not in on.timings_ms and ms["release"] > 0
    assert ms["total"] >= sum(v for k, v in ms.items() if k != "total")
    assert release_free_heap() is (sys.platform == "linux")  # glibc's malloc_trim


def test_budget_degrades_and_says_so(e2e_map, e2e_scene, caplog):
    f = e2e_scene.train[10]
    opts = LocalizerOptions(latency_budget_ms=10_000)  # real frames stay under
    with Localizer.from_file(e2e_map, opts) as loc:
        first = loc.localize(f.rgb, f.camera)
        assert not first.degraded and loc._pose_pnp.local_optimization
        # the later stages took most of an exceeded budget: PnP goes lean, with
        # every keypoint and candidate kept
        loc._finish(replace(first, timings_ms={"extract": 200.0, "total": 15_000.0}))
        assert not loc._pose_pnp.local_optimization
        lean = loc.localize(f.rgb, f.camera)
        assert lean.degraded and "lean PnP for the latency budget" in lean.reason
        assert lean.num_keypoints == first.num_keypoints
        assert lean.num_candidates == first.num_candidates
        # well under budget (that frame itself was): the full PnP comes back
        assert loc._pose_pnp.local_optimization
        assert not loc.localize(f.rgb, f.camera).degraded
        # extraction alone over budget: nothing later can reach it; said once,
        # when it is typical (the median of the last 8 frames), not for one frame
        slow = replace(first, timings_ms={"extract": 15_000.0, "total": 16_000.0})
        with caplog.at_level("WARNING", logger="splatloc_rt"):
            for _ in range(4):
                loc._finish(slow)
            assert "out of reach" not in caplog.text  # 4 fast frames in the 8
            for _ in range(4):
                loc._finish(slow)
        assert not loc._lean
        warned = [r for r in caplog.records if "out of reach" in r.getMessage()]
        assert len(warned) == 1 and "--extractor xfeat" in warned[0].getMessage()


@pytest.mark.parametrize(
    ("image", "match"),
    [
        (np.zeros((240, 320, 3), np.float32), "uint8"),
        (np.zeros((240, 320, 4), np.uint8), "alpha"),
        (np.zeros((100, 100, 3), np.uint8), "camera is 320x240"),
        ([[0, 1], [2, 3]], "numpy array"),
        (np.zeros((0, 0, 3), np.uint8), "camera is 320x240"),
    ],
)
def test_bad_images_are_explained(loc, e2e_scene, image, match):
    with pytest.raises(ValueError, match=match):
        loc.localize(image, e2e_scene.train.camera)


def test_bad_camera_and_lifecycle(e2e_map, e2e_scene, tmp_path):
    f = e2e_scene.train[0]
    with pytest.raises(ValueError, match="finite"):
        Camera.pinhole(float("nan"), 160, 159.5, 119.5, 320, 240)
    loc = Localizer.from_file(e2e_map)
    with pytest.raises(ValueError, match="Camera"):
        loc.localize(f.rgb, f.camera.K)
    loc.close()
    with pytest.raises(RuntimeError, match="closed"):
        loc.localize(f.rgb, f.camera)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        Localizer.from_file(tmp_path / "missing.slmap")
    from splatloc_rt.mapfile import MapFormatError

    (tmp_path / "junk.slmap").write_bytes(b"\0" * 1000)
    with pytest.raises(MapFormatError):
        Localizer.from_file(tmp_path / "junk.slmap")
    with pytest.raises(ValueError, match="min_inlier_ratio"):
        LocalizerOptions(min_inlier_ratio=2.0)
    for polish in (-1.0, 4.0, float("nan")):  # 4: the RANSAC threshold itself
        with pytest.raises(ValueError, match="guided_polish_px"):
            LocalizerOptions(guided_polish_px=polish)
    for quick in (-1, 1.5):
        with pytest.raises(ValueError, match="quick_keypoints must be an int >= 0"):
            LocalizerOptions(quick_keypoints=quick)


def test_runtime_never_loads_torch(e2e_map, e2e_scene):
    frame = e2e_scene.train[10]
    img = e2e_map.parent / "query.npy"
    np.save(img, frame.rgb)
    cam = frame.camera
    code = textwrap.dedent(
        f"""
        import sys, numpy as np
        from splatloc_rt import Localizer, LocalizerOptions, Camera
        cam = Camera.pinhole({cam.fx}, {cam.fy}, {cam.cx}, {cam.cy}, {cam.width},
                             {cam.height})
        with Localizer.from_file({str(e2e_map)!r}, LocalizerOptions()) as loc:
            res = loc.localize(np.load({str(img)!r}), cam)
            # a fresh process: creating the session grows it by at least the weights
            session = loc.memory_report()["extractor_session"]
            weights = loc.memory_report()["map.extractor"]
        assert res.success, res.reason
        assert session >= weights, (session, weights)
        bad = [m for m in ("torch", "onnx", "splatloc_train", "splatloc_export")
               if m in sys.modules]
        assert not bad, bad
        print("ok")
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_ratio_test_defaults_to_the_extractors_own(loc, e2e_map):
    assert loc._map.extractor.model_name not in RATIO_TEST
    assert loc.options.ratio_test == 1.0  # ALIKED: off
    assert RATIO_TEST["xfeat"] < 1.0
    # so are the confidence model's weights (fitted per network)
    assert loc._accept.weights == DEFAULT_WEIGHTS != EXTRACTOR_WEIGHTS["xfeat"]
    assert loc.options.quick_keypoints == 768 and QUICK_KEYPOINTS["xfeat"] == 0
    with Localizer.from_file(e2e_map, LocalizerOptions(ratio_test=0.8)) as other:
        assert other.options.ratio_test == 0.8


def test_a_measured_gravity_keeps_right_poses_and_rejects_rolled_ones(loc, e2e_scene):
    # The tiny map's keyframes are level, so it knows where down is; a frame
    # whose device says it is pitched 40 deg more than the pose the matches give
    # cannot have that pose (a pitch, unlike a roll, turns nothing in the image).
    f = e2e_scene.test[5]
    down = f.T_wc[:3, :3].T @ np.array([0.0, 0.0, -1.0])  # true gravity, camera axes
    right = loc.localize(f.rgb, f.camera, gravity=3.0 * down)  # any length
    assert right.success, right.reason
    assert right.evidence["gravity_deg"] < 8.0  # map's down ~5 deg off here
    dt, _ = pose_error(right.cam_from_world, invert_pose(f.T_wc))
    assert dt < 0.02
    c, s = np.cos(np.radians(40)), np.sin(np.radians(40))
    pitched = np.array([down[0], c * down[1] - s * down[2], s * down[1] + c * down[2]])
    off = loc.localize(f.rgb, f.camera, gravity=pitched)
    assert not off.success
    assert "from the measured gravity" in off.reason, off.reason
    with pytest.raises(ValueError, match="gravity must be a finite, nonzero"):
        loc.localize(f.rgb, f.camera, gravity=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="max_gravity_deg"):
        LocalizerOptions(max_gravity_deg=0.0)


def test_a_rolled_query_is_turned_upright_by_its_gravity(loc, e2e_scene):
    # The device held at 90 deg: the image is the level view turned (cropped,
    # black corners) and the camera rolled about its axis by the same angle.
    from splatloc_rt.warp import warp_matrix

    f = e2e_scene.test[5]
    h, w = f.rgb.shape[:2]
    M = warp_matrix(w, h, 90.0)
    rolled = cv2.warpAffine(f.rgb, M, (w, h))
    R = np.eye(4)
    R[:2, :2] = M[:, :2]  # pixel rotation about the principal point = camera roll
    truth = R @ invert_pose(f.T_wc)
    down = truth[:3, :3] @ np.array([0.0, 0.0, -1.0])
    res = loc.localize(rolled, f.camera, gravity=down)
    assert res.success, res.reason
    assert abs(res.query_warp[0] + 90.0) < 5.0 and res.query_warp[1] == 1.0
    dt, dr = pose_error(res.cam_from_world, truth)
    assert dt < 0.03 and dr < 1.0, (dt, dr)
