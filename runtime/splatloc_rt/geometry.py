"""Pose conventions of the whole toolkit, defined once.

Camera axes are OpenCV (x right, y down, z forward). Datasets and the workspace store
``T_wc`` (camera-to-world, 4x4); the runtime reports ``cam_from_world``
(world-to-camera) like pycolmap/hloc. Quaternions are (w, x, y, z) in every API and
file of ours; formats that store (x, y, z, w) (TUM, scipy) are converted at the edge
with :func:`quat_xyzw_to_wxyz`.
"""

from __future__ import annotations

import numpy as np

# OpenGL/Blender/nerfstudio camera: x right, y up, z backwards. Right-multiplying a
# camera-to-world matrix by this flips between the two conventions (its own inverse).
GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])

# COLMAP (and nerfstudio) put the centre of the top-left pixel at (0.5, 0.5); we put it
# at (0, 0). A principal point in their convention is ours plus this offset.
COLMAP_PIXEL_OFFSET = 0.5


def _as_pose(T: np.ndarray, name: str = "pose") -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must have shape (..., 4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(
            f"{name} contains NaN or Inf; mark such frames invalid instead"
        )
    return T


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 rigid transforms ``[R t; 0 1]`` from rotations (..., 3, 3), translations."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    T = np.zeros((*R.shape[:-2], 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4) by transposition (exact, not solve)."""
    T = _as_pose(T)
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    return make_pose(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def compose(*poses: np.ndarray) -> np.ndarray:
    """Product ``poses[0] @ poses[1] @ ...`` of rigid transforms (broadcasting)."""
    out = _as_pose(poses[0])
    for T in poses[1:]:
        out = out @ _as_pose(T)
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to points (N, 3)."""
    T = _as_pose(T)
    p = np.asarray(points, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from quaternions (..., 4) in (w, x, y, z) order.

    The quaternion is normalised first; a zero quaternion is an error.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ValueError(
            f"quaternion must have 4 components (w, x, y, z), got {q.shape}"
        )
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-12) or not np.all(np.isfinite(q)):
        raise ValueError("quaternion must be finite and non-zero")
    w, x, y, z = np.moveaxis(q / n, -1, 0)
    R = np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return R.reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) in (w, x, y, z) order with w >= 0 from rotations.

    Shepperd's method: pick the largest of (w, x, y, z) to divide by, stable for all
    rotations including 180 degrees.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"rotation must have shape (..., 3, 3), got {R.shape}")
    m = R.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    diag = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    k = np.argmax(diag, axis=1)
    q = np.empty((m.shape[0], 4))
    for case in range(4):
        sel = k == case
        if not np.any(sel):
            continue
        a = m[sel]
        if case == 0:
            s = 2.0 * np.sqrt(1.0 + tr[sel])
            q[sel] = np.stack(
                [
                    0.25 * s,
                    (a[:, 2, 1] - a[:, 1, 2]) / s,
                    (a[:, 0, 2] - a[:, 2, 0]) / s,
                    (a[:, 1, 0] - a[:, 0, 1]) / s,
                ],
                axis=1,
            )
        else:
            i = case - 1
            j, k2 = (i + 1) % 3, (i + 2) % 3
            s = 2.0 * np.sqrt(1.0 + a[:, i, i] - a[:, j, j] - a[:, k2, k2])
            v = np.empty((a.shape[0], 4))
            v[:, 0] = (a[:, k2, j] - a[:, j, k2]) / s
            v[:, 1 + i] = 0.25 * s
            v[:, 1 + j] = (a[:, j, i] + a[:, i, j]) / s
            v[:, 1 + k2] = (a[:, k2, i] + a[:, i, k2]) / s
            q[sel] = v
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return q.reshape(*R.shape[:-2], 4)


def quat_xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    """Reorder scalar-last quaternions (TUM, scipy) to our scalar-first order."""
    return np.roll(np.asarray(q, dtype=np.float64), 1, axis=-1)


def quat_wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """Reorder our scalar-first quaternions to scalar-last (TUM, scipy)."""
    return np.roll(np.asarray(q, dtype=np.float64), -1, axis=-1)


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angle of (..., 3, 3) matrices from the trace, in degrees."""
    R = np.asarray(R, dtype=np.float64)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def camera_center(cam_from_world: np.ndarray) -> np.ndarray:
    """World position of the camera centre, ``-R^T t``."""
    T = _as_pose(cam_from_world)
    return -np.einsum("...ji,...j->...i", T[..., :3, :3], T[..., :3, 3])


def pose_error(
    cam_from_world_est: np.ndarray, cam_from_world_gt: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(translation error in metres, rotation error in degrees) between poses.

    Translation error is the distance between camera centres (as hloc and ACE report
    it), rotation error the trace angle of ``R_est R_gt^T``.
    """
    est = _as_pose(cam_from_world_est, "estimated pose")
    gt = _as_pose(cam_from_world_gt, "ground-truth pose")
    dt = np.linalg.norm(camera_center(est) - camera_center(gt), axis=-1)
    dR = est[..., :3, :3] @ np.swapaxes(gt[..., :3, :3], -1, -2)
    return dt, rotation_angle_deg(dR)


def c2w_opengl_to_opencv(T_wc_gl: np.ndarray) -> np.ndarray:
    """nerfstudio/Blender camera-to-world (OpenGL axes) -> ours (OpenCV axes)."""
    return _as_pose(T_wc_gl) @ GL_FROM_CV


def c2w_opencv_to_opengl(T_wc: np.ndarray) -> np.ndarray:
    """Our camera-to-world (OpenCV axes) -> nerfstudio/Blender (OpenGL axes)."""
    return _as_pose(T_wc) @ GL_FROM_CV


def colmap_image_to_c2w(q_wxyz: np.ndarray, t: np.ndarray) -> np.ndarray:
    """COLMAP ``images.txt`` pose (world-to-camera, q scalar-first) -> ``T_wc``."""
    return invert_pose(make_pose(quat_wxyz_to_matrix(q_wxyz), t))


def c2w_to_colmap_image(T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``T_wc`` -> COLMAP (q_wxyz, t) of the world-to-camera transform."""
    cw = invert_pose(T_wc)
    return matrix_to_quat_wxyz(cw[..., :3, :3]), cw[..., :3, 3]


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``T_wc`` of an OpenCV camera at ``eye`` looking at ``target`` (``up``: world up).

    The camera's -y axis is aligned as closely as possible with ``up``.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    nz = np.linalg.norm(z)
    if nz < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z /= nz
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    nx = np.linalg.norm(x)
    if nx < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to up")
    x /= nx
    y = np.cross(z, x)
    return make_pose(np.stack([x, y, z], axis=1), eye)


def is_rigid(T: np.ndarray, atol: float = 1e-6) -> bool:
    """True when T is a finite 4x4 rigid transform (orthonormal, det +1)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return bool(
        np.allclose(R @ R.T, np.eye(3), atol=atol)
        and abs(np.linalg.det(R) - 1.0) < atol
        and np.allclose(T[3], [0, 0, 0, 1], atol=atol)
    )
