"""rasterize(): conventions, input validation, gsplat oracles, numba bounds checks."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import invert_pose, look_at, matrix_to_quat_wxyz
from splatloc_train.gaussians import rasterize
from splatloc_train.gaussians.constants import GSPLAT_PIXEL_OFFSET
from splatloc_train.gaussians.project import project_gaussians
from splatloc_train.gaussians.raster_numba import rasterize_numba

CAM = Camera(50.0, 50.0, 19.5, 14.5, 40, 30)


def scene(n=60, seed=0):
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(n, 3, generator=g) * 0.4 + torch.tensor([0.0, 0.0, 2.5])
    return [
        means,
        torch.randn(n, 4, generator=g),
        torch.rand(n, 3, generator=g) * 0.1 + 0.02,
        torch.rand(n, generator=g) * 0.9 + 0.05,
        torch.rand(n, 4, generator=g),
    ]


def test_pixel_centres_are_integers_and_depth_is_planar_z():
    # A Gaussian on the optical axis lands on the principal point (19.5, 14.5),
    # so the four pixels around it are equal; one on pixel (10, 5) peaks there.
    off = [(10 - CAM.cx) * 3 / CAM.fx, (5 - CAM.cy) * 3 / CAM.fy, 3.0]
    means = torch.tensor([[0.0, 0.0, 2.0], off])
    quats = torch.tensor([[1.0, 0, 0, 0]]).repeat(2, 1)
    scales = torch.full((2, 3), 0.03)
    opac = torch.tensor([0.8, 0.8])
    feats = torch.ones(2, 1)
    _, depth, alpha, _ = rasterize(
        means, quats, scales, opac, feats, torch.eye(4), CAM, backend="numba"
    )
    a = alpha[..., 0]
    torch.testing.assert_close(a[14, 19], a[15, 20])
    torch.testing.assert_close(a[14, 20], a[15, 19])
    assert float(a[5, 10]) == pytest.approx(0.8, rel=1e-6)
    assert float(a[5, 10]) > max(float(a[5, 9]), float(a[5, 11]), float(a[4, 10]))
    assert float(depth[5, 10, 0]) == pytest.approx(3.0, rel=1e-6)
    assert float(depth[14, 19, 0]) == pytest.approx(2.0, rel=1e-6)
    assert float(depth[0, 39, 0]) == 0.0  # nothing there


def _quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def test_world_pose_equals_moving_the_gaussians_and_info():
    # Seen from a look-at pose, the scene renders like the identity view of the
    # Gaussians moved (positions and orientations) into that camera's frame.
    params = scene()
    t_wc = look_at(
        np.array([0.3, -0.2, 0.5]), np.array([0.0, 0.0, 2.5]), np.array([0, -1.0, 0])
    )
    t_cw = invert_pose(t_wc)
    viewmat = torch.from_numpy(t_cw).float()
    means = params[0].clone().requires_grad_(True)
    rgb, depth, alpha, info = rasterize(means, *params[1:], viewmat, CAM)
    (rgb.sum()).backward()
    assert info.backend == "numba"
    assert info.means2d.grad is not None
    assert info.means2d.grad.shape == (info.ids.numel(), 2)
    assert float(means.grad.abs().sum()) > 0

    q_view = torch.from_numpy(matrix_to_quat_wxyz(t_cw[:3, :3])).float()
    moved = [
        params[0] @ viewmat[:3, :3].T + viewmat[:3, 3],
        _quat_mul(q_view.expand(60, 4), torch.nn.functional.normalize(params[1])),
        *params[2:],
    ]
    rgb2, depth2, alpha2, info2 = rasterize(*moved, torch.eye(4), CAM)
    assert torch.equal(info.ids, info2.ids)
    torch.testing.assert_close(rgb2, rgb.detach(), atol=1e-4, rtol=0)
    torch.testing.assert_close(alpha2, alpha.detach(), atol=1e-4, rtol=0)
    torch.testing.assert_close(depth2, depth.detach(), atol=1e-4, rtol=1e-4)


def test_nothing_visible_gives_empty_render_with_gradients():
    params = [t.clone().requires_grad_(True) for t in scene(10)]
    with torch.no_grad():
        params[0][:, 2] = -3.0
    rgb, depth, alpha, info = rasterize(*params, torch.eye(4), CAM)
    assert info.ids.numel() == 0
    total = rgb.abs().sum() + depth.abs().sum() + alpha.abs().sum()
    assert float(total.detach()) == 0
    (rgb.sum() + alpha.sum()).backward()
    assert float(params[0].grad.abs().sum()) == 0


@pytest.mark.parametrize(
    ("index", "bad", "message"),
    [
        (0, torch.zeros(5, 2), "means must be a"),
        (1, torch.zeros(4, 4), "quats must have shape"),
        (2, -torch.ones(5, 3), "scales must be > 0"),
        (3, torch.full((5,), 2.0), "opacities must be in"),
        (4, torch.zeros(3, 3), "features must be"),
        (4, torch.zeros(5, 3, dtype=torch.float64), "features must be float32"),
        (0, torch.full((5, 3), float("nan")), "means contains NaN"),
    ],
)
def test_bad_input_names_the_argument(index, bad, message):
    params = [t[:5] for t in scene()]
    params[index] = bad
    with pytest.raises(ValueError, match=message):
        rasterize(*params, torch.eye(4), CAM)


def test_bad_backend_viewmat_camera():
    params = scene(5)
    with pytest.raises(ValueError, match="backend must be one of"):
        rasterize(*params, torch.eye(4), CAM, backend="cuda")
    with pytest.raises(ValueError, match="viewmat must be a 4x4"):
        rasterize(*params, torch.eye(3), CAM)
    with pytest.raises(ValueError, match="camera must be"):
        rasterize(*params, torch.eye(4), (50, 50, 20, 15, 40, 30))
    with pytest.raises(ValueError, match="contains NaN"):
        rasterize_numba(
            torch.full((1, 2), float("nan")),
            torch.ones(1, 3),
            torch.ones(1),
            torch.ones(1, 2),
            torch.ones(1, 2, dtype=torch.int32),
            torch.ones(1),
            8,
            8,
        )
    with pytest.raises(ValueError, match="radii must be a CPU torch.int32"):
        rasterize_numba(
            torch.ones(1, 2),
            torch.ones(1, 3),
            torch.ones(1),
            torch.ones(1, 2),
            torch.ones(1, 2),
            torch.ones(1),
            8,
            8,
        )


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the no-CUDA error")
def test_gsplat_without_cuda_is_a_clear_error():
    with pytest.raises(RuntimeError, match="needs CUDA"):
        rasterize(*scene(5), torch.eye(4), CAM, backend="gsplat")


def _gsplat_torch_impl():
    try:
        from gsplat.cuda import _torch_impl
    except ImportError:
        return None
    return _torch_impl


@pytest.mark.skipif(
    _gsplat_torch_impl() is None, reason="gsplat is not installed (pip install gsplat)"
)
def test_projection_matches_gsplat_torch_impl():
    impl = _gsplat_torch_impl()
    means, quats, scales, _, _ = scene(400, seed=3)
    means[:50, 0] *= 8.0  # some beyond the fov clamp, some culled
    means[50:60, 2] = -1.0
    viewmat = torch.eye(4)
    ours = project_gaussians(means, quats, scales, viewmat, CAM)
    covars, _ = impl._quat_scale_to_covar_preci(quats, scales, triu=False)
    k = torch.tensor(CAM.K, dtype=torch.float32)
    k[:2, 2] += GSPLAT_PIXEL_OFFSET
    radii, means2d, depths, conics, _ = impl._fully_fused_projection(
        means, covars, viewmat[None], k[None], CAM.width, CAM.height
    )
    assert torch.equal(ours.radii, radii[0])
    vis = ours.visible
    torch.testing.assert_close(
        ours.means2d[vis] + GSPLAT_PIXEL_OFFSET, means2d[0][vis], atol=1e-4, rtol=0
    )
    torch.testing.assert_close(ours.conics[vis], conics[0][vis], rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(ours.depths, depths[0])


@pytest.mark.skipif(
    not torch.cuda.is_available(), reason="CUDA is not available on this machine"
)
def test_gsplat_cuda_matches_numba():
    """Same projection, two blending kernels. gsplat's CUDA exp is a fast
    approximation, so a contribution right at alpha = 1/255 may flip: allow a few
    pixels to differ by up to that much, and compare gradients in relative L2."""
    from test_raster_parity import PARAMS, random_scene, render

    scene_cpu = random_scene(2000, 12)
    cam = Camera(120.0, 120.0, 63.5, 47.5, 128, 96)
    ref = render(scene_cpu, "numba", cam=cam)
    cuda = render({k: v.cuda() for k, v in scene_cpu.items()}, "gsplat", cam=cam)
    assert torch.equal(ref[3].ids, cuda[3].ids.cpu())
    for a, b in ((ref[0], cuda[0]), (ref[2], cuda[2])):  # rgb, alpha
        diff = (b.cpu() - a).abs()
        assert float((diff > 1e-4).float().mean()) < 1e-3
        assert float(diff.max()) < 1e-2
    hit = (ref[2] > 0.1) & (cuda[2].cpu() > 0.1)
    rel = ((cuda[1].cpu() - ref[1]).abs() / ref[1])[hit]
    assert float((rel > 1e-4).float().mean()) < 1e-3
    for name in PARAMS:
        a, b = ref[4][name], cuda[4][name].cpu()
        assert float((a - b).norm() / a.norm()) < 1e-3, name


@pytest.mark.slow  # compiles every kernel again with bounds checks (~20 s)
def test_numba_kernels_under_boundscheck(tmp_path):
    """Compile the kernels fresh with NUMBA_BOUNDSCHECK=1 and render a scene whose
    Gaussians hug the image borders: any out-of-range index raises IndexError."""
    script = textwrap.dedent(
        """
        import torch
        from splatloc_rt.camera import Camera
        from splatloc_train.gaussians import rasterize
        g = torch.Generator().manual_seed(0)
        n = 80
        cam = Camera(30.0, 30.0, 10.5, 8.5, 21, 17)  # partial edge tiles
        means = torch.randn(n, 3, generator=g) * torch.tensor([1.5, 1.5, 0.3])
        means[:, 2] += 2.0
        params = [means, torch.randn(n, 4, generator=g),
                  torch.rand(n, 3, generator=g) * 0.3 + 0.01,
                  torch.rand(n, generator=g), torch.rand(n, 3, generator=g)]
        params = [p.requires_grad_(True) for p in params]
        for backend in ("numba", "torch"):
            rgb, depth, alpha, _ = rasterize(*params, torch.eye(4), cam,
                                             backend=backend)
            (rgb.sum() + depth.sum() + alpha.sum()).backward()
            print(backend, float(alpha.sum()), float(params[0].grad.abs().sum()))
            for p in params:
                p.grad = None
        """
    )
    env = dict(os.environ, NUMBA_BOUNDSCHECK="1", NUMBA_CACHE_DIR=str(tmp_path))
    out = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr[-2000:]
    (numba_line, torch_line) = out.stdout.split("\n")[:2]
    a = [float(v) for v in numba_line.split()[1:]]
    b = [float(v) for v in torch_line.split()[1:]]
    np.testing.assert_allclose(a, b, rtol=1e-4)
