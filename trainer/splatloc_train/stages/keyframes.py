"""Stage ``keyframes``: retrieval codebook, a global descriptor per keyframe, and the
landmarks each keyframe sees."""

from __future__ import annotations

from typing import Any

import numpy as np

from splatloc_rt.retrieval import vlad

from ..artifacts import Keyframes, Landmarks, Observations
from ..codebook import learn_codebook
from ..keyframes import to_csr, visible_landmarks
from .context import Run
from .landmarks import POSITIONS

UPSTREAM = "gaussians"
"""The stage whose config this one's includes (it runs on that stage's output)."""
READS = (*POSITIONS, "codebook_size", "visibility_tolerance")
"""The TrainConfig fields this stage adds to its upstream's config: a change to any
of them redoes it and the stages after it."""


def run(ctx: Run) -> dict[str, Any]:
    cfg = ctx.config
    obs = Observations.load(ctx.ws)
    lm = Landmarks.load(ctx.ws)
    kf = obs.keyframe_index
    local = obs.local_descriptors.astype(np.float32)
    off = obs.local_offsets
    codebook = learn_codebook(local, min(cfg.codebook_size, len(local)), seed=cfg.seed)
    glob = np.stack(
        [vlad(local[off[k] : off[k + 1]], codebook) for k in range(len(kf))]
    )
    seen = [
        visible_landmarks(
            lm.xyz,
            ctx.train.T_wc[i],
            ctx.train.camera,
            ctx.train[int(i)].depth,
            cfg.visibility_tolerance,
        )
        for i in ctx.bar(kf, desc="keyframe visibility", unit="kf")
    ]
    offsets, indices = to_csr(seen)
    cam = ctx.train.camera
    files = [
        Keyframes(
            names=np.array([ctx.train.names[i] for i in kf]),
            T_wc=ctx.train.T_wc[kf],
            intrinsics=np.array([cam.fx, cam.fy, cam.cx, cam.cy]),
            size=np.array([cam.width, cam.height]),
            global_descriptors=glob.astype(np.float16),
            codebook=codebook,
            visible_offsets=offsets,
            visible_indices=indices,
        ).save(ctx.ws)
    ]
    counts = np.diff(offsets.astype(np.int64))
    return {
        "files": files,
        "keyframes": len(kf),
        "global_dim": int(glob.shape[1]),
        "visible_per_keyframe_median": float(np.median(counts)),
    }
