"""Ray caster, textures and sensor models against known answers."""

import numpy as np
import pytest

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import look_at
from splatloc_train.synth.raycast import (
    Atlas,
    Lights,
    Materials,
    cast,
    make_quads,
    projector_shadow,
)
from splatloc_train.synth.sensor import (
    KinectConfig,
    SensorConfig,
    develop,
    kinect_depth,
    vignette,
)

CAM = Camera(100.0, 100.0, 39.5, 29.5, 80, 60)
EYE = np.eye(4)  # camera at the origin looking along +z (OpenCV axes = world axes)


def wall(z: float, x0: float = -50.0, x1: float = 50.0) -> np.ndarray:
    """A rectangle in the plane z = const spanning x0..x1 (and a huge y range)."""
    return make_quads([x0, -50.0, z], [x1 - x0, 0.0, 0.0], [0.0, 100.0, 0.0])


def test_depth_of_a_facing_wall_is_exact_planar_z():
    hits = cast(wall(2.5), CAM, EYE)
    assert np.all(hits.quad == 0)
    np.testing.assert_allclose(hits.depth, 2.5, rtol=0, atol=1e-6)
    # Incidence: cos = 1 / |ray| for a ray (x, y, 1).
    u, v = np.meshgrid(np.arange(80), np.arange(60))
    ray = np.sqrt(((u - 39.5) / 100) ** 2 + ((v - 29.5) / 100) ** 2 + 1)
    np.testing.assert_allclose(hits.cos_incidence, 1 / ray, atol=1e-6)


def test_depth_of_a_tilted_wall_and_a_moved_camera():
    # Plane x + z = 3 seen from a camera at (0, 0, -1) looking at +z: along the ray
    # (xn, yn, 1) from the centre, z_cam solves xn*z + (z - 1) = 3.
    quad = make_quads([4.0, -5.0, -1.0], [-8.0, 0.0, 8.0], [0.0, 10.0, 0.0])
    T = np.eye(4)
    T[2, 3] = -1.0
    hits = cast(quad, CAM, T)
    xn = (np.arange(80) - 39.5) / 100
    expect = np.broadcast_to(4.0 / (1 + xn), (60, 80))
    np.testing.assert_allclose(hits.depth, expect, rtol=1e-6)


def test_nearest_surface_wins_and_misses_are_zero():
    quads = np.concatenate([wall(3.0), wall(1.0, 0.0, 50.0)])
    hits = cast(quads, CAM, EYE)
    # Pixel centres with x > 0 see the near half-plane.
    right = (np.arange(80) - 39.5) > 0
    assert np.all(hits.quad[:, right] == 1) and np.all(hits.quad[:, ~right] == 0)
    np.testing.assert_allclose(hits.depth[:, right], 1.0, atol=1e-6)
    behind = cast(wall(-1.0), CAM, EYE)
    assert np.all(behind.depth == 0) and np.all(behind.quad == -1)


def test_near_clipped_binning_keeps_quads_that_cross_the_camera_plane():
    # A floor passing under the camera (from behind it to far ahead) must be hit.
    floor = make_quads([-5.0, 1.0, -5.0], [10.0, 0.0, 0.0], [0.0, 0.0, 15.0])
    T = look_at([0, 0, 0], [0, 1.0, 3.0], [0, -1.0, 0])
    hits = cast(floor, CAM, T)
    assert (hits.depth > 0).mean() > 0.4
    lower = hits.depth[-1]  # bottom row looks most steeply at the floor
    assert np.all(lower > 0)


def _flat_scene(albedo: float):
    quads = wall(2.0)
    mats = Materials(
        source=np.full((1, 2), -1, np.int32),
        uv_to_px=np.zeros((1, 2, 2, 3)),
        mix=np.zeros(1, np.float32),
        tint=np.full((1, 3), albedo, np.float32),
        room=np.zeros(1, np.int32),
    )
    atlas = Atlas(
        np.zeros((1, 3), np.float32),
        np.zeros(1, np.int64),
        np.ones(1, np.int64),
        np.ones(1, np.int64),
    )
    return quads, mats, atlas


def test_lambert_shading_known_answer_and_supersampling_of_flat_colour():
    quads, mats, atlas = _flat_scene(0.5)
    lights = Lights(
        np.array([[0.0, 0.0, 0.0]]),
        np.ones((1, 3), np.float32),
        np.zeros(1, np.int32),
        0.1,
    )
    for ss in (1, 2):
        h = cast(
            quads, CAM, EYE, materials=mats, atlas=atlas, lights=lights, supersample=ss
        )
        # At the image centre the light is 2 m straight ahead: 0.5 (0.1 + 1/(1 + 0.4)).
        centre = h.radiance[29:31, 39:41].mean()
        assert centre == pytest.approx(0.5 * (0.1 + 1 / 1.4), rel=2e-3)
    # Lights of another room do not shine through walls.
    dark = Lights(lights.position, lights.rgb, np.ones(1, np.int32), 0.1)
    h = cast(quads, CAM, EYE, materials=mats, atlas=atlas, lights=dark)
    np.testing.assert_allclose(h.radiance, 0.05, rtol=1e-5)


def test_texture_lookup_is_bilinear_and_wraps():
    quads = wall(2.0)
    # A 2x1 texture (black, white) stretched so texel x = 10 a over the quad.
    atlas = Atlas(
        np.array([[0, 0, 0], [1, 1, 1]], np.float32),
        np.zeros(1, np.int64),
        np.array([2], np.int64),
        np.ones(1, np.int64),
    )
    m = np.zeros((1, 2, 2, 3))
    m[0, 0, 0, 0] = 10.0
    mats = Materials(
        np.array([[0, -1]], np.int32), m, np.zeros(1, np.float32),
        np.ones((1, 3), np.float32), np.zeros(1, np.int32),
    )  # fmt: skip
    lights = Lights(
        np.zeros((0, 3)), np.zeros((0, 3), np.float32), np.zeros(0, np.int32), 1.0
    )
    h = cast(quads, CAM, EYE, materials=mats, atlas=atlas, lights=lights)
    # a = (x + 50) / 100 with x = 2 (u - 39.5) / 100; texel x = 10 a, period 2 texels.
    u = np.arange(80)
    x = 10 * ((2 * (u - 39.5) / 100) + 50) / 100 - 0.5
    frac = x - np.floor(x)
    expect = np.where(np.floor(x) % 2 == 0, frac, 1 - frac)
    np.testing.assert_allclose(h.radiance[30, :, 0], expect, atol=1e-5)


def test_projector_shadow_band_width_matches_geometry():
    # An occluder at z1 covering x > 0 in front of a wall at z2: a projector b along
    # +x leaves a shadow band of fx * b * (1/z1 - 1/z2) pixels on the visible wall.
    z1, z2, b = 1.0, 2.0, 0.3
    cam = Camera(100.0, 100.0, 99.5, 29.5, 200, 60)
    quads = np.concatenate([wall(z2), wall(z1, 0.0, 50.0)])
    hits = cast(quads, cam, EYE)
    shadow = projector_shadow(quads, cam, EYE, hits, b)
    row, on_wall = shadow[30], hits.quad[30] == 0
    # The projector cannot see the left strip of fx * b / z2 = 15 pixels.
    assert row[:15].all() and not row[15:50].any()
    band = np.flatnonzero(row[50:] & on_wall[50:]) + 50
    width = 100 * b * (1 / z1 - 1 / z2)
    assert abs(len(band) - width) <= 1
    # The band ends at the occluder's edge; the occluder itself is lit.
    assert band.max() == np.flatnonzero(on_wall).max()
    assert not np.any(row[~on_wall])


def test_bad_input_is_explained():
    with pytest.raises(ValueError, match="orthogonal"):
        make_quads([0, 0, 0], [1, 0, 0], [1, 1, 0])
    with pytest.raises(ValueError, match="T_wc must be a finite 4x4"):
        cast(wall(1.0), CAM, np.eye(3))
    with pytest.raises(ValueError, match="supersample"):
        cast(wall(1.0), CAM, EYE, supersample=0)
    _, mats, _ = _flat_scene(0.5)
    with pytest.raises(ValueError, match="together"):
        cast(wall(1.0), CAM, EYE, materials=mats)


def test_develop_applies_gain_vignette_gamma_and_noise():
    rng = np.random.default_rng(0)
    cfg = SensorConfig()
    rad = np.full((60, 80, 3), 0.25, np.float32)
    vig = vignette(80, 60, cfg.vignetting)
    assert vig[29:31, 39:41].min() > 0.999 and vig[0, 0] == pytest.approx(0.7)
    img = develop(rad, 1.0, np.ones(3), vig, cfg, rng)
    assert img.dtype == np.uint8 and img.shape == (60, 80, 3)
    centre = img[25:35, 35:45].astype(float).mean()
    assert centre == pytest.approx(255 * 0.25 ** (1 / 2.2), abs=1.5)
    corner = 255 * (0.25 * vig[:3, :3].mean()) ** (1 / 2.2)  # vignetting
    assert img[:3, :3].mean() == pytest.approx(corner, abs=2.0)
    assert img[25:35, 35:45].std() > 1.0  # noise
    same = develop(rad, 1.0, np.ones(3), vig, cfg, np.random.default_rng(0))
    np.testing.assert_array_equal(img, same)


def test_kinect_depth_is_quantised_in_disparity_and_drops_out():
    rng = np.random.default_rng(1)
    cfg = KinectConfig(speckle=0.0, lateral_sigma=0.0)
    z = np.full((60, 80), 2.0, np.float32)
    z[:, 40:] = 1.0  # a step edge
    z[:5] = 8.0  # beyond range
    cos = np.ones_like(z)
    cos[50:] = 0.1  # grazing
    shadow = np.zeros(z.shape, bool)
    shadow[20:22, 10:12] = True
    d = kinect_depth(z, cos, shadow, cfg, rng)
    valid = d > 0
    disp = cfg.focal_px * cfg.baseline / d[valid]
    np.testing.assert_allclose(disp * 8, np.round(disp * 8), atol=2e-3)
    assert (
        not valid[:5].any() and not valid[50:].any() and not valid[20:22, 10:12].any()
    )
    assert valid[10:40, 41:].mean() > 0.9
    assert valid[10:40, 39:41].mean() < 0.5  # discontinuity band (30 % kept)
    rel = np.abs(d[10:40, 41:][valid[10:40, 41:]] - 1.0)
    assert np.median(rel) < 0.01
