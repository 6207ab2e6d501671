"""Global image descriptor for keyframe retrieval, shared by trainer and runtime.

VLAD over the image's local (ALIKED) descriptors with a small codebook learned at
mapping time and stored in the map: residuals to the nearest centroid are summed per
centroid, each block is L2-normalised (intra-normalisation), the whole vector is
power-normalised (signed square root) and L2-normalised. The trainer computes it for
keyframes and the runtime for queries with this one function, so the two are the same
descriptor bit for bit (up to BLAS summation order).
"""

from __future__ import annotations

import numpy as np


def _check(local: np.ndarray, codebook: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    local = np.asarray(local, dtype=np.float32)
    codebook = np.asarray(codebook, dtype=np.float32)
    if codebook.ndim != 2 or codebook.shape[0] < 1:
        raise ValueError(f"codebook must have shape (C, D), got {codebook.shape}")
    if local.ndim != 2 or local.shape[1] != codebook.shape[1]:
        raise ValueError(
            f"local descriptors must have shape (N, {codebook.shape[1]}) to match the "
            f"codebook, got {local.shape}"
        )
    if not np.all(np.isfinite(local)):
        raise ValueError("local descriptors contain NaN or Inf")
    return local, codebook


def assign(local: np.ndarray, codebook: np.ndarray) -> np.ndarray:
    """Index of the nearest centroid (Euclidean) of each local descriptor (N,)."""
    local, codebook = _check(local, codebook)
    # |x - c|^2 = |x|^2 - 2 x.c + |c|^2; |x|^2 does not change the argmin
    d = (codebook * codebook).sum(1)[None, :] - 2.0 * (local @ codebook.T)
    return np.argmin(d, axis=1)


def vlad(local: np.ndarray, codebook: np.ndarray) -> np.ndarray:
    """VLAD global descriptor (C*D,) float32, unit norm (all zeros when N == 0)."""
    local, codebook = _check(local, codebook)
    if len(local):
        out = _residual_sums(local, codebook, assign(local, codebook))
        n = np.linalg.norm(out, axis=1, keepdims=True)
        out = np.divide(out, n, out=np.zeros_like(out), where=n > 0)
    else:
        out = np.zeros(codebook.shape, np.float32)
    v = out.ravel()
    v = np.sign(v) * np.sqrt(np.abs(v))
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def _residual_sums(local: np.ndarray, codebook: np.ndarray, a: np.ndarray):
    """(C, D) sums of ``local - codebook[a]`` per centroid: one ``reduceat`` over
    the descriptors sorted by centroid (``np.add.at`` took 2/3 of ``vlad``)."""
    order = np.argsort(a, kind="stable")
    a = a[order]
    start = np.flatnonzero(np.r_[True, a[1:] != a[:-1]])
    out = np.zeros(codebook.shape, np.float32)
    out[a[start]] = np.add.reduceat(local[order] - codebook[a], start, axis=0)
    return out


def rank(
    query: np.ndarray, database: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """Top-k database rows by cosine similarity to the query: (indices, similarities).

    Database descriptors are unit norm; fp16 storage is accepted and compared in fp32.
    """
    q = np.asarray(query, dtype=np.float32)
    db = np.asarray(database)
    if db.ndim != 2 or q.shape != (db.shape[1],):
        raise ValueError(
            f"query {q.shape} and database {db.shape} must be (G,) and (K, G)"
        )
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    sim = db.astype(np.float32, copy=False) @ q
    k = min(k, len(sim))
    top = np.argpartition(-sim, k - 1)[:k]
    top = top[np.lexsort((top, -sim[top]))]  # by similarity, ties by index
    return top, sim[top]
