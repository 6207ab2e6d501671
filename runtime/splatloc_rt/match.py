"""2D-3D descriptor matching: nearest neighbours on cosine, with optional mutual
check and ratio test.

Replaces the official code's Hungarian assignment (O(n^3), and it hands
zero-similarity pairs to RANSAC). The runtime's default is plain nearest neighbour
above a similarity floor: landmarks sit a few centimetres apart and ALIKED's dense
descriptors vary smoothly, so the mutual check and the ratio test drop more right
matches than wrong ones (README, "Matching").
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Matches(NamedTuple):
    """Nearest-neighbour matches, one row per kept query keypoint."""

    query: np.ndarray
    """(K,) int64 query keypoint indices."""
    landmark: np.ndarray
    """(K,) int64 landmark indices."""
    similarity: np.ndarray
    """(K,) float32 cosine similarity of the pair."""
    margin: np.ndarray
    """(K,) float32 similarity minus that of the query's second most similar
    landmark (1 + similarity with a single landmark): how distinctive the match is,
    the order PROSAC samples best (:class:`~splatloc_rt.localizer.LocalizerOptions`
    ``prosac_order``)."""


def match_descriptors(
    query: np.ndarray,
    landmarks: np.ndarray,
    *,
    mutual: bool = True,
    ratio: float = 0.9,
    min_similarity: float = 0.0,
) -> Matches:
    """Match unit descriptors query (M, D) to landmarks (N, D).

    A pair (i, j) is kept when j is i's nearest landmark, (if ``mutual``) i is j's
    nearest query, the cosine similarity is >= ``min_similarity`` and the distance
    ratio to i's second nearest landmark is < ``ratio`` (distances on the unit sphere,
    sqrt(2 - 2 cos); ratio >= 1 disables the test).
    """
    q = np.asarray(query, dtype=np.float32)
    lm = np.asarray(landmarks, dtype=np.float32)
    if q.ndim != 2 or lm.ndim != 2 or q.shape[1] != lm.shape[1]:
        raise ValueError(
            f"descriptors must be (M, D) and (N, D) with one D: {q.shape}, {lm.shape}"
        )
    empty = np.zeros(0, np.int64)
    if len(q) == 0 or len(lm) == 0:
        none = np.zeros(0, np.float32)
        return Matches(empty, empty, none, none)
    sim = q @ lm.T
    rows = np.arange(len(q))
    nn = np.argmax(sim, axis=1)
    best = sim[rows, nn]
    keep = best >= min_similarity
    if mutual:
        keep &= np.argmax(sim, axis=0)[nn] == rows
    second = np.full(len(q), -1.0, np.float32)
    if lm.shape[0] > 1:
        sim[rows, nn] = -np.inf  # the matrix is ours: no copy for the second best
        second = sim.max(axis=1)
    if ratio < 1.0 and lm.shape[0] > 1:
        d1 = np.sqrt(np.maximum(2.0 - 2.0 * best, 0.0))
        d2 = np.sqrt(np.maximum(2.0 - 2.0 * second, 0.0))
        keep &= d1 < ratio * d2
    qi = np.flatnonzero(keep)
    return Matches(qi, nn[qi].astype(np.int64), best[qi], best[qi] - second[qi])


def match_guided(
    query: np.ndarray,
    query_uv: np.ndarray,
    landmarks: np.ndarray,
    landmark_uv: np.ndarray,
    *,
    radius_px: float,
    min_similarity: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose-guided matching: each query keypoint takes the most similar landmark
    among those projecting within ``radius_px`` of it (projections from a first
    pose estimate; NaN rows = behind the camera). Returns (query idx, landmark idx,
    similarity), at most one landmark per keypoint and one keypoint per landmark.
    """
    q = np.asarray(query, np.float32)
    lm = np.asarray(landmarks, np.float32)
    quv = np.asarray(query_uv, np.float32)
    luv = np.asarray(landmark_uv, np.float32)
    if len(q) != len(quv) or len(lm) != len(luv) or q.shape[1] != lm.shape[1]:
        raise ValueError("query/landmark descriptors and pixels must pair up")
    empty = np.zeros(0, np.int64)
    if len(q) == 0 or len(lm) == 0:
        return empty, empty, np.zeros(0, np.float32)
    luv = np.where(np.isfinite(luv), luv, np.float32(1e9))  # behind the camera
    dx = quv[:, 0, None] - luv[None, :, 0]
    dy = quv[:, 1, None] - luv[None, :, 1]
    qi, li = np.nonzero(dx * dx + dy * dy <= np.float32(radius_px * radius_px))
    if len(qi) == 0:
        return empty, empty, np.zeros(0, np.float32)
    sim = np.einsum("nd,nd->n", q[qi], lm[li])
    keep = sim >= min_similarity
    qi, li, sim = qi[keep], li[keep], sim[keep]
    # best landmark per keypoint, then best keypoint per landmark
    for by_query in (True, False):
        key = qi if by_query else li
        order = np.lexsort((-sim, key))
        first = np.ones(len(order), bool)
        first[1:] = key[order][1:] != key[order][:-1]
        sel = np.sort(order[first])
        qi, li, sim = qi[sel], li[sel], sim[sel]
    return qi.astype(np.int64), li.astype(np.int64), sim
