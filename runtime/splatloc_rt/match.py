"""2D-3D descriptor matching: nearest neighbours on cosine, with optional mutual
check and ratio test.

Replaces the official code's Hungarian assignment (O(n^3), and it hands
zero-similarity pairs to RANSAC). The default (:data:`MUTUAL`, :data:`RATIO`, which
``LocalizerOptions`` takes) is plain nearest neighbour, above the caller's
similarity floor: landmarks sit a few centimetres apart and ALIKED's dense
descriptors vary smoothly, so the mutual check and the ratio test drop more right
matches than wrong ones (README, "Matching").
"""

from __future__ import annotations

import itertools
from concurrent.futures import Executor
from typing import NamedTuple

import numpy as np

MUTUAL: bool = False
"""Default of the mutual check: off (module docstring)."""
RATIO: float = 1.0
"""Default Lowe ratio: 1, the test disabled (module docstring)."""
CHUNK_ROWS: int = 256
"""Query rows multiplied at a time: a chunk's similarities to 2300 landmarks and
its scratch product take 4.7 MB, whatever the number of keypoints (1536 rows at
once took 28 MB)."""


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
    mutual: bool = MUTUAL,
    ratio: float = RATIO,
    min_similarity: float = 0.0,
    views: list[np.ndarray] | tuple[np.ndarray, ...] = (),
    pool: Executor | None = None,
) -> Matches:
    """Match unit descriptors query (M, D) to landmarks (N, D).

    ``views``: more (N, D) descriptors of the same landmarks (zero rows where one
    has none); a pair's similarity is the largest over the landmark's descriptors.
    A pair (i, j) is kept when j is i's nearest landmark, (if ``mutual``) i is j's
    nearest query, the cosine similarity is >= ``min_similarity`` and the distance
    ratio to i's second nearest landmark is < ``ratio`` (distances on the unit sphere,
    sqrt(2 - 2 cos); ratio >= 1 disables the test).

    The query rows go in chunks of :data:`CHUNK_ROWS` (bounded scratch memory);
    ``pool`` (the localizer's, a thread per core) runs the chunks in parallel: the
    products are most of the time after extraction, and numpy's BLAS runs on one
    thread during a localize call (:mod:`splatloc_rt.blas`). The matches do not
    depend on either, but for the last bit of a similarity (a chunk's product may
    round it differently).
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
    layers = [lm, *_layers(views, lm.shape)]
    starts = np.append(np.arange(0, len(q), CHUNK_ROWS), len(q))
    rows = [q[a:b] for a, b in itertools.pairwise(starts)]
    if pool is not None and len(rows) > 1:
        parts = list(pool.map(lambda r: _nearest(r, layers, mutual), rows))
    else:
        parts = [_nearest(r, layers, mutual) for r in rows]
    nn, best, second = (np.concatenate([p[k] for p in parts]) for k in range(3))
    keep = best >= min_similarity
    if mutual:
        col_best = np.stack([p[3][0] for p in parts])  # (chunks, N)
        which = np.argmax(col_best, axis=0)  # first chunk holding the column's max
        owner = (
            starts[which]
            + np.stack([p[3][1] for p in parts])[which, np.arange(len(lm))]
        )
        keep &= owner[nn] == np.arange(len(q))
    if ratio < 1.0 and lm.shape[0] > 1:
        d1 = np.sqrt(np.maximum(2.0 - 2.0 * best, 0.0))
        d2 = np.sqrt(np.maximum(2.0 - 2.0 * second, 0.0))
        keep &= d1 < ratio * d2
    qi = np.flatnonzero(keep)
    return Matches(qi, nn[qi].astype(np.int64), best[qi], best[qi] - second[qi])


def _nearest(q: np.ndarray, layers: list[np.ndarray], columns: bool) -> tuple:
    """For a chunk of query rows: (nearest landmark, its similarity, the second
    best similarity, and with ``columns`` (each landmark's best similarity, the row
    holding it) for the mutual check), the similarity the largest over layers."""
    sim = layered_similarity(q, layers)
    rows = np.arange(len(q))
    nn = np.argmax(sim, axis=1)
    best = sim[rows, nn]
    cols = None
    if columns:
        owner = np.argmax(sim, axis=0)
        cols = (sim[owner, np.arange(sim.shape[1])], owner)
    second = np.full(len(q), -1.0, np.float32)
    if sim.shape[1] > 1:
        sim[rows, nn] = -np.inf  # the matrix is ours: no copy for the second best
        second = sim.max(axis=1)
    return nn, best, second, cols


def layered_similarity(q: np.ndarray, layers: list[np.ndarray]) -> np.ndarray:
    """(len(q), N) cosine similarity of each query row to each landmark, the largest
    over the landmark's descriptor ``layers`` (fused, then view layers), with one
    scratch product for every layer."""
    sim = q @ layers[0].T
    if len(layers) > 1:
        product = np.empty_like(sim)
        for v in layers[1:]:
            np.maximum(sim, np.matmul(q, v.T, out=product), out=sim)
    return sim


def _layers(views, shape: tuple[int, ...]) -> list[np.ndarray]:
    """The view descriptor layers as float32, each checked to be ``shape``."""
    out = [np.asarray(v, np.float32) for v in views]
    for v in out:
        if v.shape != shape:
            raise ValueError(f"views must be {shape} like landmarks: {v.shape}")
    return out


def match_guided(
    query: np.ndarray,
    query_uv: np.ndarray,
    landmarks: np.ndarray,
    landmark_uv: np.ndarray,
    *,
    radius_px: float,
    min_similarity: float = 0.0,
    views: list[np.ndarray] | tuple[np.ndarray, ...] = (),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose-guided matching: each query keypoint takes the most similar landmark
    among those projecting within ``radius_px`` of it (projections from a first
    pose estimate; NaN rows = behind the camera). Returns (query idx, landmark idx,
    similarity), at most one landmark per keypoint and one keypoint per landmark.
    ``views`` as in :func:`match_descriptors`: a pair's similarity is the largest
    over the landmark's descriptors.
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
    qi, li = pairs_within(quv, luv, radius_px)  # NaN rows (behind) pair with none
    if len(qi) == 0:
        return empty, empty, np.zeros(0, np.float32)
    sim = np.einsum("nd,nd->n", q[qi], lm[li])
    for v in _layers(views, lm.shape):
        np.maximum(sim, np.einsum("nd,nd->n", q[qi], v[li]), out=sim)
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


def pairs_within(
    a: np.ndarray, b: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """All (i, j) with float32 ``|a[i] - b[j]|^2 <= radius^2``, ordered by (i, j)
    (as ``np.nonzero`` of the dense (len(a), len(b)) test, which took two thirds
    of guided matching's time on 1536 keypoints x 2610 landmarks). Points go into
    grid cells a little wider than ``radius``; only the 3 x 3 cells around each
    ``a[i]`` are tested, with the dense test's float32 arithmetic."""
    empty = np.zeros(0, np.int64)
    a = np.asarray(a, np.float32)
    b = np.asarray(b, np.float32)
    ia = np.flatnonzero(np.isfinite(a).all(1))  # NaN or Inf is near nothing
    a = a[ia]
    r2 = np.float32(radius * radius)
    if len(a) == 0 or len(b) == 0 or not r2 >= 0:
        return empty, empty
    # wider than radius by a margin over float32 rounding, so a pair the test
    # keeps is never two cells apart; at most 4096 cells a side
    lo, hi = a.min(0).astype(np.float64), a.max(0).astype(np.float64)
    cell = max(abs(float(radius)) * 1.001 + 1e-6, float((hi - lo).max()) / 4096)
    near = np.flatnonzero(
        np.all((b >= lo - 2 * cell) & (b <= hi + 2 * cell), axis=1)
    )  # the rest is farther than a cell from every a
    if len(near) == 0:
        return empty, empty
    ncol = int((hi[0] - lo[0]) // cell) + 5
    cb = ((b[near] - lo) // cell).astype(np.int64) + 2  # columns/rows >= 0
    key = cb[:, 1] * ncol + cb[:, 0]
    order = np.argsort(key, kind="stable")
    key = key[order]
    ca = ((a - lo) // cell).astype(np.int64) + 2
    rows = ca[:, 1, None] + np.arange(-1, 2)  # (len(a), 3): the row above, own, below
    start = np.searchsorted(key, rows * ncol + ca[:, 0, None] - 1, "left")
    stop = np.searchsorted(key, rows * ncol + ca[:, 0, None] + 1, "right")
    count = (stop - start).ravel()
    i = np.repeat(np.repeat(np.arange(len(a)), 3), count)
    first = np.repeat(start.ravel() - np.cumsum(count) + count, count)
    j = near[order[first + np.arange(len(i))]]
    dx = a[i, 0] - b[j, 0]
    dy = a[i, 1] - b[j, 1]
    keep = dx * dx + dy * dy <= r2
    i, j = ia[i[keep]], j[keep]
    by_pair = np.argsort(i * len(b) + j)
    return i[by_pair], j[by_pair]
