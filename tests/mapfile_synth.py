"""Synthetic MapContents for the .slmap tests (random, seeded, every field filled)."""

from __future__ import annotations

import hashlib

import numpy as np

from splatloc_export.pack import MapContents
from splatloc_rt.geometry import make_pose, quat_wxyz_to_matrix
from splatloc_rt.mapfile import (
    Budgets,
    DecoderGraph,
    ExtractorGraph,
    Keyframes,
    Provenance,
    Retrieval,
    Scene,
)

SHA = hashlib.sha256(b"synthetic extractor weights").hexdigest()


def _unit(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    x = rng.standard_normal(shape).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def synthetic_contents(
    seed: int = 0,
    n: int = 5000,
    d: int = 128,
    k: int = 40,
    clusters: int = 8,
    model_bytes: int = 64 * 1024,
    *,
    baked: bool = True,
    decoder: bool = True,
    score: bool = True,
) -> MapContents:
    """A map of ``n`` landmarks, ``d``-dim descriptors and ``k`` keyframes."""
    rng = np.random.default_rng(seed)
    lo, hi = np.array([-4.0, -1.2, -3.0]), np.array([5.5, 2.5, 6.25])
    xyz = rng.uniform(lo + 0.1, hi - 0.1, (n, 3))
    q = rng.standard_normal((k, 4))
    R = quat_wxyz_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))
    T = make_pose(R, rng.uniform(lo, hi, (k, 3)))
    intr = np.column_stack(
        [rng.uniform(400, 600, k), rng.uniform(400, 600, k), np.full(k, 319.5)]
        + [np.full(k, 239.5)]
    )
    counts = rng.integers(0, min(n, 600), k)
    vis = [np.sort(rng.choice(n, c, replace=False)) for c in counts]
    offsets = np.concatenate([[0], np.cumsum(counts)])
    ext = ExtractorGraph(
        model=rng.bytes(model_bytes),
        model_name="aliked-n16",
        weights_sha256=SHA,
        input_width=640,
        input_height=480,
        max_keypoints=2048,
        descriptor_dim=d,
    )
    return MapContents(
        scene=Scene(lo, hi),
        landmark_xyz=xyz,
        landmark_saliency=rng.uniform(0, 5, n).astype(np.float32),
        landmark_score=rng.uniform(0, 1, n).astype(np.float32) if score else None,
        descriptors=_unit(rng, (n, d)) if baked else None,
        decoder=DecoderGraph(rng.bytes(model_bytes // 2), d) if decoder else None,
        extractor=ext,
        keyframes=Keyframes(
            names=tuple(f"seq/frame_{i:05d}.png" for i in range(k)),
            camera_to_world=T,
            intrinsics=intr,
            image_size=np.tile([640, 480], (k, 1)),
            global_descriptors=_unit(rng, (k, clusters * d)),
            visible_offsets=offsets,
            visible_indices=np.concatenate(vis),
        ),
        retrieval=Retrieval(rng.standard_normal((clusters, d)).astype(np.float32)),
        budgets=Budgets(max_keypoints=1024, max_candidates=3000, retrieval_top_k=4),
        provenance=Provenance(
            toolkit_version="0.1.0",
            source_workspace_hash=hashlib.sha256(b"ws").hexdigest()[:16],
            extractor_name="aliked-n16",
            weights_sha256=SHA,
            created_utc="2026-12-13T20:00:00Z",
        ),
    )
