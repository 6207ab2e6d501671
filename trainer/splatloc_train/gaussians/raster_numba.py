"""CPU tile rasterizer in numba: forward and a hand-written backward (gsplat math).

Layout: Gaussians are stably sorted by depth (ties keep index order, as gsplat's
stable radix sort does), then binned into 16x16 tiles by a counting sort that keeps
that order. Forward and backward run ``prange`` over tiles; inside a tile a Gaussian
touches only the pixels of its 3.33-sigma bbox (exact: outside it alpha < 1/255).
The backward writes one gradient row per (tile, Gaussian) intersection, so threads
never share a write, and a sequential pass sums the rows per Gaussian; the result
is deterministic.

Pixel centres are integers here (our convention); the tile binning adds
``GSPLAT_PIXEL_OFFSET`` so tiles match gsplat's exactly.
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit, prange

from .constants import ALPHA_MAX, ALPHA_MIN, GSPLAT_PIXEL_OFFSET, T_MIN, TILE_SIZE

# float32 literals: a float64 global would promote the whole inner loop.
_AMAX = np.float32(ALPHA_MAX)
_AMIN = np.float32(ALPHA_MIN)
_TMIN = np.float32(T_MIN)
_OFFSET = np.float32(GSPLAT_PIXEL_OFFSET)
_HALF = np.float32(0.5)
_ONE = np.float32(1.0)
_TILE = TILE_SIZE
_TILE_PIXELS = TILE_SIZE * TILE_SIZE
_TILE_F = np.float32(TILE_SIZE)
_N_GRADS = 6  # mean x, mean y, conic a, b, c, opacity; features follow


@njit(cache=True, inline="always")
def _tile_rect(mx, my, rx, ry, tiles_x, tiles_y):
    """Tiles [tx0, tx1) x [ty0, ty1) touched by a bbox, as gsplat's isect_tiles."""
    rx = np.float32(rx)
    ry = np.float32(ry)
    gx = mx + _OFFSET
    gy = my + _OFFSET
    tx0 = min(max(0, int(np.floor((gx - rx) / _TILE_F))), tiles_x)
    tx1 = min(max(0, int(np.ceil((gx + rx) / _TILE_F))), tiles_x)
    ty0 = min(max(0, int(np.floor((gy - ry) / _TILE_F))), tiles_y)
    ty1 = min(max(0, int(np.ceil((gy + ry) / _TILE_F))), tiles_y)
    return tx0, tx1, ty0, ty1


@njit(cache=True)
def _bin_tiles(means2d, radii, order, tiles_x, tiles_y):
    """Counting sort of (tile, Gaussian) intersections, depth order kept per tile.

    Returns ``start`` [n_tiles + 1] and ``gids`` [n_isect]: tile t owns
    gids[start[t]:start[t + 1]], front to back.
    """
    n_tiles = tiles_x * tiles_y
    start = np.zeros(n_tiles + 1, np.int64)
    for g in range(means2d.shape[0]):
        if radii[g, 0] <= 0 or radii[g, 1] <= 0:
            continue
        tx0, tx1, ty0, ty1 = _tile_rect(
            means2d[g, 0], means2d[g, 1], radii[g, 0], radii[g, 1], tiles_x, tiles_y
        )
        for ty in range(ty0, ty1):
            for tx in range(tx0, tx1):
                start[ty * tiles_x + tx + 1] += 1
    for t in range(n_tiles):
        start[t + 1] += start[t]
    fill = start[:-1].copy()
    gids = np.empty(start[n_tiles], np.int64)
    for i in range(order.shape[0]):
        g = order[i]
        if radii[g, 0] <= 0 or radii[g, 1] <= 0:
            continue
        tx0, tx1, ty0, ty1 = _tile_rect(
            means2d[g, 0], means2d[g, 1], radii[g, 0], radii[g, 1], tiles_x, tiles_y
        )
        for ty in range(ty0, ty1):
            for tx in range(tx0, tx1):
                t = ty * tiles_x + tx
                gids[fill[t]] = g
                fill[t] += 1
    return start, gids


@njit(cache=True, inline="always")
def _pixel_box(mx, my, rx, ry, x0, x1, y0, y1):
    """Pixels of a Gaussian's bbox inside a tile's [x0, x1) x [y0, y1)."""
    rx = np.float32(rx)
    ry = np.float32(ry)
    bx0 = max(x0, int(np.ceil(mx - rx)))
    bx1 = min(x1, int(np.floor(mx + rx)) + 1)
    by0 = max(y0, int(np.ceil(my - ry)))
    by1 = min(y1, int(np.floor(my + ry)) + 1)
    return bx0, bx1, by0, by1


@njit(cache=True, parallel=True)
def _forward(means2d, conics, opacities, feats, radii, start, gids, width, height):
    tiles_x = (width + _TILE - 1) // _TILE
    n_ch = feats.shape[1]
    image = np.zeros((height, width, n_ch), np.float32)
    t_final = np.ones((height, width), np.float32)
    last = np.full((height, width), -1, np.int64)
    for t in prange(start.shape[0] - 1):
        ty = t // tiles_x
        x0 = (t - ty * tiles_x) * _TILE
        y0 = ty * _TILE
        x1 = min(x0 + _TILE, width)
        y1 = min(y0 + _TILE, height)
        trans = np.ones(_TILE_PIXELS, np.float32)
        acc = np.zeros((_TILE_PIXELS, n_ch), np.float32)
        last_k = np.full(_TILE_PIXELS, -1, np.int64)
        done = np.zeros(_TILE_PIXELS, np.bool_)
        n_done = 0
        n_pix = (x1 - x0) * (y1 - y0)
        for k in range(start[t], start[t + 1]):
            g = gids[k]
            mx = means2d[g, 0]
            my = means2d[g, 1]
            ca = conics[g, 0]
            cb = conics[g, 1]
            cc = conics[g, 2]
            op = opacities[g]
            bx0, bx1, by0, by1 = _pixel_box(
                mx, my, radii[g, 0], radii[g, 1], x0, x1, y0, y1
            )
            for py in range(by0, by1):
                dy = my - np.float32(py)
                for px in range(bx0, bx1):
                    p = (py - y0) * _TILE + (px - x0)
                    if done[p]:
                        continue
                    dx = mx - np.float32(px)
                    sigma = _HALF * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
                    if sigma < 0:
                        continue
                    alpha = min(_AMAX, op * np.exp(-sigma))
                    if alpha < _AMIN:
                        continue
                    next_t = trans[p] * (_ONE - alpha)
                    if next_t <= _TMIN:
                        done[p] = True
                        n_done += 1
                        continue
                    w = alpha * trans[p]
                    for ch in range(n_ch):
                        acc[p, ch] += w * feats[g, ch]
                    trans[p] = next_t
                    last_k[p] = k
            if n_done == n_pix:
                break
        for py in range(y0, y1):
            for px in range(x0, x1):
                p = (py - y0) * _TILE + (px - x0)
                image[py, px, :] = acc[p, :]
                t_final[py, px] = trans[p]
                last[py, px] = last_k[p]
    return image, t_final, last


@njit(cache=True, parallel=True)
def _backward(
    means2d,
    conics,
    opacities,
    feats,
    radii,
    start,
    gids,
    t_final,
    last,
    v_image,
    v_alpha,
):
    height, width = t_final.shape
    tiles_x = (width + _TILE - 1) // _TILE
    n_ch = feats.shape[1]
    grads = np.zeros((gids.shape[0], _N_GRADS + n_ch), np.float32)
    for t in prange(start.shape[0] - 1):
        ty = t // tiles_x
        x0 = (t - ty * tiles_x) * _TILE
        y0 = ty * _TILE
        x1 = min(x0 + _TILE, width)
        y1 = min(y0 + _TILE, height)
        trans = np.ones(_TILE_PIXELS, np.float32)
        t_fin = np.ones(_TILE_PIXELS, np.float32)
        last_k = np.full(_TILE_PIXELS, -1, np.int64)
        v_col = np.zeros((_TILE_PIXELS, n_ch), np.float32)
        v_a = np.zeros(_TILE_PIXELS, np.float32)
        behind = np.zeros((_TILE_PIXELS, n_ch), np.float32)
        g_feat = np.zeros(n_ch, np.float32)
        k_max = -1
        for py in range(y0, y1):
            for px in range(x0, x1):
                p = (py - y0) * _TILE + (px - x0)
                trans[p] = t_final[py, px]
                t_fin[p] = t_final[py, px]
                last_k[p] = last[py, px]
                k_max = max(k_max, last_k[p])
                v_col[p, :] = v_image[py, px, :]
                v_a[p] = v_alpha[py, px]
        for k in range(min(start[t + 1] - 1, k_max), start[t] - 1, -1):
            g = gids[k]
            mx = means2d[g, 0]
            my = means2d[g, 1]
            ca = conics[g, 0]
            cb = conics[g, 1]
            cc = conics[g, 2]
            op = opacities[g]
            g_mx = np.float32(0.0)
            g_my = np.float32(0.0)
            g_a = np.float32(0.0)
            g_b = np.float32(0.0)
            g_c = np.float32(0.0)
            g_op = np.float32(0.0)
            g_feat[:] = 0.0
            bx0, bx1, by0, by1 = _pixel_box(
                mx, my, radii[g, 0], radii[g, 1], x0, x1, y0, y1
            )
            for py in range(by0, by1):
                dy = my - np.float32(py)
                for px in range(bx0, bx1):
                    p = (py - y0) * _TILE + (px - x0)
                    if k > last_k[p]:
                        continue
                    dx = mx - np.float32(px)
                    sigma = _HALF * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
                    if sigma < 0:
                        continue
                    vis = np.exp(-sigma)
                    alpha = min(_AMAX, op * vis)
                    if alpha < _AMIN:
                        continue
                    ra = _ONE / (_ONE - alpha)
                    trans[p] *= ra
                    fac = alpha * trans[p]
                    v_al = t_fin[p] * ra * v_a[p]
                    for ch in range(n_ch):
                        f = feats[g, ch]
                        g_feat[ch] += fac * v_col[p, ch]
                        v_al += (f * trans[p] - behind[p, ch] * ra) * v_col[p, ch]
                        behind[p, ch] += f * fac
                    if op * vis <= _AMAX:
                        v_sigma = -op * vis * v_al
                        g_a += _HALF * v_sigma * dx * dx
                        g_b += v_sigma * dx * dy
                        g_c += _HALF * v_sigma * dy * dy
                        g_mx += v_sigma * (ca * dx + cb * dy)
                        g_my += v_sigma * (cb * dx + cc * dy)
                        g_op += vis * v_al
            grads[k, 0] = g_mx
            grads[k, 1] = g_my
            grads[k, 2] = g_a
            grads[k, 3] = g_b
            grads[k, 4] = g_c
            grads[k, 5] = g_op
            grads[k, _N_GRADS:] = g_feat
    return grads


@njit(cache=True)
def _reduce(gids, grads, n_gaussians):
    out = np.zeros((n_gaussians, grads.shape[1]), np.float64)
    for k in range(gids.shape[0]):
        out[gids[k], :] += grads[k, :]
    return out.astype(np.float32)


def _check(name: str, t: torch.Tensor, shape: tuple, dtype: torch.dtype) -> None:
    if t.dtype != dtype or t.device.type != "cpu":
        raise ValueError(
            f"{name} must be a CPU {dtype} tensor, got {t.dtype} on {t.device}"
        )
    if t.dim() != len(shape) or any(
        want not in (-1, got) for want, got in zip(shape, t.shape, strict=True)
    ):
        raise ValueError(
            f"{name} must have shape {shape} (-1 = any), got {tuple(t.shape)}"
        )
    if dtype.is_floating_point and not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} contains NaN or Inf; cull such Gaussians first")


def _validate(means2d, conics, opacities, feats, radii, depths, width, height):
    """Everything numba indexes is checked here: numba does not bounds-check."""
    n = means2d.shape[0] if means2d.dim() == 2 else -1
    _check("means2d", means2d, (n, 2), torch.float32)
    _check("conics", conics, (n, 3), torch.float32)
    _check("opacities", opacities, (n,), torch.float32)
    _check("feats", feats, (n, -1), torch.float32)
    _check("radii", radii, (n, 2), torch.int32)
    _check("depths", depths, (n,), torch.float32)
    if feats.shape[1] < 1:
        raise ValueError("feats needs at least one channel")
    if int(width) != width or int(height) != height or width < 1 or height < 1:
        raise ValueError(f"image size must be positive integers, got {width}x{height}")
    if n > 0 and int(radii.min()) < 0:
        raise ValueError("radii must be >= 0")


def _np(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().numpy())


class _RasterizeNumba(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d, conics, opacities, feats, radii, depths, width, height):
        arrays = [_np(t) for t in (means2d, conics, opacities, feats, radii)]
        order = np.argsort(_np(depths), kind="stable")
        tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
        tiles_y = (height + TILE_SIZE - 1) // TILE_SIZE
        start, gids = _bin_tiles(arrays[0], arrays[4], order, tiles_x, tiles_y)
        image, t_final, last = _forward(*arrays, start, gids, width, height)
        ctx.state = (arrays, start, gids, t_final, last)
        alpha = torch.from_numpy(1.0 - t_final)[..., None]
        return torch.from_numpy(image), alpha

    @staticmethod
    def backward(ctx, v_image, v_alpha):
        arrays, start, gids, t_final, last = ctx.state
        grads = _backward(
            *arrays, start, gids, t_final, last, _np(v_image), _np(v_alpha[..., 0])
        )
        g = torch.from_numpy(_reduce(gids, grads, arrays[0].shape[0]))
        return g[:, 0:2], g[:, 2:5], g[:, 5], g[:, 6:], None, None, None, None


def rasterize_numba(
    means2d: torch.Tensor,
    conics: torch.Tensor,
    opacities: torch.Tensor,
    feats: torch.Tensor,
    radii: torch.Tensor,
    depths: torch.Tensor,
    width: int,
    height: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Alpha-blend screen-space Gaussians front to back: image [H, W, C], alpha
    [H, W, 1]. Differentiable in means2d, conics, opacities and feats.

    ``radii`` [M, 2] int32 (0 = skip), ``depths`` [M] only order the Gaussians.
    Background is zero (add ``(1 - alpha) * background`` outside if needed).
    """
    _validate(means2d, conics, opacities, feats, radii, depths, width, height)
    return _RasterizeNumba.apply(
        means2d, conics, opacities, feats, radii, depths, int(width), int(height)
    )
