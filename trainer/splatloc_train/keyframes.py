"""Keyframes: which training frames map the scene, their key points, and the keyframe
database (pose, intrinsics, global descriptor, visible landmarks) the runtime retrieves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import invert_pose

from .data import Sequence


def select_keyframes(sequence: Sequence, step: int) -> np.ndarray:
    """Every ``step``-th frame with a valid pose (SplatLoc trains on ``[::5]``)."""
    if step < 1:
        raise ValueError(f"keyframe step must be >= 1, got {step}")
    idx = np.flatnonzero(sequence.valid)[::step]
    if len(idx) == 0:
        raise ValueError("the training sequence has no frame with a valid pose")
    return idx


@dataclass(frozen=True)
class KeyPoints:
    """3D points spawned by one keyframe: key points (score above the threshold, all
    of them) and a random 1/``subsample`` of the other pixels with depth."""

    xyz: np.ndarray
    """(N, 3) float32 world positions."""
    score: np.ndarray
    """(N,) float32 extractor score at the spawning pixel."""
    is_key: np.ndarray
    """(N,) bool, True for key points (candidates for landmarks)."""
    uv: np.ndarray
    """(N, 2) float32 spawning pixel."""


def spawn_points(
    depth: np.ndarray,
    score: np.ndarray,
    T_wc: np.ndarray,
    camera: Camera,
    *,
    threshold: float,
    subsample: int,
    rng: np.random.Generator,
) -> KeyPoints:
    """Back-project key pixels (score > threshold) and a 1/subsample of the others."""
    depth = camera.check_depth(depth)
    score = np.asarray(score, np.float32)
    if score.shape != depth.shape:
        raise ValueError(f"score map {score.shape} must match depth {depth.shape}")
    flat_d, flat_s = depth.ravel(), score.ravel()
    valid = flat_d > 0
    key = valid & (flat_s > threshold)
    rest = np.flatnonzero(valid & ~key)
    extra = rest[rng.random(len(rest)) < 1.0 / subsample]
    idx = np.concatenate([np.flatnonzero(key), np.sort(extra)])
    v, u = np.divmod(idx, camera.width)
    uv = np.stack([u, v], axis=1).astype(np.float64)
    pc = camera.backproject(uv, flat_d[idx])
    xyz = pc @ T_wc[:3, :3].T + T_wc[:3, 3]
    is_key = np.zeros(len(idx), bool)
    is_key[: int(key.sum())] = True
    return KeyPoints(xyz.astype(np.float32), flat_s[idx], is_key, uv.astype(np.float32))


def visible_landmarks(
    points_w: np.ndarray,
    T_wc: np.ndarray,
    camera: Camera,
    depth: np.ndarray,
    tolerance: float,
) -> np.ndarray:
    """Indices of points that project into the image and agree with its depth
    (|z - depth| < tolerance): the landmarks this keyframe sees."""
    T = invert_pose(T_wc)
    pc = np.asarray(points_w, np.float64) @ T[:3, :3].T + T[:3, 3]
    uv, z = camera.project(pc)
    inside = (z > 0) & camera.in_image(uv)
    ids = np.flatnonzero(inside)
    u = np.clip(np.rint(uv[ids, 0]).astype(np.int64), 0, camera.width - 1)
    v = np.clip(np.rint(uv[ids, 1]).astype(np.int64), 0, camera.height - 1)
    d = depth[v, u]
    return ids[(d > 0) & (np.abs(d - z[ids]) < tolerance)]


def to_csr(lists: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Lists of ids -> (offsets (K+1,) uint32, indices uint32), the map's CSR form."""
    offsets = np.zeros(len(lists) + 1, np.int64)
    offsets[1:] = np.cumsum([len(x) for x in lists])
    if offsets[-1] >= 2**32:
        raise ValueError("too many visibility entries for uint32 offsets")
    idx = np.concatenate(lists) if lists else np.zeros(0)
    return offsets.astype(np.uint32), idx.astype(np.uint32)
