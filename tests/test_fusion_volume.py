"""Sparse TSDF + descriptor fusion: known-answer planes, averaging, memory, errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import look_at
from splatloc_train.fusion import FeatureVolume, FusionConfig

CAM = Camera(200.0, 200.0, 79.5, 59.5, 160, 120)
VOXEL = 0.02
# A tilted plane n.x = c, not aligned with the voxel grid.
NORMAL = np.array([0.15, -0.1, 1.0]) / np.linalg.norm([0.15, -0.1, 1.0])
OFFSET = 2.013
EYES = [(0.0, 0.0, 0.0), (0.25, 0.1, 0.1), (-0.2, -0.15, 0.05)]


def render_plane(T_wc, normal=NORMAL, offset=OFFSET):
    """Planar depth (H, W) float32 and world points (H, W, 3) of a plane."""
    v, u = np.mgrid[0 : CAM.height, 0 : CAM.width].astype(np.float64)
    rays = np.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, np.ones_like(u)], -1)
    dirs = rays @ T_wc[:3, :3].T
    t = (offset - normal @ T_wc[:3, 3]) / (dirs @ normal)
    return t.astype(np.float32), T_wc[:3, 3] + t[..., None] * dirs


def pose(eye, target=(0.0, 0.0, 2.0)):
    return look_at(np.array(eye, float), np.array(target), np.array([0.0, -1.0, 0.0]))


D = 12
_W = np.random.default_rng(3).normal(size=(3, D)) * 1.5
_PHASE = np.random.default_rng(4).uniform(0, 2 * np.pi, D)


def smooth_descriptor(p):
    """A smooth unit-vector field with negative components."""
    d = np.sin(p @ _W + _PHASE)
    return (d / np.linalg.norm(d, axis=-1, keepdims=True)).astype(np.float32)


def gray(value=100):
    return np.full((CAM.height, CAM.width, 3), value, np.uint8)


def fused_plane(eyes=EYES, config=None, dim=D):
    vol = FeatureVolume(dim, config or FusionConfig(voxel_size=VOXEL))
    for eye in eyes:
        T = pose(eye)
        depth, pts = render_plane(T)
        desc = np.tile(smooth_descriptor(pts), (1, 1, -(-dim // D)))[..., :dim]
        vol.integrate(depth, T, CAM, desc, gray())
    return vol


def plane_distance(p):
    return p @ NORMAL - OFFSET


def test_tsdf_zero_crossing_within_half_voxel():
    vol = fused_plane()
    # Voxel columns along z over the central region; find the sign change.
    xs = np.arange(-10, 11) * VOXEL
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    z_plane = (OFFSET - NORMAL[0] * X - NORMAL[1] * Y) / NORMAL[2]
    k = np.arange(-2, 3)
    zs = (np.round(z_plane / VOXEL)[..., None] + k) * VOXEL  # [21, 21, 5]
    pts = np.stack(np.broadcast_arrays(X[..., None], Y[..., None], zs), -1)
    tsdf, w = vol.voxel_values(pts.reshape(-1, 3))
    tsdf, w = tsdf.reshape(zs.shape), w.reshape(zs.shape)
    # tsdf falls from + (camera side, small z) to - behind the plane.
    crossing = (tsdf[..., :-1] > 0) & (tsdf[..., 1:] <= 0)
    assert np.all(crossing.sum(-1) == 1)
    i = np.argmax(crossing, axis=-1)[..., None]
    a = np.take_along_axis(tsdf, i, -1)[..., 0]
    b = np.take_along_axis(tsdf, i + 1, -1)[..., 0]
    assert np.all(np.take_along_axis(w, i, -1) > 0)
    assert np.all(np.take_along_axis(w, i + 1, -1) > 0)
    z0 = np.take_along_axis(zs, i, -1)[..., 0] + VOXEL * a / (a - b)
    assert np.max(np.abs(z0 - z_plane)) < VOXEL / 2


def test_surface_vertices_on_plane_and_normals_face_cameras():
    vol = fused_plane()
    surf = vol.extract_surface()
    assert len(surf.vertices) > 1000 and len(surf.faces) > 1000
    assert np.max(np.abs(plane_distance(surf.vertices))) < VOXEL / 2
    # Normals point to free space: towards the cameras, i.e. against NORMAL.
    cos = surf.normals @ NORMAL
    assert np.all(cos < -0.98) and np.median(cos) < -0.999
    assert surf.valid.all()


def test_fused_descriptor_equals_input_where_one_view_sees_it():
    vol = fused_plane(eyes=EYES[:1])
    surf = vol.extract_surface()
    # The mesh covers the image's footprint on the plane (a quadrilateral).
    _, pts = render_plane(pose(EYES[0]))
    c = pts[[0, 0, -1, -1], [0, -1, -1, 0]]
    quad = 0.5 * np.linalg.norm(np.cross(c[2] - c[0], c[3] - c[1]))
    assert 0.95 * quad < surf.area < 1.01 * quad
    cos = np.sum(surf.descriptors * smooth_descriptor(surf.vertices), axis=1)
    assert np.min(cos) > 0.999
    assert np.allclose(np.linalg.norm(surf.descriptors, axis=1), 1.0, atol=1e-5)
    assert np.all(surf.colors == 100)


def test_constant_descriptor_with_negative_components_is_kept_exactly():
    desc = np.linspace(-1.0, 0.6, D).astype(np.float32)
    desc /= np.linalg.norm(desc)
    vol = FeatureVolume(D, FusionConfig(voxel_size=VOXEL))
    for eye in EYES:
        T = pose(eye)
        depth, _ = render_plane(T)
        vol.integrate(depth, T, CAM, np.broadcast_to(desc, (*depth.shape, D)), gray())
    surf = vol.extract_surface()
    np.testing.assert_allclose(
        surf.descriptors, np.broadcast_to(desc, (len(surf.vertices), D)), atol=1e-6
    )


def test_two_views_average_with_their_weights():
    a = np.zeros(D, np.float32)
    a[0] = 1.0
    b = np.zeros(D, np.float32)
    b[1] = -1.0
    T = pose(EYES[0])
    depth, _ = render_plane(T)
    vol = FeatureVolume(D, FusionConfig(voxel_size=VOXEL))
    vol.integrate(depth, T, CAM, np.broadcast_to(a, (*depth.shape, D)), gray(40))
    vol.integrate(
        depth, T, CAM, np.broadcast_to(b, (*depth.shape, D)), gray(200), weight=3.0
    )
    surf = vol.extract_surface()
    want = (a + 3 * b) / np.linalg.norm(a + 3 * b)
    np.testing.assert_allclose(
        surf.descriptors, np.broadcast_to(want, surf.descriptors.shape), atol=1e-6
    )
    assert np.all(surf.colors == 160)  # (40 + 3 * 200) / 4


def test_regions_are_stitched_seamlessly():
    cfg_small = FusionConfig(voxel_size=VOXEL, chunk_blocks=1)
    cfg_big = FusionConfig(voxel_size=VOXEL, chunk_blocks=32)
    s_small = fused_plane(config=cfg_small).extract_surface()
    s_big = fused_plane(config=cfg_big).extract_surface()
    # Meshing block by block gives the same welded mesh as one big region.
    assert len(s_small.vertices) == len(s_big.vertices)
    assert len(s_small.faces) == len(s_big.faces)
    gap, _ = cKDTree(s_big.vertices).query(s_small.vertices)
    assert gap.max() < 1e-6
    # No boundary edges inside: every interior edge is shared by two faces, so the
    # boundary is only the outline of the observed patch.
    e = np.sort(s_small.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert counts.max() == 2
    assert np.sum(counts == 1) < 0.05 * len(e)


def test_memory_scales_with_surface_not_box():
    one = fused_plane(eyes=EYES[:1], dim=128)
    # The same patch twice, 10 m apart: the bounding box grows ~1000x in volume.
    two = fused_plane(eyes=EYES[:1], dim=128)
    T = pose((10.0, 0.0, 0.0), (10.0, 0.0, 2.0))
    depth, _ = render_plane(T, np.array([0.0, 0.0, 1.0]), 2.0)
    two.integrate(depth, T, CAM, np.ones((*depth.shape, 128), np.float32), gray())
    assert 1.5 < two.num_blocks / one.num_blocks < 2.5
    assert 1.5 < two.memory_bytes / one.memory_bytes < 2.5
    # Descriptors only in the truncation band: far fewer slots than block voxels.
    assert one.num_feature_slots < 0.5 * one.num_blocks * 8**3
    per_m2 = one.memory_bytes / one.extract_surface().area
    assert per_m2 < 12e6  # ~6 MB/m^2 for 128-D descriptors at 2 cm


def test_sample_surface_points_are_on_the_plane_with_input_descriptors():
    vol = fused_plane()
    rng = np.random.default_rng(0)
    s = vol.sample_surface(5000, rng)
    assert s.points.shape == (5000, 3) and s.descriptors.shape == (5000, D)
    assert np.max(np.abs(plane_distance(s.points))) < VOXEL / 2
    cos = np.sum(s.descriptors * smooth_descriptor(s.points), axis=1)
    assert np.min(cos) > 0.999
    assert np.all(s.normals @ NORMAL < -0.98)


def test_bad_input_is_rejected_with_a_clear_message():
    vol = FeatureVolume(D)
    T = pose(EYES[0])
    depth, pts = render_plane(T)
    desc = smooth_descriptor(pts)
    with pytest.raises(ValueError, match="descriptors must have shape"):
        vol.integrate(depth, T, CAM, desc[..., :5], gray())
    with pytest.raises(ValueError, match="descriptors must have shape"):
        vol.integrate(depth, T, CAM, desc[::2, ::2], gray())
    with pytest.raises(ValueError, match="finite"):
        bad = desc.copy()
        bad[0, 0, 0] = np.nan
        vol.integrate(depth, T, CAM, bad, gray())
    with pytest.raises(ValueError, match="T_wc must be a finite rigid"):
        vol.integrate(depth, 2 * T, CAM, desc, gray())
    with pytest.raises(ValueError, match="depth must be float"):
        vol.integrate((depth * 1000).astype(np.uint16), T, CAM, desc, gray())
    with pytest.raises(ValueError, match="rgb must be HxWx3"):
        vol.integrate(depth, T, CAM, desc, gray()[..., 0])
    with pytest.raises(ValueError, match="weight"):
        vol.integrate(depth, T, CAM, desc, gray(), weight=0.0)
    with pytest.raises(ValueError, match="empty"):
        vol.extract_surface()
    with pytest.raises(ValueError, match="descriptor_dim"):
        FeatureVolume(0)
    with pytest.raises(ValueError, match="voxel_size"):
        FusionConfig(voxel_size=-1.0)
    vol.integrate(depth, T, CAM, desc, gray())
    with pytest.raises(ValueError, match="rng must be"):
        vol.sample_surface(10, 0)
    with pytest.raises(ValueError, match="points must be"):
        vol.interpolate(np.zeros((4, 2)))
