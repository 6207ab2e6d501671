"""The demo's rows: each a workspace config and an export config, and the training
config each workspace gets. Rows with equal configs share workspaces and maps
(``Variant.ws_key``, ``Variant.map_key``; tests/test_demo_variants.py checks)."""

from __future__ import annotations

import dataclasses

from splatloc_rt.localizer import LocalizerOptions


@dataclasses.dataclass(frozen=True)
class Variant:
    """One row of the comparison: a workspace config and an export config."""

    name: str
    """Row label."""
    description: str
    """What the row shows."""
    landmarks: int | None = None
    """Landmarks to select (None: the preset's); a huge number = all candidates."""
    selection: str = "saliency"
    """"saliency" (Algorithm 1) or "uniform" random subsampling."""
    descriptors: str = "baked"
    """Export mode: baked / decoder."""
    precision: str = "int8"
    """Baked descriptor storage."""
    baked_from: str = "fused"
    """Baked from the fused volume, the distilled field or the Gaussians' alpha-
    blended latents."""
    runtime_descriptors: str = "auto"
    """What the runtime decodes with (auto / baked / decoder)."""
    extractor: str = "aliked-n16"
    """Feature network of the whole workspace (a t16 map is trained from scratch)."""
    gaussians: str | None = None
    """Gaussian preset trained into the workspace (``--gaussians`` rows only)."""
    landmark_score: str = "spawn"
    """``Sig`` of the saliency: the spawn pixel's score or the learned one."""
    novel_views: bool = True
    """Descriptors of virtual views: orbits merged into the landmarks', close-ups
    beside them (stage novel_views, the default)."""
    close_ups: bool = True
    """Export the close-up descriptors (map section view_descriptors)."""
    extractor_width: int | None = None
    """Widest query extractor input, the keyframes' aspect kept (``splatloc-export
    --extractor-size``; None or narrower keyframes: their size). An absolute cap, not
    a scale: the tiny scene's 320x240 is already cheap, and XFeat at 256x192 found
    25 % of its poses (quick demo) against 100 % at 320x240."""
    options: tuple[str, ...] = ()
    """``NAME=VALUE`` LocalizerOptions of the row's evaluation (the runtime only:
    the workspace and the map do not depend on them)."""

    @property
    def ws_key(self) -> str:
        key = f"{self.selection}_{self.landmarks or 'default'}"
        if not self.novel_views:
            key += "_no-novel-views"
        if self.extractor != "aliked-n16":
            key += f"_{self.extractor}"
        if self.gaussians is not None:
            key += f"_gs-{self.gaussians}_{self.landmark_score}"
        return key

    @property
    def map_key(self) -> str:
        """Name of the row's map file: its workspace and every export choice."""
        key = f"{self.ws_key}_{self.descriptors}_{self.precision}_{self.baked_from}"
        key = key if self.close_ups else key + "_no-close-ups"
        return key if self.extractor_width is None else f"{key}_w{self.extractor_width}"


ALL = 10**9

VARIANTS_FULL = (
    Variant(
        "SplatLoc-rt (ours)", "saliency landmarks, fused descriptors, int8 + scale"
    ),
    Variant(
        "ours, no close-ups",
        "as ours, the map without its close-up descriptors (the keyframes "
        "re-rendered closer; splatloc-export --no-close-ups)",
        close_ups=False,
    ),
    Variant(
        "ours, no novel views",
        "as ours, without the descriptors of the keyframes re-rendered 35° to "
        "either side and closer (splatloc-train --no-novel-views)",
        novel_views=False,
    ),
    Variant("ours, fp16", "as ours, descriptors fp16", precision="fp16"),
    Variant(
        "ours, field baked",
        "descriptors baked from the distilled field",
        baked_from="field",
    ),
    Variant(
        "ours, decoder",
        "ONNX hash-grid decoder evaluated at run time",
        descriptors="decoder",
        runtime_descriptors="decoder",
    ),
    Variant(
        "ours, t16",
        "as ours with the ALIKED-t16 extractor (64-d), mapped from scratch",
        extractor="aliked-t16",
    ),
    Variant(
        "ours, XFeat edge",
        "the edge configuration: XFeat extractor (Apache-2.0 weights, mapped from "
        "scratch) on the query at most 512 pixels wide (512x384 on the room), "
        "latency budget 100 ms, onnxruntime's arena off (README, 'Decisions')",
        extractor="xfeat",
        extractor_width=512,
        options=("latency_budget_ms=100", "memory_arena=false"),
    ),
    Variant(
        "stored descriptors",
        "every candidate (one per 2 cm voxel), fp32, "
        "no selection (PNeRFLoc/hloc-style)",
        landmarks=ALL,
        precision="fp32",
    ),
    Variant(
        "saliency 1000", "greedy saliency selection, 1000 landmarks", landmarks=1000
    ),
    Variant(
        "uniform 1000",
        "uniform random 1000 landmarks",
        landmarks=1000,
        selection="uniform",
    ),
    Variant("saliency 500", "greedy saliency selection, 500 landmarks", landmarks=500),
    Variant(
        "uniform 500",
        "uniform random 500 landmarks",
        landmarks=500,
        selection="uniform",
    ),
    Variant(
        "uniform 5000",
        "uniform random 5000 landmarks",
        landmarks=5000,
        selection="uniform",
    ),
)
VARIANTS_GAUSSIANS = (
    Variant(
        "alpha-blended, per Gaussian",
        "LangSplat-style: 16-d latents per Gaussian fitted by alpha-blended "
        "rendering of the keyframes' descriptor maps, PCA decoder; each landmark "
        "takes its key Gaussian's own latent (same landmarks as ours)",
        baked_from="alpha",
        gaussians="fast",
    ),
    Variant(
        "alpha-blended, rendered",
        "the same latents, rendered in each landmark's spawning keyframe and "
        "sampled at its pixel",
        baked_from="alpha-rendered",
        gaussians="fast",
    ),
    Variant(
        "learned scores",
        "as ours, Sig = the Gaussians' learned landmark score (Lreg on)",
        gaussians="fast",
        landmark_score="learned",
    ),
    Variant(
        "learned scores, no Lreg",
        "as learned scores, Gaussians trained without the key-Gaussian regularizer",
        gaussians="fast-noreg",
        landmark_score="learned",
    ),
)
"""Rows that need the Gaussian map (``--gaussians``: two trainings of ~20 min)."""
VARIANTS_QUICK = tuple(
    v
    for v in VARIANTS_FULL
    if v.name
    in (
        "SplatLoc-rt (ours)",
        "ours, no close-ups",
        "ours, no novel views",
        "ours, XFeat edge",
        "stored descriptors",
        "saliency 1000",
        "uniform 1000",
    )
)
VIDEO_ROWS = {
    "ours, video": (
        "SplatLoc-rt (ours)",
        "the main map on the test path as a 30 fps stream (localize_for_video: "
        "landmarks tracked between frames, README 'Video')",
    ),
    "ours, XFeat edge, video": ("ours, XFeat edge", "the XFeat edge map the same way"),
}
"""Rows evaluated again with ``splatloc-eval --video``: name -> (the row whose map
and options they use, description)."""
BENCH_ROWS = ("ours, XFeat edge",)
"""Rows benchmarked beside the main map (``splatloc-bench --sift``)."""
VIEWPOINT_ROWS = ("SplatLoc-rt (ours)", "ours, no close-ups", "ours, no novel views")
"""Rows also evaluated on the viewpoint split (beside the SIFT baseline)."""


def _default_warps_but(drop) -> str:
    """``query_warps=...`` (splatloc-eval --option) of the Localizer's default warps
    without those ``drop(angle, scale_x, scale_y)`` names: the ablations follow the
    default when it changes."""
    kept = [w for w in LocalizerOptions().query_warps if not drop(*w)]
    return "query_warps=" + ",".join(":".join(map(str, w)) for w in kept)


VIEWPOINT_ABLATIONS = {
    "ours, no stretch": (_default_warps_but(lambda a, sx, sy: sx != sy),),
    "ours, no zoom": (_default_warps_but(lambda a, sx, sy: (sx, sy) != (1, 1)),),
    "ours, no warps": ("query_warps=",),
}
"""The main map on the viewpoint split with these LocalizerOptions (NAME=VALUE)."""


def train_config(preset: str, v: Variant | None = None):
    from splatloc_train.novel_views import NovelViewConfig
    from splatloc_train.train import DEFAULT_PRESET, PRESETS

    cfg = PRESETS[DEFAULT_PRESET]
    if preset == "tiny":  # a CI-sized scene: smaller field, fewer landmarks
        cfg = dataclasses.replace(
            cfg,
            surface_samples=40_000,
            selection=dataclasses.replace(cfg.selection, n_landmarks=1000),
        )
    if v is not None:
        if v.landmarks is not None:
            cfg = dataclasses.replace(
                cfg,
                selection=dataclasses.replace(cfg.selection, n_landmarks=v.landmarks),
            )
        cfg = dataclasses.replace(
            cfg,
            landmark_selection=v.selection,
            extractor=v.extractor,
            gaussians=v.gaussians,
            landmark_score=v.landmark_score,
        )
        if not v.novel_views:
            off = NovelViewConfig(yaw_deg=(), close_ups=())
            cfg = dataclasses.replace(cfg, novel_views=off)
    return cfg
