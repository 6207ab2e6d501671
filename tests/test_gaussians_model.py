"""GaussianModel extensions the trainer relies on: markers, initial scores,
reindexing (the densification primitive) and construction from raw tensors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from splatloc_train.gaussians.model import (
    PARAM_NAMES,
    GaussianInitConfig,
    GaussianModel,
)


def model(initial_score=None) -> GaussianModel:
    m = GaussianModel()
    rng = np.random.default_rng(0)
    scores = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    m.add_points(rng.normal(size=(5, 3)), rng.random((5, 3)), np.full(5, 0.1), scores,
                 np.array([1, 0, 1, 0, 0], bool), 0.5,
                 initial_score=initial_score)  # fmt: skip
    return m


def test_marker_is_the_spawning_score_and_initial_score_is_configurable():
    m = model()
    np.testing.assert_array_equal(m.marker.numpy(), [0.0, 0.25, 0.5, 0.75, 1.0])
    torch.testing.assert_close(
        torch.sigmoid(m.score_logits),
        torch.tensor([1e-3, 0.25, 0.5, 0.75, 1 - 1e-3]),
    )
    half = model(initial_score=0.5)
    torch.testing.assert_close(half.score_logits, torch.zeros(5))
    np.testing.assert_array_equal(half.marker.numpy(), m.marker.numpy())
    with pytest.raises(ValueError, match="initial_score"):
        GaussianInitConfig(initial_score=1.0)


def test_reindex_keeps_drops_and_repeats_rows():
    m = model()
    before = {k: getattr(m, k).detach().clone() for k in PARAM_NAMES}
    index = torch.tensor([4, 0, 0, 2])
    m.reindex(index)
    assert len(m) == 4
    for k in PARAM_NAMES:
        torch.testing.assert_close(getattr(m, k).detach(), before[k][index])
        assert isinstance(getattr(m, k), torch.nn.Parameter)
    assert m.is_key.tolist() == [False, True, True, True]
    np.testing.assert_array_equal(m.marker.numpy(), [1.0, 0.0, 0.0, 0.5])
    with pytest.raises(ValueError, match=r"rows in \[0, 4\)"):
        m.reindex(torch.tensor([4]))


def test_from_tensors_round_trips_and_checks_shapes():
    m = model()
    params = {k: getattr(m, k).detach() for k in PARAM_NAMES}
    back = GaussianModel.from_tensors(m.is_key, m.marker, **params)
    for k in PARAM_NAMES:
        torch.testing.assert_close(getattr(back, k), getattr(m, k))
    assert torch.equal(back.is_key, m.is_key)
    with pytest.raises(ValueError, match="quats must have shape"):
        GaussianModel.from_tensors(
            m.is_key, m.marker, **{**params, "quats": params["quats"][:, :3]}
        )
    with pytest.raises(ValueError, match="params must be exactly"):
        GaussianModel.from_tensors(m.is_key, m.marker, means=params["means"])
