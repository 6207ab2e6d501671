"""The generated data is right end to end: read back, reprojection, SIFT + PnP."""

import cv2
import numpy as np
import pytest

from splatloc_rt.geometry import invert_pose, pose_error
from splatloc_train.data import open_dataset
from splatloc_train.synth.generate import build, generate


@pytest.fixture(scope="session")
def tiny(tmp_path_factory):
    """The ``tiny`` preset, seed 0, written once and read back as a Dataset."""
    out = tmp_path_factory.mktemp("synth") / "tiny"
    summary = generate(out, "tiny", seed=0)
    return open_dataset(out), summary


def test_written_scene_reads_back_with_meta(tiny):
    ds, summary = tiny
    assert ds.format == "replica"
    assert summary["frames"] == {"train": len(ds.train), "test": len(ds.test)}
    cam = ds.train.camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (
        160.0, 160.0, 159.5, 119.5, 320, 240,
    )  # fmt: skip
    import json

    meta = json.loads((ds.root / "meta.json").read_text())
    assert meta["seed"] == 0 and meta["preset"] == "tiny"
    assert len(meta["test_coverage"]) == len(ds.test)
    assert {t["image"] for t in meta["textures"]} >= {"skimage.data.brick"}
    # Poses and depth are exactly what the generator made (depth to the mm).
    synth = build("tiny", 0, with_coverage=False)
    for split in ("train", "test"):
        np.testing.assert_allclose(ds[split].T_wc, synth.splits[split].T_wc, atol=1e-12)
    np.testing.assert_allclose(
        ds.train[4].depth, synth.splits["train"][4].depth, atol=0.0005 + 1e-6
    )


def _reproject(fi, fj):
    """Back-project frame i with its depth, project into frame j: relative depth
    error and colour difference where the point is inside j and not occluded."""
    cam = fi.camera
    pts, idx = cam.backproject_depth(fi.depth)
    world = pts @ fi.T_wc[:3, :3].T + fi.T_wc[:3, 3]
    T_jw = invert_pose(fj.T_wc)
    pj = world @ T_jw[:3, :3].T + T_jw[:3, 3]
    uv, z = cam.project(pj)
    ok = (z > 0) & cam.in_image(uv)
    u = np.rint(uv[ok, 0]).astype(int).clip(0, cam.width - 1)
    v = np.rint(uv[ok, 1]).astype(int).clip(0, cam.height - 1)
    zj = fj.depth[v, u]
    rel = np.abs(zj - z[ok]) / z[ok]
    ci = fi.rgb.reshape(-1, 3)[idx[ok]].astype(float)
    cj = fj.rgb[v, u].astype(float)
    # Exposure and white balance differ between frames: compare after a gain per
    # channel fitted on the depth-consistent pixels.
    same = rel < 0.02
    cj *= np.median(ci[same], axis=0) / np.maximum(np.median(cj[same], axis=0), 1)
    return rel, np.abs(ci - cj).mean(axis=1)


@pytest.mark.parametrize(("split_i", "i", "split_j", "j"), [
    ("train", 5, "train", 9), ("train", 20, "train", 24), ("test", 10, "train", None),
])  # fmt: skip
def test_reprojection_is_consistent(tiny, split_i, i, split_j, j):
    ds, _ = tiny
    fi = ds[split_i][i]
    if j is None:  # the nearest training frame
        j = int(
            np.argmin(np.linalg.norm(ds.train.T_wc[:, :3, 3] - fi.T_wc[:3, 3], axis=1))
        )
    rel, dcol = _reproject(fi, ds[split_j][j])
    assert len(rel) > 0.3 * fi.depth.size
    consistent = rel < 0.02  # the rest is occluded in frame j
    assert consistent.mean() > 0.8
    assert np.median(rel) < 0.005
    assert np.median(dcol[consistent]) < 10


def _sift(rgb):
    sift = cv2.SIFT_create(2000)
    k, d = sift.detectAndCompute(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), None)
    return np.array([p.pt for p in k]).reshape(-1, 2), d


def test_sift_pnp_localizes_test_frames_to_centimetres(tiny):
    """Match each test frame to the nearest training frame, lift the training
    keypoints with its depth and pose, solve PnP: this checks K, T_wc, depth scale and
    pixel conventions together."""
    ds, _ = tiny
    train, test = ds.train, ds.test
    cam = train.camera
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    errors = []
    for q in test:
        d = np.linalg.norm(train.T_wc[:, :3, 3] - q.T_wc[:3, 3], axis=1)
        d += 0.5 * (1 - train.T_wc[:, :3, 2] @ q.T_wc[:3, 2])
        ref = train[int(np.argmin(d))]
        kr, dr = _sift(ref.rgb)
        kq, dq = _sift(q.rgb)
        good = [
            a for a, b in matcher.knnMatch(dq, dr, k=2) if a.distance < 0.8 * b.distance
        ]
        uv = kr[[g.trainIdx for g in good]]
        z = ref.depth[np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)]
        ok = z > 0
        if ok.sum() < 6:
            errors.append(np.inf)
            continue
        world = cam.backproject(uv[ok], z[ok]) @ ref.T_wc[:3, :3].T + ref.T_wc[:3, 3]
        found, rvec, tvec, _ = cv2.solvePnPRansac(
            world, kq[[g.queryIdx for g in good]][ok], cam.K, None,
            reprojectionError=2.0, iterationsCount=1000, flags=cv2.SOLVEPNP_SQPNP,
        )  # fmt: skip
        if not found:
            errors.append(np.inf)
            continue
        est = np.eye(4)
        est[:3, :3] = cv2.Rodrigues(rvec)[0]
        est[:3, 3] = tvec[:, 0]
        errors.append(float(pose_error(est, invert_pose(q.T_wc))[0]))
    median = np.median(errors)
    print(f"SIFT+PnP on tiny: median {100 * median:.2f} cm over {len(errors)} frames")
    assert median < 0.05
    assert np.mean(np.array(errors) < 0.05) > 0.6


def test_same_seed_same_data_other_seed_other_data():
    a = build("tiny", 3, with_coverage=False)
    b = build("tiny", 3, with_coverage=False)
    c = build("tiny", 4, with_coverage=False)
    np.testing.assert_array_equal(a.splits["test"].T_wc, b.splits["test"].T_wc)
    fa, fb = a.splits["test"][7], b.splits["test"][7]
    np.testing.assert_allclose(fa.depth, fb.depth, atol=1e-5)
    assert np.abs(fa.rgb.astype(int) - fb.rgb).max() <= 1
    assert not np.allclose(a.splits["train"].T_wc, c.splits["train"].T_wc)
    assert a.scene.summary != c.scene.summary or not np.allclose(
        a.scene.quads, c.scene.quads
    )


def test_kinect_depth_model_on_a_scene():
    synth = build("tiny", 0, depth_noise="kinect", with_coverage=False)
    clean = build("tiny", 0, with_coverage=False)
    noisy, exact = synth.splits["train"][10].depth, clean.splits["train"][10].depth
    valid = noisy > 0
    assert 0.5 < valid.mean() < 0.99  # holes, shadows, edges
    rel = np.abs(noisy[valid] - exact[valid]) / exact[valid]
    assert 0.0005 < np.median(rel) < 0.03
    # Colour is unaffected by the depth model.
    np.testing.assert_array_equal(
        synth.splits["train"][10].rgb, clean.splits["train"][10].rgb
    )


def test_rolled_test_views_turn_the_image_about_its_centre():
    # --roll: the test cameras turn about the optical axis, the image content
    # counter-clockwise; the training views stay level. fx = fy and the principal
    # point at the centre, so 180 deg is the image turned over exactly and 90 deg
    # the centre square turned a quarter (numpy's rot90 is counter-clockwise).
    level = build("tiny", 1, size=(160, 120), with_coverage=False)
    over = build("tiny", 1, size=(160, 120), with_coverage=False, roll_deg=180)
    quarter = build("tiny", 1, size=(160, 120), with_coverage=False, roll_deg=90)
    a, b, c = (s.splits["test"][3] for s in (level, over, quarter))
    np.testing.assert_array_equal(np.rot90(a.depth, 2), b.depth)
    sq = (slice(30, 90), slice(50, 110))
    np.testing.assert_array_equal(np.rot90(a.depth[sq]), c.depth[sq])
    assert np.abs(np.rot90(a.rgb, 2).astype(int) - b.rgb).mean() < 8  # sensor noise
    np.testing.assert_array_equal(
        level.splits["train"][0].rgb, over.splits["train"][0].rgb
    )
    assert over.meta["test_roll_deg"] == 180.0 and level.meta["test_roll_deg"] == 0.0
    for bad in (181, float("nan"), "90"):
        with pytest.raises(ValueError, match="roll_deg must be a number in"):
            build("tiny", 1, size=(160, 120), with_coverage=False, roll_deg=bad)
