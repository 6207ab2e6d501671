"""Lookups in the fused volume's samples shared by the field and landmark stages."""

from __future__ import annotations

import numpy as np

from ..artifacts import Samples


def fused_descriptors(samples: Samples, points: np.ndarray, k: int = 4) -> np.ndarray:
    """Fused-volume descriptors at ``points``: the normalised mean of the ``k``
    nearest surface samples (about 1 cm apart on the room scene).

    These, not the distilled field, are what baked maps store by default: on the
    room they localize 9-10 points more test frames (README, "Decisions").
    """
    from scipy.spatial import cKDTree

    _, nn = cKDTree(samples.points).query(np.asarray(points, np.float64), k=k)
    d = samples.descriptors[nn.reshape(len(points), -1)].astype(np.float32)
    d = d.mean(axis=1)
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


def one_per_voxel(points: np.ndarray, priority: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of the highest-priority point in each occupied voxel (sorted)."""
    key = np.floor(np.asarray(points, np.float64) / voxel).astype(np.int64)
    order = np.lexsort((-np.asarray(priority), key[:, 2], key[:, 1], key[:, 0]))
    k = key[order]
    first = np.ones(len(k), bool)
    first[1:] = np.any(k[1:] != k[:-1], axis=1)
    return np.sort(order[first])
