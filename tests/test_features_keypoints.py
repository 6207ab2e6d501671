"""Keypoint selection: NMS, border, threshold, top-K, sub-pixel refinement, sampling."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from splatloc_train.features.keypoints import (
    KeypointConfig,
    bilinear_sample,
    nms,
    select_keypoints,
)


def _score(h=40, w=50, peaks=()):
    """Score map with isolated symmetric 3x3 bumps at integer (x, y, height)."""
    s = torch.full((1, 1, h, w), 0.01)
    for x, y, v in peaks:
        s[0, 0, y - 1 : y + 2, x - 1 : x + 2] = v * 0.5
        s[0, 0, y, x] = v
    return s


def _desc(h=40, w=50, d=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    return F.normalize(torch.randn(1, d, h, w, generator=g), dim=1)


PEAKS = [(10, 10, 0.9), (30, 20, 0.8), (40, 30, 0.5), (20, 30, 0.3)]


def test_symmetric_peaks_found_exactly_in_score_order():
    kpts, scores, desc = select_keypoints(
        _score(peaks=PEAKS), _desc(), KeypointConfig()
    )
    want = torch.tensor([[x, y] for x, y, _ in PEAKS], dtype=torch.float32)
    torch.testing.assert_close(kpts[:4], want, atol=1e-5, rtol=0)
    torch.testing.assert_close(scores[:4], torch.tensor([0.9, 0.8, 0.5, 0.3]))
    # At integer keypoints the descriptor is the dense map's pixel.
    d = _desc()[0]
    torch.testing.assert_close(desc[:4], d[:, want[:, 1].long(), want[:, 0].long()].t())


def test_threshold_and_top_k():
    s, d = _score(peaks=PEAKS), _desc()
    kpts, _, _ = select_keypoints(s, d, KeypointConfig(score_threshold=0.4))
    assert kpts.tolist() == [[10.0, 10.0], [30.0, 20.0], [40.0, 30.0]]
    kpts, scores, desc = select_keypoints(s, d, KeypointConfig(max_keypoints=2))
    assert kpts.shape == (2, 2) and scores.shape == (2,) and desc.shape == (2, 8)
    assert kpts.tolist() == [[10.0, 10.0], [30.0, 20.0]]


def test_border_maxima_are_removed():
    s = _score(peaks=[(1, 20, 0.95), (25, 38, 0.95), (10, 10, 0.6)])
    kpts, _, _ = select_keypoints(s, _desc(), KeypointConfig(score_threshold=0.4))
    assert kpts.tolist() == [[10.0, 10.0]]


def test_nms_keeps_only_window_maxima():
    s = torch.zeros(1, 1, 9, 9)
    s[0, 0, 4, 4] = 1.0
    s[0, 0, 4, 6] = 0.5  # within radius 2 of the stronger one: suppressed
    s[0, 0, 4, 8] = 0.4  # shadowed only by the suppressed one: recovered
    out = nms(s, 2)
    assert torch.nonzero(out[0, 0]).tolist() == [[4, 4], [4, 8]]


def test_subpixel_refinement_moves_towards_heavier_side():
    s = _score(peaks=[(20, 20, 0.9)])
    s[0, 0, 20, 21] = 0.85  # right neighbour almost as strong
    s[0, 0, 21, 20] = 0.2  # lower neighbour weaker than the others
    kpts, _, _ = select_keypoints(s, _desc(), KeypointConfig(score_threshold=0.4))
    x, y = kpts[0].tolist()
    assert 20.3 < x < 20.6  # soft-argmax at T=0.1: weight ratio exp(-0.5)
    assert y < 20.0


def test_bilinear_sample_is_exact_on_linear_maps():
    h, w = 7, 9
    ys, xs = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    maps = torch.stack((xs, ys, 2 * xs - 3 * ys + 1)).float()
    xy = torch.tensor([[0.0, 0.0], [3.25, 4.5], [7.9, 5.999], [8.0, 6.0]])
    got = bilinear_sample(maps, xy)
    want = torch.stack((xy[:, 0], xy[:, 1], 2 * xy[:, 0] - 3 * xy[:, 1] + 1), dim=1)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=0)


def test_more_keypoints_than_pixels_is_fine():
    s = torch.rand(1, 1, 6, 7, generator=torch.Generator().manual_seed(0))
    kpts, scores, desc = select_keypoints(s, _desc(6, 7), KeypointConfig())
    assert len(kpts) == len(scores) == len(desc) <= 6 * 7
    assert torch.all(scores > 0)


def test_too_small_map_is_rejected():
    with pytest.raises(ValueError, match="too small"):
        select_keypoints(torch.rand(1, 1, 4, 30), _desc(4, 30), KeypointConfig())


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"max_keypoints": 0}, "max_keypoints"),
        ({"score_threshold": 1.0}, "score_threshold"),
        ({"score_threshold": -0.1}, "score_threshold"),
        ({"nms_radius": 0}, "nms_radius"),
        ({"temperature": 0.0}, "temperature"),
    ],
)
def test_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        KeypointConfig(**kwargs)
