"""How much of each test frame the training frames saw, and from how different a
viewpoint.

Benchmarks report localisation recall against this: a test frame whose surfaces no
training frame saw cannot be localized by any map, and one that sees them several
times closer, farther or more obliquely than any training frame is the hard case
for local features. Computed with the same ray caster at a low resolution (a
sampling simplification: 80 px wide, every 5th training frame, as SplatLoc trains
on ``Sequence_1[::5]``).

Scale is measured by pixel footprint on the surface, ``depth x cos(off-axis angle)
/ |cos incidence|`` (constant over a fronto-parallel plane): a wall that a training
view saw edge-on is many times coarser in its image than its depth says.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from splatloc_rt.camera import Camera

from .bins import FEASIBLE_FRACTION
from .raycast import cast

RESOLVE_RATIO = 2.0
"""A training view *resolves* a test pixel when its footprint there is at most this
many times the test view's (a finer training view can always be downsampled)."""
ANGLE_UNIT_DEG = 30.0
"""Viewing-angle change that costs as much as a 2x change of scale when the best
training view of a pixel is chosen."""


@dataclass(frozen=True)
class ViewChange:
    """Per test frame (arrays of shape (N_test,)): how it relates to the training
    views. Frames that see nothing get coverage 0 and NaN elsewhere."""

    coverage: np.ndarray
    """Share of the frame's pixels that some training view sees (projects inside it
    with the same depth)."""
    resolved: np.ndarray
    """Largest share of the frame's pixels that one training view resolves (its
    footprint at most ``RESOLVE_RATIO`` x the test view's); the frame is feasible
    when this is >= ``FEASIBLE_FRACTION``."""
    scale_log2: np.ndarray
    """Median over the seen pixels of log2(training footprint / test footprint) to
    each pixel's best training view: > 0 the test view is closer (sees finer), < 0
    farther."""
    angle_deg: np.ndarray
    """Median over the seen pixels of the angle between the test and the best
    training view's viewing rays at the surface point."""

    @property
    def scale_ratio(self) -> np.ndarray:
        """Symmetric scale change, >= 1 (2**|scale_log2|)."""
        return np.exp2(np.abs(self.scale_log2))

    @property
    def feasible(self) -> np.ndarray:
        return self.resolved >= FEASIBLE_FRACTION

    def to_meta(self) -> dict[str, list]:
        """meta.json lists, rounded (``test_coverage`` ... ``test_angle_deg``)."""

        def r(a):
            return [None if not np.isfinite(x) else round(float(x), 4) for x in a]

        return {
            "test_coverage": r(self.coverage),
            "test_resolved": r(self.resolved),
            "test_scale_log2": r(self.scale_log2),
            "test_angle_deg": r(self.angle_deg),
        }


class ViewChangeMeter:
    """The training views' low-resolution depth, cast once; :meth:`measure` relates
    any test pose to them (the viewpoint sampler measures candidates with it)."""

    def __init__(
        self,
        quads: np.ndarray,
        camera: Camera,
        train_T_wc: np.ndarray,
        *,
        width: int = 80,
        train_stride: int = 5,
        rel_tol: float = 0.02,
    ) -> None:
        h = max(1, round(camera.height * width / camera.width))
        self.quads, self.camera, self.rel_tol = quads, camera.scaled(width, h), rel_tol
        train = np.asarray(train_T_wc)[::train_stride]
        self.T_wc = train
        """The training poses measured against (every ``train_stride``-th)."""
        self.depth = np.stack([cast(quads, self.camera, T).depth for T in train])
        self.R_cw = np.swapaxes(train[:, :3, :3], 1, 2)
        self.t_cw = -np.einsum("nij,nj->ni", self.R_cw, train[:, :3, 3])
        self.centres = train[:, :3, 3]

    def measure_all(self, test_T_wc: np.ndarray) -> ViewChange:
        """:meth:`measure` of every test pose."""
        rows = np.array([self.measure(T) for T in test_T_wc]).reshape(-1, 4)
        return ViewChange(*(rows[:, k].copy() for k in range(4)))

    def seen(self, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Depth (views, points) of world points (P, 3) in every training view, and
        whether the view sees them (inside, in front, depth agreeing to
        ``rel_tol``)."""
        small = self.camera
        cam = np.einsum("nij,mj->nmi", self.R_cw, world) + self.t_cw[:, None]
        z = cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.rint(small.fx * cam[..., 0] / z + small.cx)
            v = np.rint(small.fy * cam[..., 1] / z + small.cy)
        ok = (z > 0) & (u >= 0) & (u < small.width) & (v >= 0) & (v < small.height)
        ui = np.where(ok, u, 0).astype(np.intp)
        vi = np.where(ok, v, 0).astype(np.intp)
        zd = self.depth[np.arange(len(self.depth))[:, None], vi, ui]
        return z, ok & (zd > 0) & (np.abs(zd - z) < self.rel_tol * z)

    def measure(self, T_wc: np.ndarray) -> tuple[float, float, float, float]:
        """(coverage, resolved, scale_log2, angle_deg) of one test pose (see
        :class:`ViewChange`). Per test pixel the best training view is the one that
        sees it with the smallest ``max(|log2 footprint ratio|, angle /
        ANGLE_UNIT_DEG)``; scale and angle are medians of that view's values."""
        small, T = self.camera, np.asarray(T_wc, np.float64)
        hits = cast(self.quads, small, T)
        pts, idx = small.backproject_depth(hits.depth)
        if len(pts) == 0:
            return 0.0, 0.0, float("nan"), float("nan")
        world = pts @ T[:3, :3].T + T[:3, 3]
        z, seen = self.seen(world)
        has = seen.any(axis=0)
        if not has.any():
            return 0.0, 0.0, float("nan"), float("nan")
        # pixel footprints on the surface, z cos(off-axis angle) / |cos incidence|
        # (= z / f for any pixel of a fronto-parallel plane), per view and pixel
        normal = self.quads[hits.quad.ravel()[idx], 3]
        to_train = self.centres[:, None] - world[None]
        dist = np.linalg.norm(to_train, axis=2)
        cos_t = np.abs(np.einsum("vpk,pk->vp", to_train, normal)) / dist
        dist_q = np.linalg.norm(pts, axis=1)
        foot_q = (
            pts[:, 2] ** 2 / dist_q / np.maximum(hits.cos_incidence.ravel()[idx], 1e-3)
        )
        with np.errstate(divide="ignore", invalid="ignore"):
            foot_t = z**2 / dist / np.maximum(cos_t, 1e-3)
            log_r = np.log2(foot_t / foot_q[None])
        to_test = T[:3, 3] - world
        cos_a = np.einsum("vpk,pk->vp", to_train, to_test) / (
            dist * np.linalg.norm(to_test, axis=1)[None]
        )
        angle = np.degrees(np.arccos(np.clip(cos_a, -1.0, 1.0)))
        resolved = (seen & (log_r <= np.log2(RESOLVE_RATIO))).mean(axis=1).max()
        cost = np.where(seen, np.maximum(np.abs(log_r), angle / ANGLE_UNIT_DEG), np.inf)
        cols = np.flatnonzero(has)
        best = np.argmin(cost[:, cols], axis=0)
        return (
            float(has.mean()),
            float(resolved),
            float(np.median(log_r[best, cols])),
            float(np.median(angle[best, cols])),
        )
