"""The mapping pipeline: dataset -> workspace, in resumable stages.

Stages, each recorded in the workspace with the hash of the config that made it (so a
re-run skips finished stages and redoes changed ones and everything after them):

1. ``observe`` — per keyframe, one ALIKED pass gives the dense descriptor and score
   maps; key points are back-projected from them, the maps are fused into the sparse
   TSDF/feature volume, and the sparse keypoints' descriptors are kept for retrieval.
   The fused surface is meshed and sampled.
2. ``field`` — the hash-grid descriptor field is distilled on the surface samples.
3. ``gaussians`` — (optional) the Gaussian map with learned landmark scores.
4. ``gaussian_features`` — (with Gaussians) alpha-blended per-Gaussian latents, the
   LangSplat-style baseline of the descriptor field.
5. ``landmarks`` — saliency of the key points over the keyframes, greedy selection.
6. ``keyframes`` — retrieval codebook, a global descriptor per keyframe, and the
   landmarks each keyframe sees.
7. ``novel_views`` — (opt-in) each keyframe re-rendered from virtual cameras 35
   degrees to either side; descriptors the renders give the landmarks are merged
   into theirs (:mod:`.novel_views`).

The significance term ``Sig`` is the extractor's score at the spawning pixel (what
the official code uses at test time) unless ``landmark_score="learned"``.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from splatloc_rt.cli_support import progress as progress_bar
from splatloc_rt.memory import peak_resident_bytes
from splatloc_rt.retrieval import vlad

from .artifacts import (
    GaussianFeatures,
    Keyframes,
    Keypoints,
    Landmarks,
    LandmarkViews,
    Observations,
    Samples,
    Surface,
)
from .codebook import learn_codebook
from .data import Dataset, Sequence
from .features.extractor import AlikedExtractor
from .features.keypoints import KeypointConfig
from .field import (
    DescriptorField,
    DistillConfig,
    FieldConfig,
    constant_descriptor,
    distill,
    self_identification,
)
from .fusion import FeatureVolume, FusionConfig
from .gaussians.features import AlphaFeatureConfig
from .keyframes import select_keyframes, spawn_points, to_csr, visible_landmarks
from .landmarks import (
    Saliency,
    SaliencyConfig,
    SelectionConfig,
    saliency,
    select_landmarks,
)
from .novel_views import NovelViewConfig, merge_descriptors, novel_view_descriptors
from .workspace import Workspace, atomic_path


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides what the trainer writes. The defaults are the
    paper-sized base that :data:`PRESETS` modify; ``splatloc-train`` and
    :func:`train` without a config run ``PRESETS[DEFAULT_PRESET]``."""

    extractor: str = "aliked-n16"
    """Feature network: aliked-n16 (128-d) or aliked-t16 (64-d)."""
    keyframe_step: int = 5
    """Every k-th valid training frame is a keyframe (SplatLoc: 5)."""
    key_score_threshold: float = 0.2
    """ALIKED score above which a pixel spawns a key point (a landmark candidate).
    SplatLoc's 0.005 is for SuperPoint's softmax map; ALIKED's sigmoid map is on
    another scale: 0.2 keeps 3.1 % of the pixels of the room scene (0.1: 4.6 %,
    0.35: 2.0 %), measured over six of its frames."""
    subsample: int = 64
    """One in this many of the other valid pixels spawns a (non-key) point."""
    retrieval_keypoints: int = 1024
    """Sparse keypoints per keyframe (per full-resolution level) whose descriptors
    form its global descriptor; ``splatloc-export`` gives the query extractor the
    same count unless told otherwise."""
    extractor_scales: tuple[float, ...] = (1.0, 0.5)
    """Pyramid levels of the sparse extractor; ``splatloc-export`` builds the query
    extractor with the levels the workspace recorded, so retrieval descriptors of
    keyframes and queries are made alike. The half-resolution level matches
    close-up queries (README, "Scale")."""
    codebook_size: int = 16
    """Retrieval codebook centroids (the global descriptor has size x D values)."""
    landmark_voxel: float = 0.02
    """Landmark candidates are thinned to the most salient one per voxel of this
    edge (metres), the fusion voxel."""
    landmark_descriptor_k: int = 4
    """Fused surface samples averaged into each landmark's stored descriptor."""
    visibility_tolerance: float = 0.05
    """A keyframe sees a landmark when its depth agrees within this (metres)."""
    surface_samples: int = 300_000
    """Points sampled on the fused surface to distill the field."""
    fusion: FusionConfig = dataclasses.field(default_factory=FusionConfig)
    field: FieldConfig = dataclasses.field(default_factory=FieldConfig)
    distill: DistillConfig = dataclasses.field(default_factory=DistillConfig)
    identification_separation: float = 0.05
    """Self-identification leaves out competing candidates closer than this
    (metres): mm-apart candidates share their fused descriptor."""
    field_probe_frames: int = 6
    """Training frames between keyframes whose key points measure the field's
    held-out identification (0: skip; each costs one ALIKED pass)."""
    saliency: SaliencyConfig = dataclasses.field(default_factory=SaliencyConfig)
    selection: SelectionConfig = dataclasses.field(default_factory=SelectionConfig)
    gaussians: str | None = None
    """Name of a Gaussian-splatting preset (``splatloc_train.gaussians.train.PRESETS``)
    trained after ``observe``; None skips the stage."""
    alpha_features: AlphaFeatureConfig = dataclasses.field(
        default_factory=AlphaFeatureConfig
    )
    """Alpha-blended per-Gaussian features (the LangSplat-style baseline, exported
    with ``--baked-from alpha``), fitted whenever Gaussians are trained."""
    landmark_score: str = "spawn"
    """``Sig`` of the saliency: "spawn" (the extractor score at the spawning pixel,
    what the official code uses at test time) or "learned" (the Gaussians' learned
    landmark score; needs ``gaussians``)."""
    novel_views: NovelViewConfig = dataclasses.field(default_factory=NovelViewConfig)
    """Virtual views whose descriptors are merged into the landmarks' (the default,
    an empty ``yaw_deg``, skips the stage)."""
    landmark_selection: str = "saliency"
    """"saliency": SplatLoc's greedy spread by saliency (Algorithm 1); "uniform": a
    seeded random subset of the candidates (the paper's ablation baseline)."""
    seed: int = 0
    """Seed of point subsampling, surface sampling and field initialisation."""

    def __post_init__(self) -> None:
        from .gaussians.train import PRESETS as GAUSSIAN_PRESETS

        if self.gaussians is not None and self.gaussians not in GAUSSIAN_PRESETS:
            raise ValueError(
                f"gaussians must be one of {sorted(GAUSSIAN_PRESETS)} or None, "
                f"got {self.gaussians!r}"
            )
        if self.landmark_score not in ("spawn", "learned"):
            raise ValueError(
                f"landmark_score must be 'spawn' or 'learned', "
                f"got {self.landmark_score!r}"
            )
        if self.landmark_score == "learned" and self.gaussians is None:
            raise ValueError(
                "landmark_score='learned' needs Gaussians: set gaussians to a preset "
                "(splatloc-train --gaussians fast)"
            )
        if not (
            isinstance(self.field_probe_frames, int) and self.field_probe_frames >= 0
        ):
            raise ValueError("field_probe_frames must be a non-negative integer")
        if self.landmark_selection not in ("saliency", "uniform"):
            raise ValueError(
                f"landmark_selection must be 'saliency' or 'uniform', "
                f"got {self.landmark_selection!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


PRESETS: dict[str, TrainConfig] = {
    # minutes on 2 CPU cores: fewer surface samples; a 3 cm finest cell and a
    # table sized to the surface (README, "Descriptors")
    "fast": TrainConfig(
        surface_samples=150_000,
        field=FieldConfig(log2_table_size=None, finest_cell=0.03),
    ),
    # the paper-sized base (2^19 table, 6 cm finest cell, 300k surface samples)
    # with the fast Gaussian map: learned landmark scores and alpha features
    "full": TrainConfig(gaussians="fast"),
}
"""Named training configs (``splatloc-train --preset``)."""
DEFAULT_PRESET = "fast"
"""The preset ``splatloc-train`` runs unless told otherwise."""


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MB."""
    return peak_resident_bytes() / 2**20


@dataclass
class _Run:
    ws: Workspace
    dataset: Dataset
    config: TrainConfig
    progress: bool
    log: Callable[[str], None]
    times: dict[str, float] = dataclasses.field(default_factory=dict)

    @property
    def train(self) -> Sequence:
        return self.dataset.train

    def keyframes(self) -> np.ndarray:
        return select_keyframes(self.train, self.config.keyframe_step)

    def bar(self, it, **kw):
        return progress_bar(it, disable=not self.progress, **kw)


def stage_configs(c: TrainConfig) -> dict[str, dict[str, Any]]:
    """Each stage's config includes everything upstream, so a change propagates."""
    d = c.to_dict()
    observe = {
        k: d[k]
        for k in (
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
    }
    gauss = {**observe, "gaussians": c.gaussians}
    configs = {
        "observe": observe,
        "field": {
            **observe,
            "field": d["field"],
            "distill": d["distill"],
            "landmark_voxel": c.landmark_voxel,
            "landmark_descriptor_k": c.landmark_descriptor_k,
            "field_probe_frames": c.field_probe_frames,
            "identification_separation": c.identification_separation,
        },
        "gaussians": gauss,
        "gaussian_features": {**gauss, "alpha_features": d["alpha_features"]},
        "landmarks": {
            **gauss,
            "landmark_score": c.landmark_score,
            "saliency": d["saliency"],
            "selection": d["selection"],
            "landmark_voxel": c.landmark_voxel,
            "landmark_descriptor_k": c.landmark_descriptor_k,
            "landmark_selection": c.landmark_selection,
        },
        "keyframes": {
            **gauss,
            "landmark_score": c.landmark_score,
            "saliency": d["saliency"],
            "selection": d["selection"],
            "landmark_voxel": c.landmark_voxel,
            "landmark_selection": c.landmark_selection,
            "codebook_size": c.codebook_size,
            "visibility_tolerance": c.visibility_tolerance,
        },
    }
    configs["novel_views"] = {**configs["keyframes"], "novel_views": d["novel_views"]}
    return configs


def _observe(run: _Run) -> dict[str, Any]:
    cfg, seq = run.config, run.train
    rng = np.random.default_rng(cfg.seed)
    extractor = AlikedExtractor.pretrained(
        cfg.extractor,
        KeypointConfig(max_keypoints=cfg.retrieval_keypoints),
        cfg.extractor_scales,
    )
    volume = FeatureVolume(extractor.dim, cfg.fusion)
    kf = run.keyframes()
    pts, local, local_off = [], [], [0]
    with torch.inference_mode():
        for i in run.bar(kf, desc="observe keyframes", unit="kf"):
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
                threshold=cfg.key_score_threshold,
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
    run.log(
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
        ).save(run.ws),
        Surface(
            vertices=surface.vertices.astype(np.float32),
            faces=surface.faces.astype(np.int32),
            normals=surface.normals,
            descriptors=surface.descriptors.astype(np.float16),
            colors=surface.colors,
            valid=surface.valid,
        ).save(run.ws),
        Samples(
            points=samples.points.astype(np.float32),
            descriptors=samples.descriptors.astype(np.float16),
        ).save(run.ws),
        Observations(
            keyframe_index=kf.astype(np.int64),
            local_descriptors=np.concatenate(local),
            local_offsets=np.asarray(local_off, np.int64),
        ).save(run.ws),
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


def _field_targets(run: _Run) -> dict[str, np.ndarray]:
    """Fused descriptors of every key point (supervision) and of the landmark
    candidates, one key point per ``landmark_voxel`` (the self-identification
    set)."""
    cfg = run.config
    s = Samples.load(run.ws)
    kp = Keypoints.load(run.ws)
    key = np.flatnonzero(kp.is_key)
    xyz = kp.xyz[key]
    desc = fused_descriptors(s, xyz, cfg.landmark_descriptor_k)
    cand = one_per_voxel(xyz, kp.score[key], cfg.landmark_voxel)
    return {"xyz": xyz, "desc": desc, "cand_xyz": xyz[cand], "cand_desc": desc[cand]}


def _heldout_identification(
    run: _Run, cand_xyz: np.ndarray, by: dict[str, np.ndarray], radius: float = 0.5
) -> dict[str, float]:
    """Top-1 identification of held-out frames' key points: each key pixel of a
    training frame between keyframes (not fused) is back-projected, its nearest
    candidate within ``landmark_voxel`` is the answer, and the guess is the
    candidate within ``radius`` whose descriptor (per entry of ``by``) is most
    similar to the pixel's ALIKED descriptor."""
    from scipy.spatial import cKDTree

    cfg, seq = run.config, run.train
    kf = run.keyframes()
    mid = np.setdiff1d(np.flatnonzero(seq.valid), kf)
    if cfg.field_probe_frames == 0 or not len(mid):
        return {}
    frames = mid[np.linspace(0, len(mid) - 1, cfg.field_probe_frames).astype(int)]
    extractor = AlikedExtractor.pretrained(cfg.extractor)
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
            threshold=cfg.key_score_threshold,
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


def _field(run: _Run) -> dict[str, Any]:
    cfg = run.config
    s = Samples.load(run.ws)
    surf = Surface.load(run.ws)
    t = _field_targets(run)
    lo, hi = surf.box()
    fcfg = cfg.field.for_surface(run.ws.stage_record("observe")["surface_area_m2"])
    net = DescriptorField(lo, hi, s.descriptors.shape[1], fcfg, seed=cfg.seed)
    res = distill(
        net,
        s.points,
        s.descriptors.astype(np.float32),
        cfg.distill,
        run.progress,
        keypoints=(t["xyz"], t["desc"]),
    )
    cx, cd = t["cand_xyz"], t["cand_desc"]
    by = {"field": net.predict(cx), "fused": cd, "constant": constant_descriptor(cd)}
    selfid = {
        k: self_identification(v, cd, cx, cfg.identification_separation, seed=cfg.seed)
        for k, v in by.items()
        if k != "fused"
    }
    heldout = _heldout_identification(run, cx, by)
    run.log(
        f"field: {res.steps} steps in {res.seconds:.0f} s "
        f"({'converged' if res.converged else 'max_steps reached'}), window loss "
        + " ".join(f"{w:.4f}" for w in res.window_loss)
    )
    run.log(
        f"field: held-out cosine {res.holdout_cosine:.4f} "
        f"(p10 {res.holdout_cosine_p10:.4f}; constant descriptor "
        f"{res.holdout_cosine_floor:.4f})"
    )
    run.log(
        f"field: self-identification of {len(cx)} candidates "
        f"{100 * selfid['field']:.1f} % (constant descriptor "
        f"{100 * selfid['constant']:.1f} %)"
    )
    if heldout:
        run.log(
            f"field: held-out key point -> candidate top-1 over "
            f"{heldout['queries']} key points: field {100 * heldout['field']:.1f} %, "
            f"fused {100 * heldout['fused']:.1f} % (constant descriptor "
            f"{100 * heldout['constant']:.1f} %)"
        )
    with atomic_path(run.ws.path("field.pt")) as tmp:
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


def _dense_keyframes(run: _Run, what: str):
    """Each keyframe with its dense ALIKED descriptor and score maps, recomputed
    (the observe stage does not keep 60 full-size maps)."""
    kf = Observations.load(run.ws).keyframe_index
    extractor = AlikedExtractor.pretrained(run.config.extractor)
    for i in run.bar(kf, desc=what, unit="kf"):
        f = run.train[int(i)]
        with torch.inference_mode():
            desc, score = extractor.dense(torch.from_numpy(f.rgb))
        yield f, desc, score


def _gaussians(run: _Run) -> dict[str, Any]:
    """Train the Gaussians on the keyframes, save them, and render held-out test
    views."""
    from .gaussians.figures import save_render_comparison
    from .gaussians.ply import write_gaussians_ply
    from .gaussians.renders import render_views
    from .gaussians.train import PRESETS as GAUSSIAN_PRESETS
    from .gaussians.train import train_gaussians

    cfg = run.config
    if cfg.gaussians is None:
        return {"files": [], "skipped": True}
    frames = [
        (f.rgb, f.depth, f.T_wc, score[0, 0].numpy())
        for f, _, score in _dense_keyframes(run, "score maps")
    ]
    res = train_gaussians(
        frames,
        run.train.camera,
        GAUSSIAN_PRESETS[cfg.gaussians],
        progress=run.progress,
        log=run.log,
    )
    del frames
    write_gaussians_ply(res.model, run.ws.path("gaussians.ply"))
    rec: dict[str, Any] = {
        "files": ["gaussians.ply"],
        "gaussians": int(res.model.means.shape[0]),
        "train_seconds": res.seconds,
        "phase_seconds": res.phase_seconds,
        "iterations": res.iterations,
    }
    if "test" in run.dataset.splits:
        ev, views = _test_view_metrics(res.model, run.dataset.test)
        rec.update(
            test_psnr=ev["psnr"],
            test_ssim=ev["ssim"],
            test_psnr_observed=ev["psnr_observed"],
            test_observed_fraction=ev["observed_fraction"],
        )
        shown = views[:: max(1, len(views) // 2)][:2]
        renders = render_views(res.model, views[0].camera, [v.T_wc for v in shown])
        save_render_comparison(
            run.ws.path("renders.png"), renders, [v.rgb for v in shown]
        )
        rec["files"].append("renders.png")
        run.log(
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
    from .gaussians.renders import evaluate_renders

    pick = np.linspace(0, len(test) - 1, min(frames, len(test))).astype(int)
    views = [test[int(i)] for i in pick if test.valid[int(i)]]
    ev = evaluate_renders(model, test.camera, [(v.rgb, v.T_wc) for v in views])
    return ev, views


def _gaussian_features(run: _Run) -> dict[str, Any]:
    """Fit the alpha-blended latent of every Gaussian to the keyframes' dense
    descriptor maps (block means at the fitting resolution, renormalised)."""
    from .gaussians.features import fit_alpha_features
    from .gaussians.imaging import downscaled_camera, pixel_blocks
    from .gaussians.ply import read_gaussians_ply

    cfg = run.config
    if cfg.gaussians is None:
        return {"files": [], "skipped": True}
    s = cfg.alpha_features.downscale
    views = []
    for f, desc, _ in _dense_keyframes(run, "descriptor maps"):
        d = pixel_blocks(desc[0].permute(1, 2, 0).numpy(), s).mean(2)
        d /= np.maximum(np.linalg.norm(d, axis=2, keepdims=True), 1e-12)
        views.append((d, f.T_wc))
    model = read_gaussians_ply(run.ws.path("gaussians.ply"))
    res = fit_alpha_features(
        model,
        downscaled_camera(run.train.camera, s),
        views,
        cfg.alpha_features,
        progress=run.progress,
        log=run.log,
    )
    files = [
        GaussianFeatures(
            latent=res.latent.astype(np.float16), mean=res.mean, basis=res.basis
        ).save(run.ws)
    ]
    return {
        "files": files,
        "explained_variance": res.explained_variance,
        "render_cosine": res.render_cosine,
        "l1_per_pass": list(res.history),
    }


def _keyframe_depths(run: _Run, kf: np.ndarray) -> np.ndarray:
    return np.stack(
        [run.train[int(i)].depth for i in run.bar(kf, desc="load depth", unit="kf")]
    )


def fused_descriptors(samples: Samples, points: np.ndarray, k: int = 4) -> np.ndarray:
    """Fused-volume descriptors at ``points``: the normalised mean of the ``k``
    nearest surface samples (about 1 cm apart on the room scene).

    These, not the distilled field, are what baked maps store by default: on the
    room they localize 9-10 points more test frames (README, "Decisions").
    """
    from scipy.spatial import cKDTree

    _, nn = cKDTree(samples.points).query(np.asarray(points, np.float64), k=k)
    d = samples.descriptors[nn.reshape(len(points), -1)].astype(np.float32)
    d = d.mean(axis=1)
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


def one_per_voxel(points: np.ndarray, priority: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of the highest-priority point in each occupied voxel (sorted)."""
    key = np.floor(np.asarray(points, np.float64) / voxel).astype(np.int64)
    order = np.lexsort((-np.asarray(priority), key[:, 2], key[:, 1], key[:, 0]))
    k = key[order]
    first = np.ones(len(k), bool)
    first[1:] = np.any(k[1:] != k[:-1], axis=1)
    return np.sort(order[first])


def _landmarks(run: _Run) -> dict[str, Any]:
    cfg = run.config
    kp = Keypoints.load(run.ws)
    kf = Observations.load(run.ws).keyframe_index
    cand = np.flatnonzero(kp.is_key)
    if len(cand) == 0:
        raise ValueError(
            "no key points: lower key_score_threshold (no pixel scored above "
            f"{cfg.key_score_threshold})"
        )
    depths = _keyframe_depths(run, kf)
    if cfg.landmark_score == "spawn":
        sig = kp.score[cand]
    else:
        from .gaussians.model import learned_scores
        from .gaussians.ply import read_gaussians_ply

        model = read_gaussians_ply(run.ws.path("gaussians.ply"))
        sig = learned_scores(model, kp.xyz[cand])
    sal = saliency(
        kp.xyz[cand],
        np.clip(sig, 0.0, 1.0),
        run.train.T_wc[kf],
        run.train.camera,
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
                Samples.load(run.ws), kp.xyz[ids], cfg.landmark_descriptor_k
            ).astype(np.float16),
            saliency=sal.total[picked].astype(np.float32),
            score=kp.score[ids],
            n_views=sal.n_views[picked],
        ).save(run.ws)
    ]
    run.log(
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


def _keyframes(run: _Run) -> dict[str, Any]:
    cfg = run.config
    obs = Observations.load(run.ws)
    lm = Landmarks.load(run.ws)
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
            run.train.T_wc[i],
            run.train.camera,
            run.train[int(i)].depth,
            cfg.visibility_tolerance,
        )
        for i in run.bar(kf, desc="keyframe visibility", unit="kf")
    ]
    offsets, indices = to_csr(seen)
    cam = run.train.camera
    files = [
        Keyframes(
            names=np.array([run.train.names[i] for i in kf]),
            T_wc=run.train.T_wc[kf],
            intrinsics=np.array([cam.fx, cam.fy, cam.cx, cam.cy]),
            size=np.array([cam.width, cam.height]),
            global_descriptors=glob.astype(np.float16),
            codebook=codebook,
            visible_offsets=offsets,
            visible_indices=indices,
        ).save(run.ws)
    ]
    counts = np.diff(offsets.astype(np.int64))
    return {
        "files": files,
        "keyframes": len(kf),
        "global_dim": int(glob.shape[1]),
        "visible_per_keyframe_median": float(np.median(counts)),
    }


def _novel_views(run: _Run) -> dict[str, Any]:
    """Descriptors of the landmarks in virtual views of every keyframe, merged into
    the fused ones (``landmark_views.npz``; the exporter prefers them)."""
    from .features.aliked import Aliked

    cfg = run.config.novel_views
    if not cfg.yaw_deg:
        return {"files": [], "skipped": True}
    lm = Landmarks.load(run.ws)
    kf = Keyframes.load(run.ws)
    index = Observations.load(run.ws).keyframe_index
    off = kf.visible_offsets.astype(np.int64)
    seen = kf.visible_indices.astype(np.int64)

    def frames():
        for j, i in enumerate(run.bar(index, desc="novel views", unit="kf")):
            f = run.train[int(i)]
            yield f.rgb, f.depth, f.T_wc, seen[off[j] : off[j + 1]]

    views, counts = novel_view_descriptors(
        frames(),
        run.train.camera,
        lm.xyz.astype(np.float64),
        Aliked.pretrained(run.config.extractor),
        cfg,
    )
    merged = merge_descriptors(lm.descriptors, views, counts, cfg.weight)
    files = [
        LandmarkViews(descriptors=merged.astype(np.float16), counts=counts).save(run.ws)
    ]
    covered = float((counts.sum(0) > 0).mean())
    run.log(
        f"novel views: {len(cfg.yaw_deg)} per keyframe; {100 * covered:.0f} % of "
        f"the landmarks seen in at least one"
    )
    return {
        "files": files,
        "views_per_keyframe": len(cfg.yaw_deg),
        "landmarks_covered": covered,
        "renders_per_landmark_median": float(np.median(counts.sum(0))),
    }


STAGES: dict[str, Callable[[_Run], dict[str, Any]]] = {
    "observe": _observe,
    "field": _field,
    "gaussians": _gaussians,
    "gaussian_features": _gaussian_features,
    "landmarks": _landmarks,
    "keyframes": _keyframes,
    "novel_views": _novel_views,
}


def train(
    dataset: Dataset,
    workspace: Path | str,
    config: TrainConfig | None = None,
    *,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run (or resume) every stage into ``workspace``; returns the summary."""
    cfg = config or PRESETS[DEFAULT_PRESET]
    ws = Workspace.create(
        workspace,
        {"dataset": str(dataset.root), "format": dataset.format},
    )
    run = _Run(ws, dataset, cfg, progress, log)
    configs = stage_configs(cfg)
    summary: dict[str, Any] = {"stages": {}}
    with open(ws.path("train.log"), "a") as logfile:

        def tee(msg: str) -> None:
            logfile.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {msg}\n")
            logfile.flush()
            log(msg)

        run.log = tee
        for name, fn in STAGES.items():
            if ws.stage_done(name, configs[name]):
                tee(f"[{name}] up to date, skipped")
                summary["stages"][name] = ws.stage_record(name)
                continue
            tee(f"[{name}] running")
            t0 = time.perf_counter()
            rec = fn(run)
            rec["seconds"] = time.perf_counter() - t0
            rec["peak_rss_mb"] = peak_rss_mb()
            files = rec.pop("files")
            ws.mark_done(name, configs[name], files, **rec)
            summary["stages"][name] = ws.stage_record(name)
            tee(f"[{name}] done in {rec['seconds']:.1f} s")
    summary["peak_rss_mb"] = peak_rss_mb()
    ws.save_json("metrics", summary)
    return summary
