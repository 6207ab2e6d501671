"""Stage ``landmarks``: saliency of the key points over the keyframes, greedy
selection. ``Sig`` is the extractor's score at the spawning pixel (what the
official code uses at test time) unless ``landmark_score="learned"``."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..artifacts import Keypoints, Landmarks, Observations, Samples
from ..landmarks import Saliency, saliency, select_landmarks
from .context import Run
from .fused import fused_descriptors, one_per_voxel

UPSTREAM = "gaussians"
"""The stage whose config this one's includes (it runs on that stage's output)."""
POSITIONS = (
    "landmark_score",
    "saliency",
    "selection",
    "landmark_voxel",
    "landmark_selection",
)
"""The TrainConfig fields that decide which landmarks there are and where (the
keyframes stage depends on these, not on how the landmarks' descriptors are made)."""
READS = (*POSITIONS, "landmark_descriptor_k")
"""The TrainConfig fields this stage adds to its upstream's config: a change to any
of them redoes it and the stages after it."""


def _keyframe_depths(ctx: Run, kf: np.ndarray) -> np.ndarray:
    return np.stack(
        [ctx.train[int(i)].depth for i in ctx.bar(kf, desc="load depth", unit="kf")]
    )


def run(ctx: Run) -> dict[str, Any]:
    cfg = ctx.config
    kp = Keypoints.load(ctx.ws)
    kf = Observations.load(ctx.ws).keyframe_index
    cand = np.flatnonzero(kp.is_key)
    if len(cand) == 0:
        raise ValueError(
            "no key points: lower key_score_threshold (no pixel scored above "
            f"{cfg.spawn_threshold})"
        )
    depths = _keyframe_depths(ctx, kf)
    if cfg.landmark_score == "spawn":
        sig = kp.score[cand]
    else:
        from ..gaussians.model import learned_scores
        from ..gaussians.ply import read_gaussians_ply

        model = read_gaussians_ply(ctx.ws.path("gaussians.ply"))
        sig = learned_scores(model, kp.xyz[cand])
    sal = saliency(
        kp.xyz[cand],
        np.clip(sig, 0.0, 1.0),
        ctx.train.T_wc[kf],
        ctx.train.camera,
        depths,
        cfg.saliency,
    )
    # Several keyframes spawn the same surface point; keep the most salient per
    # voxel so that a small scene cannot fill its quota with near-duplicates (whose
    # like descriptors split a point's nearest-neighbour matches between them and
    # leave each a small margin, the order PROSAC samples in).
    keep = one_per_voxel(kp.xyz[cand], sal.total, cfg.landmark_voxel)
    cand = cand[keep]
    sal = Saliency(*(getattr(sal, f.name)[keep] for f in dataclasses.fields(sal)))
    if cfg.landmark_selection == "saliency":
        sel = select_landmarks(kp.xyz[cand], sal.total, cfg.selection)
        picked, radii = sel.indices, sel.radii
    else:
        n = min(cfg.selection.n_landmarks, len(cand))
        rng = np.random.default_rng(cfg.seed)
        picked, radii = np.sort(rng.choice(len(cand), n, replace=False)), np.zeros(1)
    ids = cand[picked]
    files = [
        Landmarks(
            point_index=ids.astype(np.int64),
            xyz=kp.xyz[ids],
            descriptors=fused_descriptors(
                Samples.load(ctx.ws), kp.xyz[ids], cfg.landmark_descriptor_k
            ).astype(np.float16),
            saliency=sal.total[picked].astype(np.float32),
            score=kp.score[ids],
            n_views=sal.n_views[picked],
        ).save(ctx.ws)
    ]
    ctx.log(
        f"selected {len(ids)} landmarks ({cfg.landmark_selection}) from "
        f"{len(cand)} candidates in {len(radii)} passes (first radius "
        f"{radii[0]:.3f} m)"
    )
    return {
        "files": files,
        "landmarks": len(ids),
        "candidates": len(cand),
        "passes": len(radii),
        "mean_saliency": float(sal.total[picked].mean()),
    }
