"""Stage ``field``: the hash-grid descriptor field distilled on the surface samples."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch

from ..artifacts import Keypoints, Samples, Surface
from ..features.extractor import TorchExtractor
from ..field import DescriptorField, constant_descriptor, distill, self_identification
from ..keyframes import spawn_points
from ..workspace import atomic_path
from .context import Run
from .fused import fused_descriptors, one_per_voxel

UPSTREAM = "observe"
"""The stage whose config this one's includes (it runs on that stage's output)."""
READS = (
    "field",
    "distill",
    "landmark_voxel",
    "landmark_descriptor_k",
    "field_probe_frames",
    "identification_separation",
)
"""The TrainConfig fields this stage adds to its upstream's config: a change to any
of them redoes it and the stages after it."""


def _field_targets(ctx: Run) -> dict[str, np.ndarray]:
    """Fused descriptors of every key point (supervision) and of the landmark
    candidates, one key point per ``landmark_voxel`` (the self-identification
    set)."""
    cfg = ctx.config
    s = Samples.load(ctx.ws)
    kp = Keypoints.load(ctx.ws)
    key = np.flatnonzero(kp.is_key)
    xyz = kp.xyz[key]
    desc = fused_descriptors(s, xyz, cfg.landmark_descriptor_k)
    cand = one_per_voxel(xyz, kp.score[key], cfg.landmark_voxel)
    return {"xyz": xyz, "desc": desc, "cand_xyz": xyz[cand], "cand_desc": desc[cand]}


def _heldout_identification(
    ctx: Run, cand_xyz: np.ndarray, by: dict[str, np.ndarray], radius: float = 0.5
) -> dict[str, float]:
    """Top-1 identification of held-out frames' key points: each key pixel of a
    training frame between keyframes (not fused) is back-projected, its nearest
    candidate within ``landmark_voxel`` is the answer, and the guess is the
    candidate within ``radius`` whose descriptor (per entry of ``by``) is most
    similar to the pixel's ALIKED descriptor."""
    from scipy.spatial import cKDTree

    cfg, seq = ctx.config, ctx.train
    kf = ctx.keyframes()
    mid = np.setdiff1d(np.flatnonzero(seq.valid), kf)
    if cfg.field_probe_frames == 0 or not len(mid):
        return {}
    frames = mid[np.linspace(0, len(mid) - 1, cfg.field_probe_frames).astype(int)]
    extractor = TorchExtractor.pretrained(cfg.extractor)
    tree = cKDTree(cand_xyz)
    rng = np.random.default_rng(cfg.seed)
    hits = dict.fromkeys(by, 0)
    n = 0
    for i in np.unique(frames):
        f = seq[int(i)]
        with torch.inference_mode():
            desc, score = extractor.dense(torch.from_numpy(f.rgb))
        pts = spawn_points(
            f.depth,
            score[0, 0].numpy(),
            f.T_wc,
            seq.camera,
            threshold=cfg.spawn_threshold,
            subsample=1 << 30,
            rng=rng,
        )
        dist, truth = tree.query(pts.xyz)
        ok = np.flatnonzero(pts.is_key & (dist < cfg.landmark_voxel))
        ok = rng.choice(ok, min(len(ok), 500), replace=False)
        uv = pts.uv[ok].astype(np.int64)
        q = desc[0][:, uv[:, 1], uv[:, 0]].T.numpy()
        for j, nb in enumerate(tree.query_ball_point(pts.xyz[ok], radius)):
            nb = np.asarray(nb, np.int64)
            for name, d in by.items():
                hits[name] += int(nb[np.argmax(d[nb] @ q[j])] == truth[ok[j]])
        n += len(ok)
    return {name: h / max(n, 1) for name, h in hits.items()} | {"queries": n}


def run(ctx: Run) -> dict[str, Any]:
    cfg = ctx.config
    s = Samples.load(ctx.ws)
    surf = Surface.load(ctx.ws)
    t = _field_targets(ctx)
    lo, hi = surf.box()
    fcfg = cfg.field.for_surface(ctx.ws.stage_record("observe")["surface_area_m2"])
    net = DescriptorField(lo, hi, s.descriptors.shape[1], fcfg, seed=cfg.seed)
    res = distill(
        net,
        s.points,
        s.descriptors.astype(np.float32),
        cfg.distill,
        ctx.progress,
        keypoints=(t["xyz"], t["desc"]),
    )
    cx, cd = t["cand_xyz"], t["cand_desc"]
    by = {"field": net.predict(cx), "fused": cd, "constant": constant_descriptor(cd)}
    selfid = {
        k: self_identification(v, cd, cx, cfg.identification_separation, seed=cfg.seed)
        for k, v in by.items()
        if k != "fused"
    }
    heldout = _heldout_identification(ctx, cx, by)
    ctx.log(
        f"field: {res.steps} steps in {res.seconds:.0f} s "
        f"({'converged' if res.converged else 'max_steps reached'}), window loss "
        + " ".join(f"{w:.4f}" for w in res.window_loss)
    )
    ctx.log(
        f"field: held-out cosine {res.holdout_cosine:.4f} "
        f"(p10 {res.holdout_cosine_p10:.4f}; constant descriptor "
        f"{res.holdout_cosine_floor:.4f})"
    )
    ctx.log(
        f"field: self-identification of {len(cx)} candidates "
        f"{100 * selfid['field']:.1f} % (constant descriptor "
        f"{100 * selfid['constant']:.1f} %)"
    )
    if heldout:
        ctx.log(
            f"field: held-out key point -> candidate top-1 over "
            f"{heldout['queries']} key points: field {100 * heldout['field']:.1f} %, "
            f"fused {100 * heldout['fused']:.1f} % (constant descriptor "
            f"{100 * heldout['constant']:.1f} %)"
        )
    with atomic_path(ctx.ws.path("field.pt")) as tmp:
        torch.save(
            {
                "state_dict": net.state_dict(),
                "box_min": [float(v) for v in lo],
                "box_max": [float(v) for v in hi],
                "descriptor_dim": net.descriptor_dim,
                "config": dataclasses.asdict(fcfg),
            },
            tmp,
        )
    return {
        "files": ["field.pt"],
        "steps": res.steps,
        "converged": res.converged,
        "distill_seconds": res.seconds,
        "holdout_cosine": res.holdout_cosine,
        "holdout_cosine_p10": res.holdout_cosine_p10,
        "holdout_cosine_floor": res.holdout_cosine_floor,
        "key_points": res.n_keypoints,
        "candidates": len(cx),
        "self_identification": selfid["field"],
        "self_identification_floor": selfid["constant"],
        "heldout_identification": heldout.get("field"),
        "heldout_identification_fused": heldout.get("fused"),
        "heldout_identification_floor": heldout.get("constant"),
        "log2_table_size": fcfg.log2_table_size,
        "grid_params": net.num_grid_params,
        "window_loss": list(res.window_loss),
    }
