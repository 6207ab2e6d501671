"""Learn the retrieval codebook (k-means over keyframes' local descriptors).

The descriptor itself is :func:`splatloc_rt.retrieval.vlad`, shared with the runtime;
only the learning lives in the trainer.
"""

from __future__ import annotations

import numpy as np

from splatloc_rt.retrieval import assign


def learn_codebook(
    descriptors: np.ndarray, size: int, *, iterations: int = 25, seed: int = 0
) -> np.ndarray:
    """k-means (k-means++ seeding, Lloyd iterations) -> centroids (size, D) float32.

    Empty clusters are re-seeded from the points farthest from their centroid, so the
    codebook always has ``size`` distinct rows when there are enough distinct points.
    """
    x = np.asarray(descriptors, dtype=np.float32)
    if x.ndim != 2 or not np.all(np.isfinite(x)):
        raise ValueError(f"descriptors must be a finite (N, D) array, got {x.shape}")
    if not 1 <= size <= len(x):
        raise ValueError(
            f"codebook size must be in [1, {len(x)}] (the number of descriptors), "
            f"got {size}"
        )
    rng = np.random.default_rng(seed)
    centres = np.empty((size, x.shape[1]), np.float32)
    centres[0] = x[rng.integers(len(x))]
    d2 = ((x - centres[0]) ** 2).sum(1)
    for c in range(1, size):
        p = d2 / d2.sum() if d2.sum() > 0 else None
        centres[c] = x[rng.choice(len(x), p=p)]
        d2 = np.minimum(d2, ((x - centres[c]) ** 2).sum(1))
    for _ in range(iterations):
        a = assign(x, centres)
        counts = np.bincount(a, minlength=size)
        sums = np.zeros_like(centres)
        np.add.at(sums, a, x)
        new = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], 0)
        empty = np.flatnonzero(counts == 0)
        if len(empty):
            far = np.argsort(-((x - centres[a]) ** 2).sum(1))[: len(empty)]
            new[empty] = x[far]
        if np.allclose(new, centres, atol=1e-7):
            centres = new.astype(np.float32)
            break
        centres = new.astype(np.float32)
    return centres
