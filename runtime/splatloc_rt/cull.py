"""Frustum culling: which landmarks can the query see?

Two sources of candidates, as the runtime needs them: the visibility lists (CSR) of the
retrieved keyframes, or a projection of all landmarks into a prior pose (video mode).
"""

from __future__ import annotations

import numpy as np

from .camera import Camera


def visible_from_keyframes(
    offsets: np.ndarray, indices: np.ndarray, keyframes: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Union of the keyframes' visible-landmark lists.

    Returns (landmark ids ascending, how many of the given keyframes see each). The
    CSR arrays are trusted: the map reader validated offsets and index ranges.
    """
    kf = np.asarray(keyframes, dtype=np.int64)
    if kf.size and (kf.min() < 0 or kf.max() >= len(offsets) - 1):
        raise ValueError(f"keyframe ids must be in [0, {len(offsets) - 1})")
    if kf.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    parts = [indices[offsets[k] : offsets[k + 1]] for k in kf]
    ids, counts = np.unique(np.concatenate(parts).astype(np.int64), return_counts=True)
    return ids, counts


def in_frustum(
    points_w: np.ndarray,
    cam_from_world: np.ndarray,
    camera: Camera,
    *,
    margin_px: float = 0.0,
    near: float = 0.05,
    far: float = np.inf,
) -> np.ndarray:
    """Mask of world points (N, 3) that project into the image (grown by a margin)
    with depth in (near, far)."""
    p = np.asarray(points_w, dtype=np.float64)
    T = np.asarray(cam_from_world, dtype=np.float64)
    pc = p @ T[:3, :3].T + T[:3, 3]
    z = pc[:, 2]
    ok = (z > near) & (z < far)
    uv, _ = camera.project(pc)
    return ok & camera.in_image(uv, margin=margin_px)


def limit(ids: np.ndarray, priority: np.ndarray, max_count: int) -> np.ndarray:
    """Keep at most ``max_count`` ids, highest priority first (ties by lower id);
    the result is sorted by id so downstream caches see a stable order."""
    ids = np.asarray(ids)
    if max_count < 1:
        raise ValueError(f"max_count must be >= 1, got {max_count}")
    if len(ids) <= max_count:
        return ids
    order = np.lexsort((ids, -np.asarray(priority, dtype=np.float64)))
    return np.sort(ids[order[:max_count]])
