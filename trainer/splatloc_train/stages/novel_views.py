"""Stage ``novel_views`` (on by default): each keyframe re-rendered from virtual
cameras 35 degrees to either side, whose descriptors of the landmarks are merged
into theirs, and from closer ones (``NovelViewConfig.close_ups``), whose are kept
beside them
(:mod:`splatloc_train.novel_views`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..artifacts import Keyframes, Landmarks, LandmarkViews, Observations
from ..novel_views import merge_descriptors, novel_view_descriptors
from .context import Run

UPSTREAM = "keyframes"
"""The stage whose config this one's includes (it runs on that stage's output)."""
READS = ("novel_views",)
"""The TrainConfig fields this stage adds to its upstream's config: a change to any
of them redoes it and the stages after it."""


def run(ctx: Run) -> dict[str, Any]:
    """Descriptors of the landmarks in virtual views of every keyframe: the orbits'
    merged into the fused ones, the close-ups' on their own (``landmark_views.npz``;
    the exporter prefers the merged and packs the close-ups)."""
    from ..features.networks import pretrained

    cfg = ctx.config.novel_views
    if not cfg.views:
        return {"files": [], "skipped": True}
    lm = Landmarks.load(ctx.ws)
    kf = Keyframes.load(ctx.ws)
    index = Observations.load(ctx.ws).keyframe_index
    off = kf.visible_offsets.astype(np.int64)
    seen = kf.visible_indices.astype(np.int64)

    def frames():
        for j, i in enumerate(ctx.bar(index, desc="novel views", unit="kf")):
            f = ctx.train[int(i)]
            yield f.rgb, f.depth, f.T_wc, seen[off[j] : off[j + 1]]

    views, counts = novel_view_descriptors(
        frames(),
        ctx.train.camera,
        lm.xyz.astype(np.float64),
        pretrained(ctx.config.extractor),
        cfg,
    )
    k = len(cfg.yaw_deg)
    merged = merge_descriptors(lm.descriptors, views[:k], counts[:k], cfg.weight)
    files = [
        LandmarkViews(
            descriptors=merged.astype(np.float16),
            counts=counts[:k],
            close_ups=views[k:].astype(np.float16),
            close_up_counts=counts[k:],
        ).save(ctx.ws)
    ]
    covered = float((counts.sum(0) > 0).mean())
    close = float((counts[k:].sum(0) > 0).mean()) if len(cfg.close_ups) else 0.0
    ctx.log(
        f"novel views: {len(cfg.views)} per keyframe; {100 * covered:.0f} % of "
        f"the landmarks seen in at least one, {100 * close:.0f} % in a close-up"
    )
    return {
        "files": files,
        "views_per_keyframe": len(cfg.views),
        "landmarks_covered": covered,
        "landmarks_in_close_ups": close,
        "renders_per_landmark_median": float(np.median(counts.sum(0))),
    }
