"""Video tracking: optical flow follows landmarks by a known shift, drops the ones
it cannot find again, and the localizer solves tracked frames without extraction."""

import cv2
import numpy as np
import pytest

from splatloc_rt.geometry import invert_pose, pose_error
from splatloc_rt.localizer import Localizer, LocalizerOptions
from splatloc_rt.track import Tracks, follow, start


def _texture(h=240, w=320, seed=0):
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 255, size=(h // 4, w // 4), dtype=np.uint8)
    return cv2.GaussianBlur(cv2.resize(small, (w, h)), (5, 5), 1.0)


def test_tracks_follow_a_known_shift_and_drop_what_vanished():
    g0 = _texture()
    g1 = np.roll(g0, (2, 3), axis=(0, 1))  # 3 px right, 2 px down
    g1[:, :100] = 128  # the left part turns flat: nothing to find there
    pts = np.array([[150, 100], [200, 120], [250, 60], [40, 120]], np.float32)
    t = Tracks(g0, pts, np.array([7, 8, 9, 10]))
    got, ids = follow(t, g1)
    assert list(ids) == [7, 8, 9]
    np.testing.assert_allclose(got, pts[:3] + [3, 2], atol=0.1)


def test_start_keeps_the_inliers_of_a_pose():
    rows = np.array([[1, 2, 5, 1], [3, 4, 6, 0], [5, 6, 7, 1]], np.float32)
    rgb = np.dstack([_texture()] * 3)
    t = start(rgb, rows, 0.9)
    assert list(t.landmark_ids) == [5, 7] and t.confidence == 0.9 and t.age == 0
    np.testing.assert_array_equal(t.points, [[1, 2], [5, 6]])


def _stream(e2e_map, e2e_scene, opts, frames=range(10, 16)):
    seq = e2e_scene.train
    with Localizer.from_file(e2e_map, opts) as loc:
        return [
            loc.localize_for_video(seq[i].rgb, seq.camera, 33.0 * n)
            for n, i in enumerate(frames)
        ]


def test_video_frames_are_tracked_once_confirmed_then_renewed(e2e_map, e2e_scene):
    seq = e2e_scene.train
    opts = LocalizerOptions(video_refresh_frames=3, video_min_tracks=20)
    results = _stream(e2e_map, e2e_scene, opts, range(10, 17))
    # full; full again, agreeing with the tracks (confirmed); three tracked frames;
    # a full localization renews the tracks; the old tracks confirm the new ones
    # on the next frame, which needs no extraction
    tracked = [r.tracked for r in results]
    assert tracked == [False, False, True, True, True, False, True], tracked
    assert "extract" not in results[6].timings_ms
    for i, r in zip(range(10, 17), results, strict=True):
        assert r.success
        dt, dr = pose_error(r.cam_from_world, invert_pose(seq[i].T_wc))
        assert dt < 0.02 and dr < 1.0, (i, dt, dr)
    t = results[2]
    assert "extract" not in t.timings_ms and t.timings_ms["track"] > 0
    assert t.used_prior and t.confidence == results[1].confidence
    # the confirming frame paid for both: its tracks and a full localization
    assert results[1].timings_ms["track"] > 0 and "extract" in results[1].timings_ms


def test_tracks_a_second_pose_disagrees_with_never_localize(
    e2e_map, e2e_scene, monkeypatch
):
    import splatloc_rt.localizer as L

    monkeypatch.setattr(L, "_same_pose", lambda a, b: False)
    opts = LocalizerOptions(video_min_tracks=20)
    results = _stream(e2e_map, e2e_scene, opts)
    assert all(r.success and not r.tracked for r in results)


def test_same_pose_is_within_one_cm_and_one_degree():
    from splatloc_rt.localizer import _same_pose

    a, b = np.eye(4), np.eye(4)
    b[0, 3] = 0.0095
    assert _same_pose(a, b)
    b[0, 3] = 0.0105
    assert not _same_pose(a, b)
    c = np.eye(4)
    c[:3, :3] = cv2.Rodrigues(np.array([0.0, np.radians(1.2), 0.0]))[0]
    assert not _same_pose(a, c)


@pytest.mark.parametrize("name", ["video_min_tracks", "video_refresh_frames"])
def test_bad_tracking_options_are_named(name):
    with pytest.raises(ValueError, match=name):
        LocalizerOptions(**{name: 0})


def test_tracking_off_extracts_every_frame(e2e_map, e2e_scene):
    seq = e2e_scene.train
    opts = LocalizerOptions(video_tracking=False)
    with Localizer.from_file(e2e_map, opts) as loc:
        rs = [loc.localize_for_video(seq[i].rgb, seq.camera, 33.0 * i) for i in (8, 9)]
    assert not any(r.tracked for r in rs) and "extract" in rs[1].timings_ms
