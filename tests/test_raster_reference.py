"""The torch reference rasterizer against finite differences and known answers."""

from __future__ import annotations

import pytest
import torch

from splatloc_rt.camera import Camera
from splatloc_train.gaussians.project import project_gaussians
from splatloc_train.gaussians.raster_torch import rasterize_torch

CAM = Camera(14.0, 14.0, 5.5, 4.5, 12, 10)


def test_reference_gradients_match_finite_differences():
    g = torch.Generator().manual_seed(0)
    n = 6
    means = torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.3
    means[:, 2] += 2.0
    quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    scales = torch.rand(n, 3, generator=g, dtype=torch.float64) * 0.2 + 0.1
    opacities = torch.rand(n, generator=g, dtype=torch.float64) * 0.8 + 0.1
    feats = torch.rand(n, 2, generator=g, dtype=torch.float64)
    weights = torch.rand(CAM.height, CAM.width, 4, generator=g, dtype=torch.float64)
    viewmat = torch.eye(4, dtype=torch.float64)

    def loss(means, quats, scales, opacities, feats):
        p = project_gaussians(means, quats, scales, viewmat, CAM)
        assert bool(p.visible.all())
        image, alpha = rasterize_torch(
            p.means2d,
            p.conics,
            opacities,
            torch.cat([feats, p.depths[:, None]], dim=1),
            p.radii,
            p.depths.detach(),
            CAM.width,
            CAM.height,
        )
        return (torch.cat([image, alpha], dim=-1) * weights).sum()

    inputs = [t.requires_grad_(True) for t in (means, quats, scales, opacities, feats)]
    assert torch.autograd.gradcheck(loss, inputs, eps=1e-6, atol=1e-6, rtol=1e-5)


def test_single_gaussian_known_answer():
    # One isotropic Gaussian centred exactly on pixel (7, 3): that pixel gets
    # alpha = opacity, and its neighbours are symmetric.
    means2d = torch.tensor([[7.0, 3.0]])
    var = 2.0
    conics = torch.tensor([[1 / var, 0.0, 1 / var]])
    radii = torch.tensor([[5, 5]], dtype=torch.int32)
    feats = torch.tensor([[0.2, 0.9]])
    image, alpha = rasterize_torch(
        means2d, conics, torch.tensor([0.6]), feats, radii, torch.ones(1), 12, 10
    )
    assert float(alpha[3, 7, 0]) == pytest.approx(0.6, rel=1e-7)
    torch.testing.assert_close(image[3, 7], 0.6 * feats[0])
    expected = 0.6 * torch.exp(torch.tensor(-0.5 * 4 / var))
    torch.testing.assert_close(alpha[3, 9, 0], expected)
    torch.testing.assert_close(alpha[3, 5], alpha[3, 9])
    torch.testing.assert_close(alpha[1, 7], alpha[5, 7])
