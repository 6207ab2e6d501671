"""Salient landmark selection: saliency ``H = 2 Sig + min(2, Gen) + Geo``, then the
greedy shrinking-radius spread of SplatLoc's Algorithm 1.

What is computed, per candidate point, over the training views:

- A view *sees* the point when the point is in front of it (z > ``min_z``), projects
  to a pixel inside the image (nearest pixel, integer-centred), that pixel has depth
  > ``min_depth`` and ``|z - depth| < depth_threshold`` (``tr``, 0.3 m). The official
  ``utils/selection.py`` applies the depth test only to the depth terms; here the same
  visibility feeds all terms, because a view whose depth says the point is occluded
  does not see it (the paper's wording for Gen).
- ``Geo = min(2, 0.05 / mean|z - depth|) + min(2, 0.05 / std|z - depth|)`` over the
  seeing views, as the official code (population std of the absolute differences).
  Deviation: a point seen by fewer than ``min_views`` views gets ``Geo = 0``; the
  official code gives a once-seen point the full std term (std of one value is 0) and
  a never-seen point NaN.
- ``Gen`` is the largest angle (radians) between the directions from the point to the
  centres of the seeing cameras, the paper's generalisation term (exact, over all
  pairs). The official code uses ``arccos(1 - 2 lmin / lmax)`` of the mean projector
  ``I - b b^T`` instead, which is at most pi/2.
- ``Sig`` is the landmark score in [0, 1], given by the caller (the key Gaussian's
  score, or the extractor's score at the spawning pixel).

Selection visits points by descending saliency and accepts one when no accepted point
lies within ``r``; a pass that ends short of N halves ``r`` and goes on with the rest.
The first radius is ``sqrt(A / N)`` with ``A`` the surface area of the candidates'
bounding box: N points that far apart cover about the shell of the box, which is what
walls, floor and ceiling of a room are, so the first pass already spreads landmarks at
the target density (the official fixed 18 m spends ~5 passes accepting nothing).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import invert_pose, is_rigid


@dataclass(frozen=True)
class SaliencyConfig:
    """Weights and thresholds of ``H = sig_weight Sig + min(gen_cap, Gen) + Geo``."""

    depth_threshold: float = 0.3
    """``tr``: largest |z - depth| (m) at which a view still sees the point."""
    geo_scale: float = 0.05
    """Numerator (m) of both depth-consistency terms."""
    geo_cap: float = 2.0
    """Cap of each depth-consistency term."""
    gen_cap: float = 2.0
    """Cap of the generalisation (largest viewing angle) term, radians."""
    sig_weight: float = 2.0
    """Weight of the landmark score."""
    min_views: int = 2
    """Fewest seeing views for a nonzero depth-consistency term."""
    min_z: float = 0.01
    """Nearest camera-frame z (m) at which a point counts as in front."""
    min_depth: float = 0.02
    """Depth readings at or below this (m) are invalid."""

    def __post_init__(self) -> None:
        for name in ("depth_threshold", "geo_scale", "min_z", "min_depth"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SaliencyConfig.{name} must be positive")
        for name in ("geo_cap", "gen_cap", "sig_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"SaliencyConfig.{name} must be >= 0")
        if not (isinstance(self.min_views, int) and self.min_views >= 1):
            raise ValueError("SaliencyConfig.min_views must be a positive integer")


@dataclass(frozen=True)
class Saliency:
    """Saliency of each candidate and its terms."""

    total: np.ndarray
    """(N,) ``sig_weight Sig + min(gen_cap, Gen) + Geo``."""
    sig: np.ndarray
    """(N,) landmark score as given."""
    gen: np.ndarray
    """(N,) largest angle between seeing views' directions, radians (uncapped)."""
    geo: np.ndarray
    """(N,) sum of the two depth-consistency terms."""
    n_views: np.ndarray
    """(N,) int32 number of views that see the point."""


def saliency(
    points: np.ndarray,
    scores: np.ndarray,
    T_wc: np.ndarray,
    camera: Camera,
    depths: np.ndarray,
    config: SaliencyConfig | None = None,
) -> Saliency:
    """Saliency of candidate ``points`` (N, 3) with scores (N,) in [0, 1], seen from
    training views with poses ``T_wc`` (V, 4, 4) and depth maps ``depths`` (V, H, W)."""
    cfg = config or SaliencyConfig()
    p = np.ascontiguousarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
        raise ValueError(f"points must be a finite (N, 3) array, got shape {p.shape}")
    sig = np.asarray(scores, dtype=np.float64)
    if sig.shape != (len(p),):
        raise ValueError(f"scores must have shape ({len(p)},), got {sig.shape}")
    if not np.all(np.isfinite(sig)) or np.any(sig < 0) or np.any(sig > 1):
        raise ValueError("scores must be finite and in [0, 1]")
    T = np.asarray(T_wc, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) == 0:
        raise ValueError(f"T_wc must have shape (V, 4, 4) with V >= 1, got {T.shape}")
    if not all(is_rigid(t, atol=1e-5) for t in T):
        raise ValueError("T_wc must hold finite rigid transforms; drop invalid frames")
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a splatloc_rt Camera, got {type(camera)}")
    d = np.asarray(depths)
    want = (len(T), camera.height, camera.width)
    if d.shape != want:
        raise ValueError(f"depths must have shape {want} (one per pose), got {d.shape}")
    if d.dtype.kind != "f" or not np.all(np.isfinite(d)):
        raise ValueError("depths must be finite float metres (0 = invalid)")
    T_cw = invert_pose(T)
    n_views, mean, std, gen = _visibility_stats(
        p,
        np.ascontiguousarray(T_cw[:, :3, :3]),
        np.ascontiguousarray(T_cw[:, :3, 3]),
        np.ascontiguousarray(T[:, :3, 3]),
        np.ascontiguousarray(d, dtype=np.float32),
        camera.fx,
        camera.fy,
        camera.cx,
        camera.cy,
        cfg.depth_threshold,
        cfg.min_z,
        cfg.min_depth,
    )
    with np.errstate(divide="ignore"):
        geo = np.minimum(cfg.geo_cap, cfg.geo_scale / mean) + np.minimum(
            cfg.geo_cap, cfg.geo_scale / std
        )
    geo[n_views < cfg.min_views] = 0.0
    total = cfg.sig_weight * sig + np.minimum(cfg.gen_cap, gen) + geo
    return Saliency(total, sig, gen, geo, n_views)


@dataclass(frozen=True)
class SelectionConfig:
    """Greedy shrinking-radius selection (SplatLoc Algorithm 1)."""

    n_landmarks: int = 5000
    """Landmarks to select (all candidates when there are fewer)."""
    initial_radius: float | None = None
    """First radius in metres; None derives ``sqrt(bbox surface area / N)``."""
    min_radius: float = 1e-4
    """Below this radius (m) the rest are taken in saliency order, duplicates too."""

    def __post_init__(self) -> None:
        if not (isinstance(self.n_landmarks, int) and self.n_landmarks >= 1):
            raise ValueError("SelectionConfig.n_landmarks must be a positive integer")
        if self.initial_radius is not None and not self.initial_radius > 0:
            raise ValueError("SelectionConfig.initial_radius must be positive or None")
        if not self.min_radius > 0:
            raise ValueError("SelectionConfig.min_radius must be positive")


@dataclass(frozen=True)
class Selection:
    """Selected landmarks in the order they were accepted."""

    indices: np.ndarray
    """(M,) int64 indices into the candidates; M = min(N, candidates)."""
    passes: np.ndarray
    """(M,) int32 pass in which each was accepted."""
    radii: np.ndarray
    """(P,) float64 radius of each pass (0 for a final pass below ``min_radius``)."""


def initial_radius(points: np.ndarray, n: int) -> float:
    """``sqrt(A / n)``, A the surface area of the points' axis-aligned bounding box."""
    e = np.ptp(np.asarray(points, np.float64), axis=0)
    area = 2.0 * (e[0] * e[1] + e[1] * e[2] + e[0] * e[2])
    return float(np.sqrt(area / n))


def select_landmarks(
    points: np.ndarray,
    saliency: np.ndarray,
    config: SelectionConfig | None = None,
) -> Selection:
    """Spread ``n_landmarks`` points of highest saliency (see the module docstring)."""
    cfg = config or SelectionConfig()
    p = np.ascontiguousarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0 or not np.all(np.isfinite(p)):
        raise ValueError(f"points must be a finite (N, 3) array, N >= 1, got {p.shape}")
    h = np.asarray(saliency, dtype=np.float64)
    if h.shape != (len(p),) or not np.all(np.isfinite(h)):
        raise ValueError(
            f"saliency must be finite with shape ({len(p)},), got {h.shape}"
        )
    n = min(cfg.n_landmarks, len(p))
    r0 = cfg.initial_radius if cfg.initial_radius else initial_radius(p, n)
    order = np.argsort(-h, kind="stable")
    picked, passes, radii = _greedy(p[order], n, r0, cfg.min_radius)
    return Selection(order[picked], passes, radii)


# ------------------------------------------------------------------ kernels


@nb.njit(cache=True, parallel=True)
def _visibility_stats(
    points, R_cw, t_cw, centers, depths, fx, fy, cx, cy, tr, min_z, min_depth
):  # pragma: no cover - numba
    """Per point: seeing views, mean and std of |z - depth|, largest view angle."""
    N, V = points.shape[0], R_cw.shape[0]
    H, W = depths.shape[1], depths.shape[2]
    n_views = np.zeros(N, np.int32)
    mean = np.zeros(N)
    std = np.zeros(N)
    gen = np.zeros(N)
    for i in nb.prange(N):
        dirs = np.empty((V, 3))
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        k, s1, s2 = 0, 0.0, 0.0
        for v in range(V):
            z = (
                R_cw[v, 2, 0] * px
                + R_cw[v, 2, 1] * py
                + R_cw[v, 2, 2] * pz
                + t_cw[v, 2]
            )
            if z <= min_z:
                continue
            x = (
                R_cw[v, 0, 0] * px
                + R_cw[v, 0, 1] * py
                + R_cw[v, 0, 2] * pz
                + t_cw[v, 0]
            )
            y = (
                R_cw[v, 1, 0] * px
                + R_cw[v, 1, 1] * py
                + R_cw[v, 1, 2] * pz
                + t_cw[v, 1]
            )
            u = int(np.floor(fx * x / z + cx + 0.5))
            w = int(np.floor(fy * y / z + cy + 0.5))
            if u < 0 or u >= W or w < 0 or w >= H:
                continue
            d = depths[v, w, u]
            diff = abs(z - d)
            if d <= min_depth or diff >= tr:
                continue
            s1 += diff
            s2 += diff * diff
            bx, by, bz = centers[v, 0] - px, centers[v, 1] - py, centers[v, 2] - pz
            nrm = np.sqrt(bx * bx + by * by + bz * bz)
            dirs[k, 0], dirs[k, 1], dirs[k, 2] = bx / nrm, by / nrm, bz / nrm
            k += 1
        n_views[i] = k
        if k == 0:
            continue
        m = s1 / k
        mean[i] = m
        std[i] = np.sqrt(max(s2 / k - m * m, 0.0))
        lo = 1.0
        for a in range(k):
            for b in range(a + 1, k):
                c = dirs[a, 0] * dirs[b, 0] + dirs[a, 1] * dirs[b, 1]
                c += dirs[a, 2] * dirs[b, 2]
                lo = min(lo, c)
        gen[i] = np.arccos(max(-1.0, min(1.0, lo)))
    return n_views, mean, std, gen


@nb.njit(cache=True)
def _greedy(points, n, r0, min_radius):  # pragma: no cover - numba
    """Algorithm 1 on points sorted by descending saliency. Radius queries use a
    spatial hash of the accepted points (cells of edge r, 27-cell neighbourhood)."""
    N = points.shape[0]
    picked = np.empty(n, np.int64)
    pass_of = np.empty(n, np.int32)
    radii = np.zeros(64, np.float64)
    taken = np.zeros(N, np.bool_)
    size = 1
    while size < 2 * n:
        size *= 2
    head = np.empty(size, np.int64)
    nxt = np.empty(n, np.int64)
    count, npass, r = 0, 0, r0
    while count < n:
        if r < min_radius or npass == 63:
            r = 0.0
        radii[npass] = r
        if r == 0.0:
            for i in range(N):
                if count == n:
                    break
                if not taken[i]:
                    taken[i] = True
                    picked[count], pass_of[count] = i, npass
                    count += 1
            npass += 1
            break
        head[:] = -1
        for j in range(count):
            h = _cell_hash(points[picked[j]], r, 0, 0, 0, size)
            nxt[j] = head[h]
            head[h] = j
        r2 = r * r
        for i in range(N):
            if count == n:
                break
            if taken[i]:
                continue
            free = True
            for dx in range(-1, 2):
                for dy in range(-1, 2):
                    for dz in range(-1, 2):
                        j = head[_cell_hash(points[i], r, dx, dy, dz, size)]
                        while j >= 0 and free:
                            q = points[picked[j]]
                            e0, e1 = q[0] - points[i, 0], q[1] - points[i, 1]
                            e2 = q[2] - points[i, 2]
                            if e0 * e0 + e1 * e1 + e2 * e2 < r2:
                                free = False
                            j = nxt[j]
            if free:
                taken[i] = True
                picked[count], pass_of[count] = i, npass
                h = _cell_hash(points[i], r, 0, 0, 0, size)
                nxt[count] = head[h]
                head[h] = count
                count += 1
        npass += 1
        r *= 0.5
    return picked, pass_of, radii[:npass].copy()


@nb.njit(cache=True, inline="always")
def _cell_hash(p, r, dx, dy, dz, size):  # pragma: no cover - numba
    ix = np.int64(np.floor(p[0] / r)) + dx
    iy = np.int64(np.floor(p[1] / r)) + dy
    iz = np.int64(np.floor(p[2] / r)) + dz
    h = (ix * 73856093) ^ (iy * 19349663) ^ (iz * 83492791)
    return h & (size - 1)
