"""EWA projection of 3D Gaussians to the image, in torch autograd (gsplat 1.5 math).

Differences from gsplat are conventions only: our pixel centres are integers, so
``means2d`` is gsplat's minus :data:`GSPLAT_PIXEL_OFFSET`, and the FOV clamp and the
"inside the image" test add the offset back where gsplat uses its own ``cx``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from splatloc_rt.camera import Camera

from .constants import (
    EPS2D,
    FAR_PLANE,
    FOV_CLAMP_MARGIN,
    GSPLAT_PIXEL_OFFSET,
    NEAR_PLANE,
    RADIUS_SIGMAS,
)

_MAX_RADIUS = 2**30


@dataclass(frozen=True)
class Projected:
    """Screen-space Gaussians, one row per input Gaussian."""

    means2d: torch.Tensor
    """[N, 2] pixel positions, integer-centred (pixel (0, 0) is at 0, 0)."""
    conics: torch.Tensor
    """[N, 3] inverse 2D covariance (a, b, c): sigma = a dx^2/2 + b dx dy + c dy^2/2."""
    depths: torch.Tensor
    """[N] camera-frame z in metres."""
    radii: torch.Tensor
    """[N, 2] int32 screen radius per axis in pixels; 0 marks a culled Gaussian."""

    @property
    def visible(self) -> torch.Tensor:
        """[N] bool: not culled."""
        return (self.radii > 0).all(dim=-1)


def quat_to_rotmat(quats: torch.Tensor) -> torch.Tensor:
    """Rotation matrices [N, 3, 3] from (w, x, y, z) quaternions, normalised here
    (as in gsplat), so their norm carries no meaning."""
    w, x, y, z = F.normalize(quats, dim=-1).unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(-1, 3, 3)


def project_gaussians(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    viewmat: torch.Tensor,
    camera: Camera,
) -> Projected:
    """Project Gaussians with the pinhole EWA approximation.

    ``viewmat`` is world-to-camera (OpenCV axes). Culled rows (behind the near plane,
    beyond the far plane, bbox outside the image, non-finite) get radii 0; their other
    values are meaningless and must not enter a loss (``rasterize`` drops them before
    building the graph).
    """
    rot, trans = viewmat[:3, :3], viewmat[:3, 3]
    means_c = means @ rot.T + trans
    x, y, z = means_c.unbind(-1)
    # Square root of the camera-frame covariance, L L^T = R_view R S S^T R^T R_view^T;
    # working with L avoids batched 3x3 matmuls, the slowest torch ops here.
    sqrt_c = torch.einsum("ij,njk->nik", rot, quat_to_rotmat(quats) * scales[:, None])

    fx, fy, width, height = camera.fx, camera.fy, camera.width, camera.height
    cx, cy = camera.cx, camera.cy
    # gsplat's clamp limits use its own principal point (ours + 0.5).
    cx_gs, cy_gs = cx + GSPLAT_PIXEL_OFFSET, cy + GSPLAT_PIXEL_OFFSET
    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    lim_x_pos = (width - cx_gs) / fx + FOV_CLAMP_MARGIN * tan_x
    lim_x_neg = cx_gs / fx + FOV_CLAMP_MARGIN * tan_x
    lim_y_pos = (height - cy_gs) / fy + FOV_CLAMP_MARGIN * tan_y
    lim_y_neg = cy_gs / fy + FOV_CLAMP_MARGIN * tan_y
    tx = z * torch.clamp(x / z, min=-lim_x_neg, max=lim_x_pos)
    ty = z * torch.clamp(y / z, min=-lim_y_neg, max=lim_y_pos)

    # EWA: cov2d = J L (J L)^T, with the Jacobian J = [[fx/z, 0, -fx tx/z^2],
    # [0, fy/z, -fy ty/z^2]] applied row by row.
    jl_x = (fx / z)[:, None] * sqrt_c[:, 0] - (fx * tx / z**2)[:, None] * sqrt_c[:, 2]
    jl_y = (fy / z)[:, None] * sqrt_c[:, 1] - (fy * ty / z**2)[:, None] * sqrt_c[:, 2]
    a = (jl_x * jl_x).sum(-1) + EPS2D
    b = (jl_x * jl_y).sum(-1)
    c = (jl_y * jl_y).sum(-1) + EPS2D
    det = (a * c - b * b).clamp(min=1e-10)
    conics = torch.stack([c / det, -b / det, a / det], dim=-1)
    means2d = torch.stack([fx * x / z + cx, fy * y / z + cy], dim=-1)

    with torch.no_grad():
        radii = torch.ceil(RADIUS_SIGMAS * torch.sqrt(torch.stack([a, c], dim=-1)))
        gs = means2d + GSPLAT_PIXEL_OFFSET
        keep = (
            (z > NEAR_PLANE)
            & (z < FAR_PLANE)
            & torch.isfinite(means2d).all(dim=-1)
            & torch.isfinite(conics).all(dim=-1)
            & torch.isfinite(radii).all(dim=-1)
            & (gs[:, 0] + radii[:, 0] > 0)
            & (gs[:, 0] - radii[:, 0] < width)
            & (gs[:, 1] + radii[:, 1] > 0)
            & (gs[:, 1] - radii[:, 1] < height)
        )
        radii = torch.where(keep[:, None], radii, torch.zeros_like(radii))
        # Only degenerate Gaussians reach 2^30 px; the clamp keeps the int32 cast safe.
        radii = radii.clamp(max=_MAX_RADIUS).to(torch.int32)
    return Projected(means2d, conics, z, radii)
