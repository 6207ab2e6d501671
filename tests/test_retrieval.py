"""Retrieval descriptor (shared runtime/trainer) and codebook learning."""

import numpy as np
import pytest

from splatloc_rt.retrieval import assign, rank, vlad
from splatloc_train.codebook import learn_codebook


def unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def test_kmeans_recovers_separated_clusters():
    rng = np.random.default_rng(0)
    true = unit(rng.normal(size=(8, 32)))
    x = unit(np.repeat(true, 200, 0) + 0.05 * rng.normal(size=(1600, 32)))
    cb = learn_codebook(x, 8, seed=1)
    # every true centre has a learned centre close to it
    d = np.linalg.norm(true[:, None] - cb[None], axis=2).min(1)
    assert d.max() < 0.1
    assert np.bincount(assign(x, cb), minlength=8).min() == 200


def test_vlad_is_unit_norm_and_known_answer():
    cb = np.eye(4, 3, dtype=np.float32)[:3]  # centroids e0, e1, e2 in 3-D
    local = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0]], np.float32)
    v = vlad(local, cb).reshape(3, 3)
    # residual of the first point to e0 is (0, .5, 0); the second sits on e1 -> zero
    assert np.allclose(v[0], [0, 1, 0]) and np.allclose(v[1:], 0)
    assert vlad(np.zeros((0, 3), np.float32), cb).tolist() == [0.0] * 9


def test_vlad_retrieves_the_image_sharing_most_content():
    rng = np.random.default_rng(2)
    words = unit(rng.normal(size=(300, 64)))
    cb = learn_codebook(words, 16, seed=0)
    images = [rng.choice(300, 120, replace=False) for _ in range(20)]
    db = np.stack([vlad(words[i], cb) for i in images])
    # a query that shares 80 % of its content with image 7, plus noise
    q_idx = np.r_[images[7][:96], rng.choice(300, 24)]
    q = vlad(unit(words[q_idx] + 0.02 * rng.normal(size=(120, 64))), cb)
    top, sim = rank(q, db.astype(np.float16), k=3)
    assert top[0] == 7 and sim[0] > sim[1]


def test_rank_orders_and_breaks_ties_by_index():
    db = np.array([[1, 0], [0, 1], [1, 0], [0.6, 0.8]], np.float32)
    top, sim = rank(np.array([1, 0], np.float32), db, k=10)
    assert top.tolist() == [0, 2, 3, 1] and np.allclose(sim, [1, 1, 0.6, 0])


def test_bad_input_is_explained():
    cb = np.zeros((4, 8), np.float32)
    with pytest.raises(ValueError, match=r"shape \(N, 8\)"):
        vlad(np.zeros((3, 7)), cb)
    with pytest.raises(ValueError, match="NaN"):
        vlad(np.full((3, 8), np.nan), cb)
    with pytest.raises(ValueError, match="codebook size"):
        learn_codebook(np.zeros((3, 8)), 5)
    with pytest.raises(ValueError, match="k must be"):
        rank(np.zeros(2), np.zeros((3, 2)), 0)


@pytest.mark.parametrize("seed", range(4))
def test_vlad_residual_sums_equal_add_at(seed):
    from splatloc_rt.retrieval import _residual_sums

    rng = np.random.default_rng(seed)
    cb = unit(rng.normal(size=(16, 32))).astype(np.float32)
    local = unit(rng.normal(size=(int(rng.integers(1, 900)), 32))).astype(np.float32)
    a = assign(local, cb)
    a[a == 3] = 4  # a centroid nobody is nearest to
    want = np.zeros_like(cb)
    np.add.at(want, a, local - cb[a])  # the implementation it replaced
    got = _residual_sums(local, cb, a)
    assert got.dtype == np.float32 and not got[3].any()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
