"""Stage ``gaussians`` (optional): the Gaussian map with learned landmark scores."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..data import Sequence
from .context import Run, dense_keyframes

UPSTREAM = "observe"
"""The stage whose config this one's includes (it runs on that stage's output)."""
READS = ("gaussians",)
"""The TrainConfig fields this stage adds to its upstream's config: a change to any
of them redoes it and the stages after it."""


def run(ctx: Run) -> dict[str, Any]:
    """Train the Gaussians on the keyframes, save them, and render held-out test
    views."""
    from ..gaussians.figures import save_render_comparison
    from ..gaussians.ply import write_gaussians_ply
    from ..gaussians.renders import render_views
    from ..gaussians.train import PRESETS as GAUSSIAN_PRESETS
    from ..gaussians.train import train_gaussians

    cfg = ctx.config
    if cfg.gaussians is None:
        return {"files": [], "skipped": True}
    frames = [
        (f.rgb, f.depth, f.T_wc, score[0, 0].numpy())
        for f, _, score in dense_keyframes(ctx, "score maps")
    ]
    res = train_gaussians(
        frames,
        ctx.train.camera,
        # key pixels as the observe stage spawned them, whatever the network
        dataclasses.replace(
            GAUSSIAN_PRESETS[cfg.gaussians], key_score_threshold=cfg.spawn_threshold
        ),
        progress=ctx.progress,
        log=ctx.log,
    )
    del frames
    write_gaussians_ply(res.model, ctx.ws.path("gaussians.ply"))
    rec: dict[str, Any] = {
        "files": ["gaussians.ply"],
        "gaussians": int(res.model.means.shape[0]),
        "train_seconds": res.seconds,
        "phase_seconds": res.phase_seconds,
        "iterations": res.iterations,
    }
    if "test" in ctx.dataset.splits:
        ev, views = _test_view_metrics(res.model, ctx.dataset.test)
        rec.update(
            test_psnr=ev["psnr"],
            test_ssim=ev["ssim"],
            test_psnr_observed=ev["psnr_observed"],
            test_observed_fraction=ev["observed_fraction"],
        )
        shown = views[:: max(1, len(views) // 2)][:2]
        renders = render_views(res.model, views[0].camera, [v.T_wc for v in shown])
        save_render_comparison(
            ctx.ws.path("renders.png"), renders, [v.rgb for v in shown]
        )
        rec["files"].append("renders.png")
        ctx.log(
            f"gaussians: test-view PSNR {ev['psnr']:.2f} dB "
            f"({ev['psnr_observed']:.2f} dB on the "
            f"{100 * ev['observed_fraction']:.0f} % of pixels the map covers), "
            f"SSIM {ev['ssim']:.3f}"
        )
    return rec


def _test_view_metrics(
    model: Any, test: Sequence, frames: int = 10
) -> tuple[dict, list]:
    """Rendering metrics of ``model`` on ``frames`` evenly spread valid test frames
    (:func:`~splatloc_train.gaussians.renders.evaluate_renders`), and those frames."""
    from ..gaussians.renders import evaluate_renders

    pick = np.linspace(0, len(test) - 1, min(frames, len(test))).astype(int)
    views = [test[int(i)] for i in pick if test.valid[int(i)]]
    ev = evaluate_renders(model, test.camera, [(v.rgb, v.T_wc) for v in views])
    return ev, views
