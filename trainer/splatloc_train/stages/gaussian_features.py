"""Stage ``gaussian_features`` (with Gaussians): alpha-blended per-Gaussian latents,
the LangSplat-style baseline of the descriptor field."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..artifacts import GaussianFeatures
from .context import Run, dense_keyframes

UPSTREAM = "gaussians"
"""The stage whose config this one's includes (it runs on that stage's output)."""
READS = ("alpha_features",)
"""The TrainConfig fields this stage adds to its upstream's config: a change to any
of them redoes it and the stages after it."""


def run(ctx: Run) -> dict[str, Any]:
    """Fit the alpha-blended latent of every Gaussian to the keyframes' dense
    descriptor maps (block means at the fitting resolution, renormalised)."""
    from ..gaussians.features import fit_alpha_features
    from ..gaussians.imaging import downscaled_camera, pixel_blocks
    from ..gaussians.ply import read_gaussians_ply

    cfg = ctx.config
    if cfg.gaussians is None:
        return {"files": [], "skipped": True}
    s = cfg.alpha_features.downscale
    views = []
    for f, desc, _ in dense_keyframes(ctx, "descriptor maps"):
        d = pixel_blocks(desc[0].permute(1, 2, 0).numpy(), s).mean(2)
        d /= np.maximum(np.linalg.norm(d, axis=2, keepdims=True), 1e-12)
        views.append((d, f.T_wc))
    model = read_gaussians_ply(ctx.ws.path("gaussians.ply"))
    res = fit_alpha_features(
        model,
        downscaled_camera(ctx.train.camera, s),
        views,
        cfg.alpha_features,
        progress=ctx.progress,
        log=ctx.log,
    )
    files = [
        GaussianFeatures(
            latent=res.latent.astype(np.float16), mean=res.mean, basis=res.basis
        ).save(ctx.ws)
    ]
    return {
        "files": files,
        "explained_variance": res.explained_variance,
        "render_cosine": res.render_cosine,
        "l1_per_pass": list(res.history),
    }
