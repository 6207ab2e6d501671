"""GaussianModel: initialization from back-projected RGB-D, frozen key centres."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import invert_pose, look_at, transform_points
from splatloc_train.gaussians.model import GaussianInitConfig, GaussianModel

CAM = Camera(40.0, 40.0, 23.5, 17.5, 48, 36)


def wall_frame():
    """A camera 2 m in front of a flat grey wall (z = 2 in camera), with holes."""
    t_wc = look_at(np.array([1.0, 0.5, -2.0]), np.array([1.0, 0.5, 0.0]),
                   np.array([0.0, -1.0, 0.0]))  # fmt: skip
    depth = np.full((CAM.height, CAM.width), 2.0, np.float32)
    depth[:4] = 0.0  # invalid rows spawn nothing
    rgb = np.full((CAM.height, CAM.width, 3), (200, 100, 50), np.uint8)
    score = np.linspace(0, 1, CAM.height * CAM.width).reshape(CAM.height, CAM.width)
    key = np.zeros((CAM.height, CAM.width), bool)
    key[2:30:4, 3:45:6] = True
    return rgb, depth, t_wc, score, key


def test_add_frame_backprojects_and_counts():
    rgb, depth, t_wc, score, key = wall_frame()
    model = GaussianModel()
    cfg = GaussianInitConfig(sample_fraction=1 / 16)
    n_key, n_other = model.add_frame(
        rgb, depth, CAM, t_wc, score, key, np.random.default_rng(0), cfg
    )
    valid_key = key & (depth > 0)
    assert n_key == int(valid_key.sum())
    assert n_other == round((int((depth > 0).sum()) - n_key) / 16)
    assert len(model) == n_key + n_other
    assert int(model.is_key.sum()) == n_key and bool(model.is_key[:n_key].all())
    # Key Gaussians sit exactly on their pixels' back-projected points.
    v, u = np.nonzero(valid_key)
    pts = CAM.backproject(np.stack([u, v], 1).astype(float), np.full(len(u), 2.0))
    np.testing.assert_allclose(
        model.means[:n_key].detach().numpy(), transform_points(t_wc, pts), atol=1e-5
    )
    # Everything lies on the wall (world z = 0) and nothing came from invalid rows.
    np.testing.assert_allclose(model.means.detach()[:, 2].numpy(), 0.0, atol=1e-5)
    cam_pts = transform_points(invert_pose(t_wc), model.means.detach().numpy())
    assert float(CAM.project(cam_pts)[0][:, 1].min()) >= 4 - 1e-3
    # Scale: half the pixel footprint for keys, times sqrt(16) for the others.
    scales = model.log_scales.exp().detach()
    torch.testing.assert_close(scales[0], torch.full((3,), 0.5 * 2.0 / 40.0))
    torch.testing.assert_close(scales[-1], torch.full((3,), 0.5 * 2.0 / 40.0 * 4))
    colour = model.render_inputs()[4][:, :3]
    torch.testing.assert_close(
        colour, torch.tensor([200, 100, 50]).expand_as(colour) / 255.0
    )
    expected_score = np.clip(score[valid_key], 1e-3, 1 - 1e-3)
    np.testing.assert_allclose(
        torch.sigmoid(model.score_logits[:n_key]).detach().numpy(),
        expected_score,
        rtol=1e-5,
    )


def test_render_of_initialised_wall_and_frozen_key_centres():
    rgb, depth, t_wc, score, key = wall_frame()
    model = GaussianModel()
    cfg = GaussianInitConfig(sample_fraction=1 / 4, opacity=0.9)
    model.add_frame(rgb, depth, CAM, t_wc, score, key, np.random.default_rng(1), cfg)
    out, info = model.render(invert_pose(t_wc).astype(np.float32), CAM)
    covered = out["alpha"][..., 0] > 0.5
    assert float(covered[8:, :].float().mean()) > 0.95
    torch.testing.assert_close(
        out["depth"][covered], torch.full_like(out["depth"][covered], 2.0), atol=1e-4,
        rtol=0,
    )  # fmt: skip
    target = torch.zeros_like(out["rgb"])
    loss = (out["rgb"] - target).abs().mean() + out["score"].mean()
    loss.backward()
    is_key = model.is_key
    assert float(model.means.grad[is_key].abs().max()) == 0.0
    assert float(model.means.grad[~is_key].abs().sum()) > 0
    for name in ("quats", "log_scales", "opacity_logits", "sh0", "score_logits"):
        grad = getattr(model, name).grad
        assert float(grad[is_key].abs().sum()) > 0, name
    assert info.means2d.grad is not None


def test_bad_inputs_are_named():
    rgb, depth, t_wc, score, key = wall_frame()
    model = GaussianModel()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="key_mask must have shape"):
        model.add_frame(rgb, depth, CAM, t_wc, score, key[:-1], rng)
    with pytest.raises(ValueError, match="depth must have shape"):
        model.add_frame(rgb, depth[:-1], CAM, t_wc, score, key, rng)
    with pytest.raises(ValueError, match="sample_fraction"):
        GaussianInitConfig(sample_fraction=0.0)
    with pytest.raises(ValueError, match="scales must be > 0"):
        model.add_points(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1),
                         np.zeros(1), np.zeros(1, bool), 0.5)  # fmt: skip
