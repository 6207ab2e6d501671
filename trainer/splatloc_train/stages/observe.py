"""Stage ``observe``: per keyframe, one ALIKED pass gives the dense descriptor and
score maps; key points are back-projected from them, the maps are fused into the
sparse TSDF/feature volume, and the sparse keypoints' descriptors are kept for
retrieval. The fused surface is meshed and sampled."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..artifacts import Keypoints, Observations, Samples, Surface
from ..features.extractor import TorchExtractor
from ..features.keypoints import KeypointConfig
from ..fusion import FeatureVolume
from ..keyframes import spawn_points
from .context import Run

UPSTREAM = None
"""The stage whose config this one's includes (it runs on that stage's output)."""
READS = (
    "extractor",
    "keyframe_step",
    "key_score_threshold",
    "subsample",
    "retrieval_keypoints",
    "extractor_scales",
    "surface_samples",
    "fusion",
    "seed",
)
"""The TrainConfig fields this stage adds to its upstream's config: a change to any
of them redoes it and the stages after it."""


def run(ctx: Run) -> dict[str, Any]:
    cfg, seq = ctx.config, ctx.train
    rng = np.random.default_rng(cfg.seed)
    extractor = TorchExtractor.pretrained(
        cfg.extractor,
        KeypointConfig(max_keypoints=cfg.retrieval_keypoints),
        cfg.extractor_scales,
    )
    volume = FeatureVolume(extractor.dim, cfg.fusion)
    kf = ctx.keyframes()
    pts, local, local_off = [], [], [0]
    with torch.inference_mode():
        for i in ctx.bar(kf, desc="observe keyframes", unit="kf"):
            f = seq[int(i)]
            # the query's retrieval descriptor is made from the same extractor's
            # keypoints (all pyramid levels), so the keyframes' must be too
            desc, score, (_, _, d_kp) = extractor.dense_and_sparse(
                torch.from_numpy(f.rgb)
            )
            local.append(d_kp.numpy().astype(np.float16))
            local_off.append(local_off[-1] + len(d_kp))
            s = score[0, 0].numpy()
            kp = spawn_points(
                f.depth,
                s,
                f.T_wc,
                seq.camera,
                threshold=cfg.spawn_threshold,
                subsample=cfg.subsample,
                rng=rng,
            )
            pts.append((kp, np.full(len(kp.xyz), len(pts), np.int32)))
            volume.integrate(
                f.depth,
                f.T_wc,
                seq.camera,
                desc[0].permute(1, 2, 0).numpy(),
                f.rgb,
            )
    ctx.log(
        f"fused {len(kf)} keyframes into {volume.num_blocks} blocks "
        f"({volume.memory_bytes / 2**20:.0f} MB)"
    )
    surface = volume.extract_surface()
    samples = volume.sample_surface(cfg.surface_samples, rng, surface)
    files = [
        Keypoints(
            xyz=np.concatenate([p.xyz for p, _ in pts]),
            score=np.concatenate([p.score for p, _ in pts]),
            is_key=np.concatenate([p.is_key for p, _ in pts]),
            uv=np.concatenate([p.uv for p, _ in pts]),
            keyframe=np.concatenate([k for _, k in pts]),
        ).save(ctx.ws),
        Surface(
            vertices=surface.vertices.astype(np.float32),
            faces=surface.faces.astype(np.int32),
            normals=surface.normals,
            descriptors=surface.descriptors.astype(np.float16),
            colors=surface.colors,
            valid=surface.valid,
        ).save(ctx.ws),
        Samples(
            points=samples.points.astype(np.float32),
            descriptors=samples.descriptors.astype(np.float16),
        ).save(ctx.ws),
        Observations(
            keyframe_index=kf.astype(np.int64),
            local_descriptors=np.concatenate(local),
            local_offsets=np.asarray(local_off, np.int64),
        ).save(ctx.ws),
    ]
    n_key = int(sum(p.is_key.sum() for p, _ in pts))
    return {
        "files": files,
        "keyframes": len(kf),
        "points": int(sum(len(p.xyz) for p, _ in pts)),
        "key_points": n_key,
        "surface_vertices": len(surface.vertices),
        "surface_area_m2": surface.area,
        "surface_samples": len(samples.points),
        "volume_mb": volume.memory_bytes / 2**20,
    }
