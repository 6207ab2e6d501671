"""The mapping pipeline: dataset -> workspace, in resumable stages.

:class:`TrainConfig` and its presets decide what is written; :func:`train` runs the
stages of :mod:`splatloc_train.stages` in order, skipping those whose record in the
workspace matches their config (:func:`stage_configs`) and redoing the rest.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from splatloc_rt.memory import peak_resident_bytes

from .data import Dataset
from .features.networks import network
from .field import (
    DistillConfig,
    FieldConfig,
)
from .fusion import FusionConfig
from .gaussians.features import AlphaFeatureConfig
from .landmarks import (
    SaliencyConfig,
    SelectionConfig,
)
from .novel_views import NovelViewConfig
from .stages import STAGES
from .stages.context import Run
from .workspace import Workspace


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides what the trainer writes. The defaults are the
    paper-sized base that :data:`PRESETS` modify; ``splatloc-train`` and
    :func:`train` without a config run ``PRESETS[DEFAULT_PRESET]``."""

    extractor: str = "aliked-n16"
    """Feature network (``features.networks.NETWORKS``): aliked-n16 (128-d),
    aliked-t16 (64-d) or xfeat (64-d, about 5x faster on a CPU)."""
    keyframe_step: int = 5
    """Every k-th valid training frame is a keyframe (SplatLoc: 5)."""
    key_score_threshold: float | None = None
    """Extractor score above which a pixel spawns a key point (a landmark
    candidate); None: the network's own (``Network.key_score_threshold``: 0.2 for
    ALIKED, about 3 % of the room's pixels). SplatLoc's 0.005 is for SuperPoint's
    softmax map and does not transfer."""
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
    """Virtual views whose descriptors are merged into the landmarks' (an empty
    ``yaw_deg`` skips the stage)."""
    landmark_selection: str = "saliency"
    """"saliency": SplatLoc's greedy spread by saliency (Algorithm 1); "uniform": a
    seeded random subset of the candidates (the paper's ablation baseline)."""
    seed: int = 0
    """Seed of point subsampling, surface sampling and field initialisation."""

    def __post_init__(self) -> None:
        from .gaussians.train import PRESETS as GAUSSIAN_PRESETS

        network(self.extractor)  # names the choices on a typo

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

    @property
    def spawn_threshold(self) -> float:
        """``key_score_threshold``, or the network's own when it is None (a property,
        not resolved at construction, so ``replace(cfg, extractor=...)`` cannot keep
        another network's value)."""
        if self.key_score_threshold is not None:
            return self.key_score_threshold
        return network(self.extractor).key_score_threshold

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


def stage_configs(c: TrainConfig) -> dict[str, dict[str, Any]]:
    """Each stage's config: its upstream stage's plus the fields it reads, so a
    change propagates to everything after it (``stages.<name>.UPSTREAM/READS``)."""
    # the threshold in force, so a workspace records the number it was made with
    d = {**c.to_dict(), "key_score_threshold": c.spawn_threshold}
    configs: dict[str, dict[str, Any]] = {}
    for name, stage in STAGES.items():
        upstream = configs[stage.UPSTREAM] if stage.UPSTREAM else {}
        configs[name] = {**upstream, **{k: d[k] for k in stage.READS}}
    return configs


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
    run = Run(ws, dataset, cfg, progress, log)
    configs = stage_configs(cfg)
    summary: dict[str, Any] = {"stages": {}}
    with open(ws.path("train.log"), "a") as logfile:

        def tee(msg: str) -> None:
            logfile.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {msg}\n")
            logfile.flush()
            log(msg)

        run.log = tee
        for name, stage in STAGES.items():
            if ws.stage_done(name, configs[name]):
                tee(f"[{name}] up to date, skipped")
                summary["stages"][name] = ws.stage_record(name)
                continue
            tee(f"[{name}] running")
            t0 = time.perf_counter()
            rec = stage.run(run)
            rec["seconds"] = time.perf_counter() - t0
            rec["peak_rss_mb"] = peak_rss_mb()
            files = rec.pop("files")
            ws.mark_done(name, configs[name], files, **rec)
            summary["stages"][name] = ws.stage_record(name)
            tee(f"[{name}] done in {rec['seconds']:.1f} s")
    summary["peak_rss_mb"] = peak_rss_mb()
    ws.save_json("metrics", summary)
    return summary
