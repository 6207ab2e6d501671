"""Pose and camera conventions: round trips, known answers, and errors on bad input."""

import numpy as np
import pytest

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import (
    c2w_opencv_to_opengl,
    c2w_opengl_to_opencv,
    c2w_to_colmap_image,
    camera_center,
    colmap_image_to_c2w,
    compose,
    invert_pose,
    is_rigid,
    look_at,
    make_pose,
    matrix_to_quat_wxyz,
    pose_error,
    quat_wxyz_to_matrix,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
    transform_points,
)


def random_poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    R = quat_wxyz_to_matrix(rng.normal(size=(n, 4)))
    return make_pose(R, rng.uniform(-5, 5, size=(n, 3)))


def test_quaternion_round_trip_1e9():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(5000, 4))
    # include the 180-degree rotations where naive formulas divide by ~0
    q[:4] = [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 1, 1, 0]]
    R = quat_wxyz_to_matrix(q)
    q2 = matrix_to_quat_wxyz(R)
    qn = q / np.linalg.norm(q, axis=1, keepdims=True)
    qn *= np.where(qn[:, :1] < 0, -1.0, 1.0)
    # q and -q are the same rotation; w >= 0 fixes the sign except at w == 0
    same = np.minimum(np.abs(q2 - qn).max(1), np.abs(q2 + qn).max(1))
    assert same.max() < 1e-9
    assert np.abs(quat_wxyz_to_matrix(q2) - R).max() < 1e-9
    assert np.all(q2[:, 0] >= 0)


def test_quaternion_known_answer():
    # 90 degrees about z: x -> y
    c = np.sqrt(0.5)
    R = quat_wxyz_to_matrix([c, 0, 0, c])
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    assert np.allclose(quat_xyzw_to_wxyz([0, 0, c, c]), [c, 0, 0, c])
    assert np.allclose(quat_wxyz_to_xyzw([c, 0, 0, c]), [0, 0, c, c])


def test_rotation_matrices_are_orthonormal():
    for T in random_poses(200):
        assert is_rigid(T, atol=1e-12)


def test_pose_inverse_and_compose_round_trip():
    T = random_poses(500, seed=2)
    I4 = compose(T, invert_pose(T))
    assert np.abs(I4 - np.eye(4)).max() < 1e-9
    assert np.abs(invert_pose(invert_pose(T)) - T).max() < 1e-9
    assert np.abs(invert_pose(T) - np.linalg.inv(T)).max() < 1e-9


def test_transform_points_matches_homogeneous():
    T = random_poses(1, seed=3)[0]
    p = np.random.default_rng(3).normal(size=(10, 3))
    ph = np.c_[p, np.ones(10)] @ T.T
    assert np.allclose(transform_points(T, p), ph[:, :3], atol=1e-12)


def test_pose_error_known_answers():
    T = random_poses(1, seed=4)[0]
    dt, dr = pose_error(T, T)
    assert dt < 1e-12 and dr < 1e-6
    # move the camera centre by 3 cm and rotate by 2 degrees about its optical axis
    a = np.radians(2.0)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    T_wc = invert_pose(T)
    T_wc2 = T_wc @ make_pose(Rz, [0.0, 0.0, 0.0])
    T_wc2[:3, 3] += [0.03, 0, 0]
    dt, dr = pose_error(invert_pose(T_wc2), T)
    assert dt == pytest.approx(0.03, abs=1e-12)
    assert dr == pytest.approx(2.0, abs=1e-9)
    assert np.allclose(camera_center(invert_pose(T_wc2)), T_wc2[:3, 3])


def test_opengl_round_trip_and_axes():
    T = random_poses(100, seed=5)
    assert np.abs(c2w_opengl_to_opencv(c2w_opencv_to_opengl(T)) - T).max() < 1e-12
    # an OpenGL camera looks along its -z axis, an OpenCV one along +z
    gl = c2w_opencv_to_opengl(T)
    assert np.allclose(-gl[:, :3, 2], T[:, :3, 2])


def test_colmap_round_trip_and_pixel_offset():
    T_wc = random_poses(100, seed=6)
    q, t = c2w_to_colmap_image(T_wc)
    assert np.abs(colmap_image_to_c2w(q, t) - T_wc).max() < 1e-9
    cam = Camera(320, 320, 319.5, 239.5, 640, 480)
    assert cam.to_colmap() == (320, 320, 320.0, 240.0)
    assert Camera.from_colmap(*cam.to_colmap(), 640, 480) == cam


def test_look_at_opencv_axes():
    T = look_at([0, 0, 1.5], [2, 0, 1.5], up=[0, 0, 1])
    assert is_rigid(T)
    assert np.allclose(T[:3, 2], [1, 0, 0])  # forward
    assert np.allclose(T[:3, 1], [0, 0, -1])  # image down is world down
    with pytest.raises(ValueError, match="parallel to up"):
        look_at([0, 0, 0], [0, 0, 1], up=[0, 0, 1])


def test_camera_project_backproject_round_trip():
    cam = Camera(500.0, 510.0, 319.5, 239.5, 640, 480)
    rng = np.random.default_rng(7)
    uv = rng.uniform(0, 639, size=(1000, 2))
    z = rng.uniform(0.3, 8, size=1000)
    uv2, z2 = cam.project(cam.backproject(uv, z))
    assert np.abs(uv2 - uv).max() < 1e-9 and np.abs(z2 - z).max() < 1e-12
    # the principal point projects the optical axis; behind-camera points give NaN
    uv0, _ = cam.project(np.array([[0, 0, 2.0], [0, 0, -1.0]]))
    assert np.allclose(uv0[0], [319.5, 239.5]) and np.all(np.isnan(uv0[1]))


def test_camera_backproject_depth_and_scaling():
    cam = Camera(320, 320, 319.5, 239.5, 640, 480)
    depth = np.zeros((480, 640), np.float32)
    depth[239, 319] = 2.0
    pts, idx = cam.backproject_depth(depth)
    assert idx.tolist() == [239 * 640 + 319]
    assert np.allclose(pts, [[-0.5 / 320 * 2, -0.5 / 320 * 2, 2.0]])
    half = cam.scaled(320, 240)
    assert (half.fx, half.cx, half.cy) == (160.0, 159.5, 119.5)
    assert np.allclose(cam.K, [[320, 0, 319.5], [0, 320, 239.5], [0, 0, 1]])
    assert Camera.from_K(cam.K, 640, 480) == cam


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"fx": -1.0}, "positive"),
        ({"fy": float("nan")}, "finite"),
        ({"width": 0}, "positive integer"),
        ({"height": 2.5}, "positive integer"),
    ],
)
def test_camera_rejects_bad_intrinsics(kwargs, match):
    args = {"fx": 320, "fy": 320, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        Camera(**args)


def test_camera_checks_images():
    cam = Camera(320, 320, 159.5, 119.5, 320, 240)
    cam.check_image(np.zeros((240, 320, 3), np.uint8))
    cam.check_image(np.zeros((240, 320), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        cam.check_image(np.zeros((240, 320, 3), np.float32))
    with pytest.raises(ValueError, match="camera is 320x240"):
        cam.check_image(np.zeros((480, 640, 3), np.uint8))
    with pytest.raises(ValueError, match="HxWx3"):
        cam.check_image(np.zeros((240, 320, 4), np.uint8))
    with pytest.raises(ValueError, match="finite"):
        cam.check_depth(np.full((240, 320), np.nan, np.float32))


def test_pose_rejects_non_finite_and_bad_shape():
    with pytest.raises(ValueError, match="NaN or Inf"):
        invert_pose(np.full((4, 4), np.inf))
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 4\)"):
        invert_pose(np.eye(3))
    with pytest.raises(ValueError, match="non-zero"):
        quat_wxyz_to_matrix([0, 0, 0, 0])
