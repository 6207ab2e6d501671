"""Test views with a controlled change of viewpoint (``overlap="viewpoint"``).

AR users walk up to what they mapped from across the room and look from afar at
what they mapped up close. These test frames are not a path: each one looks at a
surface point that a training keyframe saw, from up to 4x closer or farther and up
to 45 degrees off that keyframe's viewing ray, and is kept only when its measured
change (:class:`~.coverage.ViewChangeMeter`, footprint-based, against every
training keyframe) falls in the cell it was drawn for. Cells cycle over the
evaluation bins (scale 1-1.5, 1.5-2, 2-3, 3-4 closer or farther, times angle 0-15,
15-30, 30-45 degrees), so every bin gets frames; a cell that the room's geometry
cannot produce (4x farther than a view from across the room) takes the candidate
nearest to it.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import look_at

from .bins import ANGLE_BINS, SCALE_BINS
from .coverage import ViewChangeMeter
from .layout import Scene

_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class ViewpointConfig:
    """How the viewpoint test frames are drawn."""

    tries: int = 60
    """Candidate poses per frame before the nearest-to-target one is taken."""
    min_distance: float = 0.45
    """Closest camera distance to the looked-at point, metres."""
    max_distance: float = 6.0
    """Farthest camera distance to the looked-at point, metres."""
    clearance: float = 0.2
    """Smallest 2D distance of the camera from walls and furniture, metres."""
    min_coverage: float = 0.5
    """Smallest share of the frame's pixels the training views must see."""
    roll_deg: float = 5.0
    """Uniform roll jitter, degrees."""


def _cells(rng: np.random.Generator, n: int) -> list[tuple[float, float, float, float]]:
    """``n`` target cells (log2-scale lo, hi, angle lo, hi), cycling over every bin
    in both directions in a shuffled order."""
    cells = []
    for a0, a1 in pairwise(ANGLE_BINS):
        for s0, s1 in pairwise(SCALE_BINS):
            lo, hi = np.log2(s0), np.log2(s1)
            cells += [(lo, hi, a0, a1), (-hi, -lo, a0, a1)]
    order = [cells[i] for i in rng.permutation(len(cells))]
    return [order[i % len(order)] for i in range(n)]


def _miss(m: tuple[float, float, float, float], cell) -> float:
    """How far a measurement (coverage, resolved, scale_log2, angle) is from a cell,
    in the units of the pixel-choice cost (log2 scale; angle / 30 deg)."""
    s, a = m[2], m[3]
    if not np.isfinite(s):
        return np.inf
    ds = max(cell[0] - s, s - cell[1], 0.0)
    da = max(cell[2] - a, a - cell[3], 0.0) / 30.0
    return ds + da


def viewpoint_poses(
    scene: Scene,
    camera: Camera,
    train_T_wc: np.ndarray,
    frames: int,
    rng: np.random.Generator,
    cfg: ViewpointConfig | None = None,
) -> np.ndarray:
    """``T_wc`` (frames, 4, 4) of test views spread over the viewpoint bins."""
    cfg = cfg or ViewpointConfig()
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    # candidates are measured at 40 px wide (4x fewer pixels than meta.json's)
    meter = ViewChangeMeter(scene.quads, camera, train_T_wc, width=40)
    cells = _cells(rng, frames)
    out = []
    for i in range(frames):
        # a cell the scene cannot produce at all hands the frame to the next one
        for cell in cells[i:] + cells[:i]:
            T = _draw(scene, meter, cell, cfg, rng)
            if T is not None:
                out.append(T)
                break
        else:
            raise RuntimeError(
                f"no valid viewpoint test pose in {cfg.tries} tries per cell: the "
                f"scene is too small for ViewpointConfig(min_distance="
                f"{cfg.min_distance}, clearance={cfg.clearance})"
            )
    return np.stack(out)


def _draw(scene, meter, cell, cfg, rng) -> np.ndarray | None:
    """The first of ``cfg.tries`` candidates whose measured change falls in
    ``cell``, else the one nearest to it; None when no candidate was valid."""
    best, best_miss = None, np.inf
    for _ in range(cfg.tries):
        T = _candidate(scene, meter, cell, cfg, rng)
        if T is None:
            continue
        m = meter.measure(T)
        if m[0] < cfg.min_coverage:
            continue
        miss = _miss(m, cell)
        if miss < best_miss:
            best, best_miss = T, miss
        if miss == 0.0:
            break
    return best


def _candidate(scene, meter, cell, cfg, rng) -> np.ndarray | None:
    """One random pose for ``cell`` looking at a point training view j saw, or None
    when it is physically invalid (too near or far, in an obstacle, out of the
    room)."""
    plan, small = scene.plan, meter.camera
    j = int(rng.integers(len(meter.T_wc)))
    T_j, depth = meter.T_wc[j], meter.depth[j]
    h, w = depth.shape
    u = rng.integers(int(0.2 * w), int(0.8 * w), 8)
    v = rng.integers(int(0.2 * h), int(0.8 * h), 8)
    z = depth[v, u]
    if not np.any(z > 0):
        return None
    closer = cell[0] >= 0
    # closer views start from far keyframe pixels, farther ones from near pixels
    pick = (
        np.argmax(np.where(z > 0, z, -1))
        if closer
        else np.argmin(np.where(z > 0, z, np.inf))
    )
    uv = np.array([[u[pick], v[pick]]], np.float64)
    X = T_j[:3, :3] @ small.backproject(uv, z[pick : pick + 1])[0] + T_j[:3, 3]
    # distance to the point from the nearest (closer cells) or farthest (farther
    # cells) keyframe that sees it: the measured scale is against the best view
    sees = meter.seen(X[None])[1][:, 0]
    if not sees.any():
        return None
    dists = np.linalg.norm(meter.centres[sees] - X, axis=1)
    ray = T_j[:3, 3] - X
    ray /= np.linalg.norm(ray)
    s = rng.uniform(cell[0], cell[1])
    theta = np.radians(rng.uniform(cell[2], cell[3]))
    axis = np.cross(ray, rng.normal(size=3))
    axis /= np.linalg.norm(axis)
    new_ray = ray * np.cos(theta) + np.cross(axis, ray) * np.sin(theta)
    base = dists.min() if closer else dists.max()
    d_new = base / 2.0**s
    if not cfg.min_distance <= d_new <= cfg.max_distance:
        return None
    C = X + d_new * new_ray
    if not 0.3 <= C[2] <= plan.height - 0.2 or plan.clearance(C[:2])[0] < cfg.clearance:
        return None
    try:
        T = look_at(C, X, _UP)
    except ValueError:
        return None
    roll = np.radians(rng.uniform(-cfg.roll_deg, cfg.roll_deg))
    c, sn = np.cos(roll), np.sin(roll)
    T[:3, :3] = T[:3, :3] @ np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]])
    return T
