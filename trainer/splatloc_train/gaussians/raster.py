"""The one differentiable rasterizer interface: project, cull, blend.

``rasterize`` renders features, expected depth and alpha of 3D Gaussians seen by a
pinhole camera, with gsplat 1.5's math and constants. Backends share the torch
projection and differ only in the blending kernel:

- ``numba``: CPU tile rasterizer with a hand-written backward (the training path);
- ``torch``: slow pure-torch reference (tests);
- ``gsplat``: gsplat's CUDA kernel (only when CUDA is available);
- ``auto``: ``gsplat`` for CUDA tensors, ``numba`` otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from splatloc_rt.camera import Camera

from .constants import DEPTH_ALPHA_FLOOR
from .project import project_gaussians
from .raster_gsplat import rasterize_gsplat
from .raster_numba import rasterize_numba
from .raster_torch import rasterize_torch

Backend = Literal["auto", "numba", "torch", "gsplat"]
_BACKENDS = {
    "numba": rasterize_numba,
    "torch": rasterize_torch,
    "gsplat": rasterize_gsplat,
}


@dataclass(frozen=True)
class RasterInfo:
    """What densification and callers need from a render."""

    ids: torch.Tensor
    """[M] int64 indices of the visible Gaussians into the inputs."""
    means2d: torch.Tensor
    """[M, 2] pixel positions (integer-centred); its ``.grad`` is kept after
    ``backward()`` (the densification signal)."""
    radii: torch.Tensor
    """[M, 2] int32 screen radii in pixels."""
    depths: torch.Tensor
    """[M] camera z of the visible Gaussians."""
    backend: str
    """The backend that ran."""


def _as_viewmat(viewmat: torch.Tensor | np.ndarray, like: torch.Tensor) -> torch.Tensor:
    if isinstance(viewmat, np.ndarray):
        viewmat = torch.from_numpy(viewmat)
    if not isinstance(viewmat, torch.Tensor) or viewmat.shape != (4, 4):
        raise ValueError(
            "viewmat must be a 4x4 world-to-camera matrix (invert T_wc with "
            f"splatloc_rt.geometry.invert_pose), got {getattr(viewmat, 'shape', None)}"
        )
    if not bool(torch.isfinite(viewmat).all()):
        raise ValueError("viewmat contains NaN or Inf")
    return viewmat.to(device=like.device, dtype=like.dtype)


def _validate(means, quats, scales, opacities, features, camera) -> None:
    if not isinstance(camera, Camera):
        raise ValueError(
            f"camera must be a splatloc_rt.camera.Camera, got {type(camera).__name__}"
        )
    if not isinstance(means, torch.Tensor) or means.dim() != 2 or means.shape[1] != 3:
        raise ValueError(
            f"means must be a [N, 3] tensor, got {getattr(means, 'shape', means)}"
        )
    n = means.shape[0]
    expected = {"quats": (n, 4), "scales": (n, 3), "opacities": (n,)}
    for name, t in (("quats", quats), ("scales", scales), ("opacities", opacities)):
        if not isinstance(t, torch.Tensor) or tuple(t.shape) != expected[name]:
            raise ValueError(
                f"{name} must have shape {expected[name]} to match means, "
                f"got {tuple(getattr(t, 'shape', ()))}"
            )
    if (
        not isinstance(features, torch.Tensor)
        or features.dim() != 2
        or (features.shape[0] != n or features.shape[1] < 1)
    ):
        raise ValueError(
            f"features must be [N, C] with N={n} and C >= 1 (colour 3 + score 1 is "
            f"the usual), got {tuple(getattr(features, 'shape', ()))}"
        )
    for name, t in (
        ("means", means),
        ("quats", quats),
        ("scales", scales),
        ("opacities", opacities),
        ("features", features),
    ):
        if t.dtype != torch.float32:
            raise ValueError(f"{name} must be float32, got {t.dtype}; use .float()")
        if t.device != means.device:
            raise ValueError(f"{name} is on {t.device} but means is on {means.device}")
        if not bool(torch.isfinite(t).all()):
            raise ValueError(f"{name} contains NaN or Inf")
    if n and bool((scales <= 0).any()):
        raise ValueError("scales must be > 0 (pass exp(log_scales), not log-scales)")
    if n and bool(((opacities < 0) | (opacities > 1)).any()):
        raise ValueError(
            "opacities must be in [0, 1] (pass sigmoid(logits), not logits)"
        )


def rasterize(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    features: torch.Tensor,
    viewmat: torch.Tensor | np.ndarray,
    camera: Camera,
    backend: Backend = "auto",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, RasterInfo]:
    """Render Gaussians: (render [H, W, C], depth [H, W, 1], alpha [H, W, 1], info).

    ``means`` [N, 3] world positions, ``quats`` [N, 4] (w, x, y, z; normalised here),
    ``scales`` [N, 3] > 0, ``opacities`` [N] in [0, 1], ``features`` [N, C]; all
    float32 on one device. ``viewmat`` is world-to-camera (OpenCV axes). Depth is the
    expected planar z, sum(w z) / alpha (0 where nothing was hit); the background is
    zero. Gradients flow to all five Gaussian inputs (and ``viewmat`` if it needs
    grad); only visible Gaussians enter the graph.
    """
    _validate(means, quats, scales, opacities, features, camera)
    if backend == "auto":
        backend = "gsplat" if means.device.type == "cuda" else "numba"
    if backend not in _BACKENDS:
        raise ValueError(
            f"backend must be one of auto, {', '.join(_BACKENDS)}; got {backend!r}"
        )
    if backend != "gsplat" and means.device.type != "cpu":
        raise ValueError(
            f"backend={backend!r} runs on CPU tensors, got {means.device}; "
            "use backend='gsplat' for CUDA"
        )
    viewmat = _as_viewmat(viewmat, means)
    with torch.no_grad():
        visible = project_gaussians(
            means, quats, scales, viewmat.detach(), camera
        ).visible
        ids = torch.nonzero(visible).squeeze(1)
    proj = project_gaussians(means[ids], quats[ids], scales[ids], viewmat, camera)
    means2d = proj.means2d
    if means2d.requires_grad:
        means2d.retain_grad()
    feats = torch.cat([features[ids], proj.depths[:, None]], dim=1)
    image, alpha = _BACKENDS[backend](
        means2d,
        proj.conics,
        opacities[ids],
        feats,
        proj.radii,
        proj.depths,
        camera.width,
        camera.height,
    )
    render = image[..., :-1]
    depth = image[..., -1:] / alpha.clamp(min=DEPTH_ALPHA_FLOOR)
    info = RasterInfo(ids, means2d, proj.radii, proj.depths.detach(), backend)
    return render, depth, alpha, info
