"""Layouts and camera paths: collision-free, smooth, constant speed, overlap modes."""

import numpy as np
import pytest

from splatloc_rt.geometry import is_rigid, rotation_angle_deg
from splatloc_train.synth.generate import build
from splatloc_train.synth.presets import PRESETS, get_preset
from splatloc_train.synth.trajectory import catmull_rom, resample_by_arc_length


@pytest.fixture(scope="module", params=sorted(PRESETS))
def scene(request):
    return build(request.param, 1, with_coverage=False)


def test_paths_are_collision_free_smooth_and_constant_speed(scene):
    plan = scene.scene.plan
    for split, cfg in (("train", scene.preset.train), ("test", scene.preset.test)):
        T = scene.splits[split].T_wc
        assert len(T) == cfg.frames and all(is_rigid(t) for t in T)
        c = T[:, :3, 3]
        assert plan.clearance(c[:, :2]).min() >= 0.3
        assert np.all((c[:, 2] > 0.8) & (c[:, 2] < plan.height - 0.5))
        # Constant speed along the arc; a chord on the tightest allowed turn is
        # shorter by step^2 / (24 r^2).
        chord = 1 - cfg.step_m**2 / (24 * cfg.min_turn_radius**2)
        steps = np.linalg.norm(np.diff(c, axis=0), axis=1)
        assert np.all(steps <= cfg.step_m * (1 + 1e-9))
        assert np.all(steps >= cfg.step_m * chord * (1 - 1e-4))
        rot = rotation_angle_deg(np.swapaxes(T[:-1, :3, :3], 1, 2) @ T[1:, :3, :3])
        assert rot.max() <= cfg.max_rotation_deg and 0.2 < np.median(rot) < 2.5
        # Roughly level camera: image "down" points down in the world.
        assert np.all(T[:, 2, 1] < -0.6)


def test_layout_is_inside_the_space_and_every_surface_unique(scene):
    s = scene.scene
    corners = s.quads[:, 0]
    x0, x1 = s.plan.x_edges[[0, -1]]
    assert np.all((corners[:, 0] >= x0 - 1e-9) & (corners[:, 0] <= x1 + 1e-9))
    assert np.all((corners[:, 2] >= -1e-9) & (corners[:, 2] <= s.plan.height + 1e-9))
    textured = s.materials.source[:, 0] >= 0
    maps = s.materials.uv_to_px[textured, 0].reshape(textured.sum(), -1)
    keys = {
        (int(src), *np.round(m, 6))
        for src, m in zip(s.materials.source[textured, 0], maps, strict=True)
    }
    assert len(keys) == textured.sum()  # no two surfaces share a texture mapping
    plain = (~textured).mean()
    assert 0.0 < plain < 0.5
    if s.plan.rooms > 1:  # every doorway is passable
        assert np.all(s.plan.clearance(s.plan.doors) > 0.35)


def test_overlap_modes_order_the_distance_to_the_training_path():
    dist = {}
    for overlap in ("high", "replica", "low"):
        s = build("room", 2, overlap=overlap, with_coverage=False)
        tr, te = s.splits["train"].T_wc[:, :3, 3], s.splits["test"].T_wc[:, :3, 3]
        d = np.linalg.norm(te[:, None] - tr[None], axis=2).min(axis=1)
        dist[overlap] = np.median(d)
        assert d.min() > 1e-3  # disjoint: no test pose repeats a training pose
    assert dist["high"] < 0.6
    assert dist["high"] < dist["replica"] < dist["low"] + 0.2


def test_spline_interpolates_and_arc_length_resampling_is_exact():
    P = np.array([[0, 0], [1, 0], [1, 2], [3, 3.0]])
    np.testing.assert_allclose(catmull_rom(P, np.arange(4.0), 0.5), P, atol=1e-12)
    dense = catmull_rom(P, np.linspace(0, 3, 5000), 0.5)
    pts = resample_by_arc_length(dense, 0.05, 50)
    # Chords of a curve are a little shorter than its arcs.
    np.testing.assert_allclose(
        np.linalg.norm(np.diff(pts, axis=0), axis=1), 0.05, rtol=3e-3
    )
    with pytest.raises(ValueError, match="m needed"):
        resample_by_arc_length(dense, 1.0, 50)


def test_bad_input_is_explained():
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        get_preset("huge")
    with pytest.raises(ValueError, match="overlap must be one of"):
        build("tiny", 0, overlap="some")
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        build("tiny", -1)
    with pytest.raises(ValueError, match="depth_noise must be one of"):
        build("tiny", 0, depth_noise="tof")
    with pytest.raises(ValueError, match="size must be"):
        build("tiny", 0, size=(8, 8))
