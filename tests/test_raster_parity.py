"""numba rasterizer vs the pure-torch reference: values and every gradient.

Scenes are tiny (64x48 or less, a few hundred Gaussians) so the whole file runs in
seconds once the kernels are cached.
"""

from __future__ import annotations

import math

import pytest
import torch

from splatloc_rt.camera import Camera
from splatloc_train.gaussians import rasterize

CAM = Camera(60.0, 60.0, 31.5, 23.5, 64, 48)
PARAMS = ("means", "quats", "scales", "opacities", "features")
# Forward: the reference blends in float64, numba in float32.
IMAGE_ATOL = 2e-6
DEPTH_RTOL = 2e-5
# Gradients: relative L2 error per parameter group.
GRAD_RTOL = 1e-4


def random_scene(n: int, seed: int, channels: int = 4) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "means": torch.randn(n, 3, generator=g) * torch.tensor([0.8, 0.6, 0.5])
        + torch.tensor([0.0, 0.0, 3.0]),
        "quats": torch.randn(n, 4, generator=g),
        "scales": torch.rand(n, 3, generator=g) * 0.12 + 0.01,
        "opacities": torch.rand(n, generator=g) * 0.9 + 0.05,
        "features": torch.rand(n, channels, generator=g),
    }


def render(scene, backend, viewmat=None, cam=CAM, seed=1):
    """Render, back-propagate a fixed random loss, return outputs and gradients."""
    params = {k: v.clone().requires_grad_(True) for k, v in scene.items()}
    vm = torch.eye(4) if viewmat is None else viewmat
    rgb, depth, alpha, info = rasterize(*params.values(), vm, cam, backend=backend)
    g = torch.Generator().manual_seed(seed)
    loss = (
        (rgb * torch.rand(rgb.shape, generator=g)).sum()
        + (depth * torch.rand(depth.shape, generator=g)).sum()
        + (alpha * torch.rand(alpha.shape, generator=g)).sum()
    )
    loss.backward()
    grads = {k: v.grad for k, v in params.items()}
    return rgb.detach(), depth.detach(), alpha.detach(), info, grads


def assert_parity(scene, viewmat=None, cam=CAM):
    n_rgb, n_d, n_a, n_info, n_g = render(scene, "numba", viewmat, cam)
    t_rgb, t_d, t_a, t_info, t_g = render(scene, "torch", viewmat, cam)
    assert torch.equal(n_info.ids, t_info.ids)
    torch.testing.assert_close(n_rgb, t_rgb, atol=IMAGE_ATOL, rtol=0)
    torch.testing.assert_close(n_a, t_a, atol=IMAGE_ATOL, rtol=0)
    torch.testing.assert_close(n_d, t_d, atol=1e-6, rtol=DEPTH_RTOL)
    for name in PARAMS:
        ref = t_g[name]
        err = float((n_g[name] - ref).norm() / ref.norm().clamp(min=1e-12))
        assert err < GRAD_RTOL, f"{name} gradient relative error {err:.2e}"
    m_ref = t_info.means2d.grad
    err = float((n_info.means2d.grad - m_ref).norm() / m_ref.norm())
    assert err < GRAD_RTOL, f"means2d gradient relative error {err:.2e}"
    return n_rgb, n_a, n_info


@pytest.mark.parametrize("seed", [0, 1])
def test_random_scene_matches_reference(seed):
    _, alpha, info = assert_parity(random_scene(300, seed))
    assert 0.2 < float(alpha.mean()) < 0.99  # a real overlap, not an empty image
    assert info.ids.numel() > 250


def test_single_and_five_channels():
    assert_parity(random_scene(120, 3, channels=1))
    assert_parity(random_scene(120, 4, channels=5))


def test_behind_camera_and_near_plane_are_culled():
    scene = random_scene(200, 5)
    scene["means"][:40, 2] = -scene["means"][:40, 2]  # behind
    scene["means"][40:50, 2] = 0.005  # in front of the 0.01 m near plane
    _, _, info = assert_parity(scene)
    assert bool((info.ids >= 50).all())


def test_off_screen_and_fov_clamped_gaussians():
    scene = random_scene(200, 6)
    # Far outside the frustum: culled. Just outside the 1.3x fov with large
    # scales: visible through their tails, with the Jacobian clamp active.
    scene["means"][:30, 0] = 40.0
    scene["means"][30:60, 0] = torch.linspace(-4.0, 4.0, 30)
    scene["scales"][30:60] = 0.4
    _, _, info = assert_parity(scene)
    assert not bool((info.ids < 30).any())
    assert int(((info.ids >= 30) & (info.ids < 60)).sum()) > 10


def test_tiny_and_huge_gaussians():
    scene = random_scene(150, 7)
    scene["scales"][:50] = 1e-4  # below a pixel: eps2d dominates
    scene["scales"][50:55] = 2.0  # covers every tile
    scene["opacities"][50:55] = 0.3
    assert_parity(scene)


def test_equal_depth_ties_break_by_index():
    # Two identical-depth Gaussians on the same pixel: index 0 is in front.
    scene = random_scene(2, 8, channels=3)
    scene["means"][:] = torch.tensor([0.0, 0.0, 2.0])
    scene["quats"][:] = torch.tensor([1.0, 0.0, 0.0, 0.0])
    scene["scales"][:] = 0.05
    scene["opacities"][:] = 0.5
    scene["features"] = torch.eye(3)[:2]
    rgb, alpha, _ = assert_parity(scene)
    a = float(alpha[24, 32])
    front = float(rgb[24, 32, 0])
    # Front gets alpha_1; back gets alpha_2 (1 - alpha_1) with alpha_1 = alpha_2.
    assert float(rgb[24, 32, 1]) == pytest.approx(front * (1 - front), rel=1e-5)
    assert a == pytest.approx(1 - (1 - front) ** 2, rel=1e-5)
    # Many overlapping Gaussians at one depth plane: parity needs the stable order.
    scene = random_scene(150, 9)
    scene["means"][:, 2] = 3.0
    scene["quats"][:] = torch.tensor([1.0, 0.0, 0.0, 0.0])
    assert_parity(scene)


def test_opaque_stack_terminates_early():
    n = 12
    scene = random_scene(n, 10, channels=3)
    scene["means"] = torch.stack(
        [torch.zeros(n), torch.zeros(n), torch.linspace(2.0, 3.0, n)], dim=1
    )
    scene["quats"][:] = torch.tensor([1.0, 0.0, 0.0, 0.0])
    scene["scales"][:] = 3.0  # each covers the whole image
    scene["opacities"][:] = 0.95
    rgb, alpha, _ = assert_parity(scene)
    # T: 0.05, 0.0025, 1.25e-4, then <= 1e-4 stops: three Gaussians contribute.
    assert float(alpha[24, 32]) == pytest.approx(1 - 0.05**3, abs=2e-6)
    w = torch.tensor([0.95, 0.95 * 0.05, 0.95 * 0.0025])
    f = scene["features"][:3]
    centre = (w[:, None] * f).sum(0)
    torch.testing.assert_close(rgb[24, 32], centre, atol=1e-4, rtol=0)


def test_rotated_camera():
    scene = random_scene(250, 11)
    scene["means"] = scene["means"] - torch.tensor([0.0, 0.0, 3.0])
    a = 0.4
    c, s = math.cos(a), math.sin(a)
    vm = torch.eye(4)
    vm[:3, :3] = torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    vm[:3, 3] = torch.tensor([0.1, -0.2, 3.0])
    assert_parity(scene, viewmat=vm)
