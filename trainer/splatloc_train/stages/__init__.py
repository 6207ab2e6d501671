"""The training stages, one module each, in the order they run.

Each stage is recorded in the workspace with the hash of the config that made it (so
a re-run skips finished stages and redoes changed ones and everything after them);
a stage's config is its ``UPSTREAM`` stage's plus the TrainConfig fields it
``READS`` (:func:`splatloc_train.train.stage_configs`). ``run(ctx)`` does the work
and returns the stage's record (with the ``files`` it wrote).

1. ``observe`` — ALIKED maps per keyframe, key points, the fused volume and surface.
2. ``field`` — the hash-grid descriptor field distilled on the surface samples.
3. ``gaussians`` — (optional) the Gaussian map with learned landmark scores.
4. ``gaussian_features`` — (with Gaussians) alpha-blended per-Gaussian latents.
5. ``landmarks`` — saliency of the key points over the keyframes, greedy selection.
6. ``keyframes`` — retrieval codebook, global descriptors, visible landmarks.
7. ``novel_views`` — descriptors of virtual views merged into the landmarks'.
"""

from types import ModuleType

from . import (
    field,
    gaussian_features,
    gaussians,
    keyframes,
    landmarks,
    novel_views,
    observe,
)

STAGES: dict[str, ModuleType] = {
    "observe": observe,
    "field": field,
    "gaussians": gaussians,
    "gaussian_features": gaussian_features,
    "landmarks": landmarks,
    "keyframes": keyframes,
    "novel_views": novel_views,
}
"""Stage name -> module, in the order they run."""
