"""2D-3D descriptor matching: mutual nearest neighbours on cosine + ratio test.

Replaces the official code's Hungarian assignment (O(n^3), and it hands
zero-similarity pairs to RANSAC) with the usual hloc-style mutual check.
"""

from __future__ import annotations

import numpy as np


def match_mutual(
    query: np.ndarray,
    landmarks: np.ndarray,
    *,
    ratio: float = 0.9,
    min_similarity: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Match unit descriptors query (M, D) to landmarks (N, D).

    A pair (i, j) is kept when j is i's nearest landmark, i is j's nearest query, the
    cosine similarity is >= ``min_similarity`` and the distance ratio to i's second
    nearest landmark is < ``ratio`` (distances on the unit sphere, sqrt(2 - 2 cos);
    ratio >= 1 disables the test). Returns (query idx, landmark idx, similarity).
    """
    q = np.asarray(query, dtype=np.float32)
    lm = np.asarray(landmarks, dtype=np.float32)
    if q.ndim != 2 or lm.ndim != 2 or q.shape[1] != lm.shape[1]:
        raise ValueError(
            f"descriptors must be (M, D) and (N, D) with one D: {q.shape}, {lm.shape}"
        )
    empty = np.zeros(0, np.int64)
    if len(q) == 0 or len(lm) == 0:
        return empty, empty, np.zeros(0, np.float32)
    sim = q @ lm.T
    nn = np.argmax(sim, axis=1)
    best = sim[np.arange(len(q)), nn]
    keep = np.argmax(sim, axis=0)[nn] == np.arange(len(q))
    keep &= best >= min_similarity
    if ratio < 1.0 and lm.shape[0] > 1:
        second = np.partition(sim, -2, axis=1)[:, -2]
        d1 = np.sqrt(np.maximum(2.0 - 2.0 * best, 0.0))
        d2 = np.sqrt(np.maximum(2.0 - 2.0 * second, 0.0))
        keep &= d1 < ratio * d2
    qi = np.flatnonzero(keep)
    return qi, nn[qi].astype(np.int64), best[qi]
