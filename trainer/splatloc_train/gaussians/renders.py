"""A trained Gaussian map rendered at given poses, and scored against images."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import invert_pose, is_rigid

from .metrics import psnr, ssim
from .model import GaussianModel
from .raster import Backend


def render_views(
    model: GaussianModel,
    camera: Camera,
    T_wc_list: Sequence[np.ndarray],
    backend: Backend = "auto",
) -> list[dict[str, np.ndarray]]:
    """Render each camera-to-world pose: rgb uint8 HxWx3, depth float32 HxW (0 where
    alpha < 0.5), score float32 HxW (alpha-blended), alpha float32 HxW."""
    views = []
    with torch.no_grad():
        for i, T_wc in enumerate(T_wc_list):
            if not is_rigid(T_wc, atol=1e-4):
                raise ValueError(f"T_wc_list[{i}] must be a finite rigid 4x4 pose")
            viewmat = invert_pose(np.asarray(T_wc, np.float64)).astype(np.float32)
            out, _ = model.render(viewmat, camera, backend)
            alpha = out["alpha"][..., 0].numpy()
            views.append(
                {
                    "rgb": (out["rgb"].clamp(0, 1) * 255).round().byte().numpy(),
                    "depth": np.where(
                        alpha >= 0.5, out["depth"][..., 0].numpy(), 0.0
                    ).astype(np.float32),
                    "score": out["score"][..., 0].numpy().astype(np.float32),
                    "alpha": alpha.astype(np.float32),
                }
            )
    return views


def evaluate_renders(
    model: GaussianModel,
    camera: Camera,
    frames: Sequence[tuple[np.ndarray, np.ndarray]],
) -> dict:
    """PSNR and SSIM of renders at (rgb, T_wc) test frames against their images,
    averaged over frames (LPIPS is not computed: its network weights cannot be
    fetched here). ``psnr_observed`` counts only pixels the model covers (rendered
    alpha >= 0.5, ``observed_fraction`` of them): test views that see surfaces no
    training view saw render black there."""
    if len(frames) == 0:
        raise ValueError("frames is empty: pass (rgb, T_wc) test frames")
    for i, (rgb, _) in enumerate(frames):
        camera.check_image(rgb, f"frames[{i}] rgb")
    renders = render_views(model, camera, [T for _, T in frames])
    pairs = list(zip(renders, frames, strict=True))
    p = [psnr(r["rgb"], rgb) for r, (rgb, _) in pairs]
    s = [ssim(r["rgb"], rgb) for r, (rgb, _) in pairs]
    seen = [r["alpha"] >= 0.5 for r, _ in pairs]
    po = [
        psnr(r["rgb"][m], rgb[m]) if m.any() else math.nan
        for (r, (rgb, _)), m in zip(pairs, seen, strict=True)
    ]
    return {
        "psnr": float(np.mean(p)),
        "ssim": float(np.mean(s)),
        "psnr_observed": float(np.nanmean(po))
        if not np.all(np.isnan(po))
        else math.nan,
        "observed_fraction": float(np.mean([m.mean() for m in seen])),
        "psnr_per_frame": p,
        "ssim_per_frame": s,
        "frames": len(frames),
    }
