"""Pure-torch reference rasterizer: slow, memory-hungry, and easy to read.

It enumerates every (pixel, Gaussian) pair in each Gaussian's 3.33-sigma bbox, sorts
the pairs by pixel then depth (ties by Gaussian index), drops what gsplat skips
(alpha < 1/255, sigma < 0, everything from the Gaussian that would take T to
<= 1e-4 on), and blends with an exclusive per-pixel cumulative sum of log(1 - alpha)
in float64. Autograd gives every gradient, which is what the tests compare the
numba backward against. Memory is O(pairs): about 1.5 GB at 640x480.
"""

from __future__ import annotations

import torch

from .constants import ALPHA_MAX, ALPHA_MIN, T_MIN


def _pairs(
    means2d: torch.Tensor,
    radii: torch.Tensor,
    depths: torch.Tensor,
    width: int,
    height: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(Gaussian, x, y, pixel) of every bbox pair, sorted by pixel then depth."""
    m = means2d.shape[0]
    live = (radii > 0).all(dim=-1)
    r = radii.to(means2d.dtype)
    x0 = torch.ceil(means2d[:, 0] - r[:, 0]).clamp(min=0).long()
    x1 = torch.floor(means2d[:, 0] + r[:, 0]).clamp(max=width - 1).long()
    y0 = torch.ceil(means2d[:, 1] - r[:, 1]).clamp(min=0).long()
    y1 = torch.floor(means2d[:, 1] + r[:, 1]).clamp(max=height - 1).long()
    nx = (x1 - x0 + 1).clamp(min=0) * live
    ny = (y1 - y0 + 1).clamp(min=0) * live
    counts = nx * ny
    gid = torch.repeat_interleave(torch.arange(m), counts)
    first = torch.cumsum(counts, 0) - counts
    local = torch.arange(gid.shape[0]) - first[gid]
    x = x0[gid] + local % nx[gid]
    y = y0[gid] + local // nx[gid]
    pix = y * width + x
    rank = torch.empty(m, dtype=torch.long)
    rank[torch.sort(depths, stable=True).indices] = torch.arange(m)
    order = torch.argsort(pix * max(m, 1) + rank[gid])
    return gid[order], x[order], y[order], pix[order]


def rasterize_torch(
    means2d: torch.Tensor,
    conics: torch.Tensor,
    opacities: torch.Tensor,
    feats: torch.Tensor,
    radii: torch.Tensor,
    depths: torch.Tensor,
    width: int,
    height: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Same contract as :func:`raster_numba.rasterize_numba` (image [H, W, C],
    alpha [H, W, 1]), computed with torch autograd in float64."""
    out_dtype = feats.dtype
    with torch.no_grad():
        gid, x, y, pix = _pairs(means2d.detach(), radii, depths.detach(), width, height)
    dx = means2d[gid, 0].double() - x.double()
    dy = means2d[gid, 1].double() - y.double()
    con = conics[gid].double()
    sigma = 0.5 * (con[:, 0] * dx * dx + con[:, 2] * dy * dy) + con[:, 1] * dx * dy
    alpha = torch.clamp(opacities[gid].double() * torch.exp(-sigma), max=ALPHA_MAX)
    with torch.no_grad():
        blend = (sigma >= 0) & (alpha >= ALPHA_MIN)
    gid, pix, alpha = gid[blend], pix[blend], alpha[blend]

    def exclusive_log_t(log1m: torch.Tensor, pix: torch.Tensor) -> torch.Tensor:
        """log T before each pair: per-pixel exclusive cumulative sum."""
        _, inverse, counts = torch.unique_consecutive(
            pix, return_inverse=True, return_counts=True
        )
        excl = torch.cumsum(log1m, 0) - log1m
        first = torch.cumsum(counts, 0) - counts
        return excl - excl[first][inverse]

    with torch.no_grad():
        log1m = torch.log1p(-alpha)
        # T is non-increasing along a pixel's list, so the pairs that survive the
        # early stop are a prefix of it.
        alive = exclusive_log_t(log1m, pix) + log1m > torch.log(torch.tensor(T_MIN))
    gid, pix, alpha = gid[alive], pix[alive], alpha[alive]
    log1m = torch.log1p(-alpha)
    weight = alpha * torch.exp(exclusive_log_t(log1m, pix))
    n_pix = width * height
    image = torch.zeros(n_pix, feats.shape[1], dtype=torch.float64)
    image = image.index_add(0, pix, weight[:, None] * feats[gid].double())
    log_t = torch.zeros(n_pix, dtype=torch.float64).index_add(0, pix, log1m)
    alpha_img = 1.0 - torch.exp(log_t)
    return (
        image.reshape(height, width, -1).to(out_dtype),
        alpha_img.reshape(height, width, 1).to(out_dtype),
    )
