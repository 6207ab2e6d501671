"""Image quality of renders: PSNR and SSIM. SSIM is one torch function, so the
training loss and the reported numbers are the same SSIM (scikit-image's)."""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F


def _gauss_kernel(size: int = 11, sigma: float = 1.5) -> torch.Tensor:
    x = torch.arange(size, dtype=torch.float32) - (size - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    return g / g.sum()


_SSIM_KERNEL = _gauss_kernel()


def ssim_torch(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Mean SSIM of [H, W, C] images in [0, 1]: 11-tap Gaussian window (sigma 1.5),
    K = (0.01, 0.03), statistics over the valid (unpadded) region, which is
    scikit-image's ``structural_similarity(gaussian_weights=True,
    use_sample_covariance=False, data_range=1)``."""
    c = x.shape[-1]
    stack = torch.cat([x, y, x * x, y * y, x * y], dim=-1).permute(2, 0, 1)[None]
    k = _SSIM_KERNEL.to(x)
    f = F.conv2d(stack, k.view(1, 1, -1, 1).expand(5 * c, 1, -1, 1), groups=5 * c)
    f = F.conv2d(f, k.view(1, 1, 1, -1).expand(5 * c, 1, 1, -1), groups=5 * c)
    mx, my, xx, yy, xy = f[0].split(c)
    c1, c2 = 0.01**2, 0.03**2
    vx, vy, cov = xx - mx * mx, yy - my * my, xy - mx * my
    num = (2 * mx * my + c1) * (2 * cov + c2)
    return (num / ((mx * mx + my * my + c1) * (vx + vy + c2))).mean()


def _as_unit_float(a: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype == np.uint8:
        return a.astype(np.float64) / 255.0
    if a.dtype.kind != "f":
        raise ValueError(f"{name} must be uint8 or float in [0, 1], got {a.dtype}")
    return a.astype(np.float64)


def _pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x, y = _as_unit_float(a, "a"), _as_unit_float(b, "b")
    if x.shape != y.shape or x.ndim not in (2, 3):
        raise ValueError(
            f"a and b must be HxW or HxWxC of one shape, got {x.shape} and {y.shape}"
        )
    return x, y


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB (peak 1, or 255 for uint8); inf if equal."""
    x, y = _pair(a, b)
    mse = float(np.mean((x - y) ** 2))
    return math.inf if mse == 0 else -10.0 * math.log10(mse)


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    """Mean SSIM (see :func:`ssim_torch`); 1.0 for identical images."""
    x, y = _pair(a, b)
    if min(x.shape[:2]) < len(_SSIM_KERNEL):
        raise ValueError(
            f"images must be at least {len(_SSIM_KERNEL)} px on each "
            f"side for SSIM, got {x.shape[:2]}"
        )
    x = x if x.ndim == 3 else x[..., None]
    y = y if y.ndim == 3 else y[..., None]
    with torch.no_grad():
        return float(ssim_torch(torch.from_numpy(x), torch.from_numpy(y)))
