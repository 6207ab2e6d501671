"""Smooth, collision-free, constant-speed camera paths through a floor plan.

Positions follow a centripetal Catmull-Rom spline through random free-space waypoints
(routed through doorways), lightly Gaussian-smoothed along its length so no corner is
tighter than ``min_turn_radius``, and re-parametrised by arc length so the camera moves
exactly ``step_m`` per frame. The camera looks at a second smooth spline of targets
on walls and furniture, with a small roll wobble. A test path can follow the training
path closely (``overlap="high"``), wander the same space on its own path looking
where the training camera looked nearby (``"replica"``), or keep away from it at
other heights, looking anywhere (``"low"``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from splatloc_rt.geometry import look_at, rotation_angle_deg

from .layout import FloorPlan

OVERLAPS = ("high", "replica", "low", "viewpoint")
"""Train/test overlap modes, from easiest to hardest to localize; "viewpoint" test
frames are not a path (:mod:`.viewpoint` draws them)."""

_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class TrajectoryConfig:
    """How one camera sequence moves."""

    frames: int
    """Number of frames."""
    step_m: float = 0.025
    """Camera-centre distance between consecutive frames (Replica: 1.5-3 cm)."""
    height: tuple[float, float] = (1.2, 1.6)
    """Range of camera heights above the floor, metres."""
    clearance: float = 0.3
    """Minimum distance of every camera position from walls and furniture, metres."""
    waypoint_clearance: float = 0.5
    """Minimum distance of waypoints from walls and furniture, metres."""
    waypoints_per_room: tuple[int, int] = (2, 4)
    """Waypoints drawn per visit of a room."""
    smooth_m: float = 0.25
    """Std of a Gaussian smoothing of the spline along its length, metres: rounds the
    corners at waypoints and doorways."""
    min_turn_radius: float = 0.15
    """Smallest radius of curvature of the path, metres (no hairpin turns)."""
    look_knot_m: float = 0.8
    """Path length between look-at target knots, metres."""
    yaw_step_deg: float = 45.0
    """Largest change of viewing direction between two look-at knots, degrees."""
    pan_reverse: float = 0.25
    """Probability per knot that the camera's pan turns the other way."""
    target_height: tuple[float, float] = (0.4, 1.6)
    """Range of look-at target heights, metres."""
    roll_deg: float = 3.0
    """Amplitude of the roll wobble, degrees."""
    max_rotation_deg: float = 3.0
    """Largest rotation between consecutive frames, degrees."""


def catmull_rom(points: np.ndarray, params: np.ndarray, alpha: float) -> np.ndarray:
    """Catmull-Rom spline through ``points`` (K, d) at ``params`` in [0, K - 1]
    (segment index + fraction). ``alpha`` 0.5 is centripetal (no cusps or
    self-intersections within a segment), 0 uniform. End tangents are reflected."""
    P = np.asarray(points, np.float64)
    if P.ndim != 2 or len(P) < 2:
        raise ValueError(f"catmull_rom needs (K >= 2, d) points, got {P.shape}")
    P = np.concatenate([2 * P[:1] - P[1:2], P, 2 * P[-1:] - P[-2:-1]])
    gaps = np.linalg.norm(np.diff(P, axis=0), axis=1)
    t = np.concatenate([[0.0], np.cumsum(np.maximum(gaps, 1e-9) ** alpha)])
    s = np.clip(np.asarray(params, np.float64), 0.0, len(points) - 1.0)
    i = np.minimum(s.astype(np.int64), len(points) - 2)
    frac = (s - i)[:, None]
    t0, t1, t2, t3 = (t[i + k][:, None] for k in range(4))
    p0, p1, p2, p3 = (P[i + k] for k in range(4))
    u = t1 + frac * (t2 - t1)
    # Barry-Goldman pyramid.
    a1 = (t1 - u) / (t1 - t0) * p0 + (u - t0) / (t1 - t0) * p1
    a2 = (t2 - u) / (t2 - t1) * p1 + (u - t1) / (t2 - t1) * p2
    a3 = (t3 - u) / (t3 - t2) * p2 + (u - t2) / (t3 - t2) * p3
    b1 = (t2 - u) / (t2 - t0) * a1 + (u - t0) / (t2 - t0) * a2
    b2 = (t3 - u) / (t3 - t1) * a2 + (u - t1) / (t3 - t1) * a3
    return (t2 - u) / (t2 - t1) * b1 + (u - t1) / (t2 - t1) * b2


def resample_by_arc_length(dense: np.ndarray, step: float, n: int) -> np.ndarray:
    """``n`` points ``step`` apart along a dense polyline (M, d)."""
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    want = np.arange(n) * step
    if want[-1] > s[-1]:
        raise ValueError(f"path is {s[-1]:.2f} m long, {want[-1]:.2f} m needed")
    return np.stack([np.interp(want, s, dense[:, k]) for k in range(dense.shape[1])], 1)


def _smooth(dense: np.ndarray, spacing: float, sigma: float) -> np.ndarray:
    """Resample a polyline every ``spacing`` metres and Gaussian-smooth it along its
    length (std ``sigma`` metres). The ends are extended by point reflection, so
    they keep their direction and the path does not shrink."""
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    even = resample_by_arc_length(dense, spacing, int(np.sum(seg) / spacing))
    k = min(len(even) - 1, int(3 * sigma / spacing))
    head = 2 * even[0] - even[1 : k + 1][::-1]
    tail = 2 * even[-1] - even[-k - 1 : -1][::-1]
    padded = np.concatenate([head, even, tail])
    out = ndimage.gaussian_filter1d(padded, sigma / spacing, axis=0, mode="nearest")
    return out[k : k + len(even)]


def _free_point(plan, rng, room, clear, tries=400) -> np.ndarray:
    """A random 2D point in ``room`` with at least ``clear`` metres of clearance."""
    x0, x1 = plan.x_edges[room], plan.x_edges[room + 1]
    cand = np.stack(
        [rng.uniform(x0, x1, tries), rng.uniform(0, plan.depth, tries)], axis=1
    )
    ok = cand[plan.clearance(cand) >= clear]
    if len(ok) == 0:
        raise RuntimeError(f"no free space with {clear} m clearance in room {room}")
    return ok[0]


def _segment_clear(plan: FloorPlan, a: np.ndarray, b: np.ndarray, clear: float) -> bool:
    """True when the straight 2D segment a-b keeps ``clear`` metres from obstacles."""
    n = max(2, int(np.linalg.norm(b[:2] - a[:2]) / 0.05) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return bool(plan.clearance(a[:2] + t * (b[:2] - a[:2])).min() >= clear)


def _steer(plan, cfg, rng, p, heading, aim=None, score=None) -> np.ndarray | None:
    """Next waypoint: a step of 0.8-1.6 m turning at most 70 degrees from
    ``heading`` (or from the direction to ``aim``) through free space; the limit
    widens when the camera is boxed in. With ``score``, the best valid candidate."""
    centre = heading if aim is None else np.arctan2(aim[1] - p[1], aim[0] - p[0])
    seg_clear = (cfg.clearance + cfg.waypoint_clearance) / 2
    for spread in (70.0, 110.0, 180.0):
        ang = centre + np.radians(rng.uniform(-spread, spread, 24))
        r = rng.uniform(0.8, 1.6, 24)
        cand = p[:2] + r[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        ok = [
            c
            for c in cand[plan.clearance(cand) >= cfg.waypoint_clearance]
            if _segment_clear(plan, p, c, seg_clear)
        ]
        if ok:
            ok = np.array(ok)
            best = ok[np.argmax(score(ok))] if score is not None else ok[0]
            return np.array([*best, rng.uniform(*cfg.height)])
    return None


def _waypoints(plan, cfg, rng, length, overlap, train) -> np.ndarray:
    """Waypoints whose polyline is at least ``length`` long."""
    if overlap == "high":
        return _follow(plan, cfg, rng, length, train)
    score = None
    if overlap == "low":
        tr = train[::5, :2, 3]

        def score(c):
            return np.min(np.linalg.norm(c[:, None] - tr[None], axis=2), axis=1)

    lo, hi = cfg.waypoints_per_room
    if train is None and plan.rooms > 1:
        # The mapping path sweeps all rooms from one end, sharing its length evenly.
        direction = 1 if rng.random() < 0.5 else -1
        room = 0 if direction > 0 else plan.rooms - 1
        hi = int(np.clip(length / plan.rooms / 1.6, 1, hi))
        lo = hi
    else:
        room = int(rng.integers(plan.rooms))
        direction = 1 if rng.random() < 0.5 else -1
    p = _free_point(plan, rng, room, cfg.waypoint_clearance)
    pts, total = [np.array([*p, rng.uniform(*cfg.height)])], 0.0
    heading = rng.uniform(-np.pi, np.pi)
    left = int(rng.integers(lo, hi + 1))
    while total < length:
        aim = None
        if plan.rooms > 1 and left <= 0:
            # Through the doorway to the next room: straight in, straight out.
            if not 0 <= room + direction < plan.rooms:
                direction = -direction
            door = plan.doors[min(room, room + direction)]
            near = np.array([door[0] - 0.6 * direction, door[1]])
            if _segment_clear(plan, pts[-1], near, cfg.clearance + 0.1):
                z = pts[-1][2]
                for x in (near[0], door[0] + 0.6 * direction):
                    q = np.array([x, door[1], z])
                    total += np.linalg.norm(q - pts[-1])
                    pts.append(q)
                heading = 0.0 if direction > 0 else np.pi
                room += direction
                left = int(rng.integers(lo, hi + 1))
                continue
            aim = near
        q = _steer(plan, cfg, rng, pts[-1], heading, aim, score)
        if q is None:
            raise _Retry("boxed in")
        heading = np.arctan2(q[1] - pts[-1][1], q[0] - pts[-1][0])
        total += np.linalg.norm(q - pts[-1])
        pts.append(q)
        left -= int(plan.room_of(q[:2]) == room)
    return np.array(pts)


def _follow(plan, cfg, rng, length, train) -> np.ndarray:
    """Waypoints offset (up to 0.4 m) from a stretch of the training path, which
    the test path follows forwards or backwards (turning back at its ends)."""
    tr = train[:, :3, 3]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(tr, axis=0), axis=1))])
    spacing = min(1.0, length / 3)
    start = rng.uniform(0, max(s[-1] - length, 0.0))
    along = start + np.arange(int(np.ceil(length / spacing)) + 1) * spacing
    along = s[-1] - np.abs(along % (2 * s[-1]) - s[-1])  # reflect at the ends
    if rng.random() < 0.5:
        along = s[-1] - along
    pts: list[np.ndarray] = []
    for pos in along:
        base = np.array([np.interp(pos, s, tr[:, k]) for k in range(3)])
        p = base.copy()
        for radius in (0.4, 0.25, 0.1, 0.0):
            q = base[:2] + rng.uniform(-radius, radius, 2)
            if plan.clearance(q)[0] >= cfg.clearance + 0.05 and (
                not pts or _segment_clear(plan, pts[-1], q, cfg.clearance)
            ):
                p[:2] = q
                break
        p[2] = np.clip(base[2] + rng.uniform(-0.15, 0.15), *cfg.height)
        pts.append(p)
    return np.array(pts)


def _ray_distance(plan: FloorPlan, origin: np.ndarray, yaw: float) -> float:
    """2D distance from ``origin`` along ``yaw`` to the first wall or furniture edge."""
    segs = [plan.segments]
    for cx, cy, hx, hy, a in plan.boxes:
        ux, uy = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
        c = np.array([cx, cy])
        k = [
            c + sx * hx * ux + sy * hy * uy
            for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))
        ]
        segs.append(np.array([[k[j], k[(j + 1) % 4]] for j in range(4)]))
    S = np.concatenate(segs)
    d = np.array([np.cos(yaw), np.sin(yaw)])
    a, e = S[:, 0], S[:, 1] - S[:, 0]
    den = d[0] * e[:, 1] - d[1] * e[:, 0]
    w = a - origin
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / den
        u = (w[:, 0] * d[1] - w[:, 1] * d[0]) / den
    hit = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
    return float(t[hit].min()) if np.any(hit) else 4.0


def _orient(plan, positions, cfg, rng, follow, spread_deg=0.0) -> np.ndarray:
    """Camera-to-world poses looking at a smooth spline of targets, with roll.

    Without ``follow`` the view pans; with it (training poses) each knot looks where a
    training frame looked: the nearest one (``spread_deg`` 0) or a random one within
    1.5 m, give or take ``spread_deg``."""
    n = len(positions)
    s = np.arange(n) * cfg.step_m
    n_knots = int(np.ceil(s[-1] / cfg.look_knot_m)) + 2
    knot_s = np.arange(n_knots) * cfg.look_knot_m
    knot_p = np.stack([np.interp(knot_s, s, positions[:, k]) for k in range(3)], axis=1)
    if follow is not None:
        fwd = follow[:, :3, 2]
        follow_yaw = np.arctan2(fwd[:, 1], fwd[:, 0])
    targets = []
    yaw = rng.uniform(-np.pi, np.pi)
    sweep = 1.0 if rng.random() < 0.5 else -1.0
    for p in knot_p:
        if follow is not None:
            dist = np.linalg.norm(follow[:, :2, 3] - p[:2], axis=1)
            near = np.flatnonzero(dist < 1.5) if spread_deg > 0 else []
            pick = rng.choice(near) if len(near) else np.argmin(dist)
            yaw = follow_yaw[pick] + np.radians(rng.normal(0, max(spread_deg, 10.0)))
        else:
            # Pan steadily, now and then turning back: views in every direction.
            if rng.random() < cfg.pan_reverse:
                sweep = -sweep
            yaw += sweep * np.radians(rng.uniform(0.25, 1.0) * cfg.yaw_step_deg)
        dist = float(np.clip(_ray_distance(plan, p[:2], yaw), 0.8, 4.0))
        z = rng.uniform(*cfg.target_height)
        targets.append([p[0] + dist * np.cos(yaw), p[1] + dist * np.sin(yaw), z])
    look = catmull_rom(np.array(targets), s / cfg.look_knot_m, alpha=0.0)
    roll_knots = rng.uniform(-cfg.roll_deg, cfg.roll_deg, (int(s[-1]) + 3, 1))
    roll = np.radians(catmull_rom(roll_knots, s, alpha=0.0)[:, 0])
    T = np.empty((n, 4, 4))
    for i in range(n):
        if np.linalg.norm(look[i] - positions[i]) < 0.3:
            raise _Retry("look-at target too close to the camera")
        T[i] = look_at(positions[i], look[i], _UP)
    c, sn = np.cos(roll), np.sin(roll)
    Rz = np.zeros((n, 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -sn, sn, c, 1
    T[:, :3, :3] = T[:, :3, :3] @ Rz
    step = rotation_angle_deg(np.swapaxes(T[:-1, :3, :3], 1, 2) @ T[1:, :3, :3])
    if step.max(initial=0.0) > cfg.max_rotation_deg:
        raise _Retry("camera turns too fast")
    return T


class _Retry(Exception):
    """A drawn path failed a check; draw again."""


def _positions(plan, cfg, rng, length, overlap, train) -> np.ndarray:
    """(frames, 3) camera centres ``step_m`` apart; raises _Retry if a check fails."""
    pts = _waypoints(plan, cfg, rng, length * 1.1 + 0.2, overlap, train)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    per_seg = np.maximum(4, np.ceil(seg / (cfg.step_m / 8))).astype(int)
    params = np.concatenate(
        [i + np.arange(m) / m for i, m in enumerate(per_seg)] + [[len(pts) - 1.0]]
    )
    dense = _smooth(catmull_rom(pts, params, alpha=0.5), cfg.step_m / 8, cfg.smooth_m)
    if plan.clearance(dense[:, :2]).min() < cfg.clearance:
        raise _Retry("path too close to an obstacle")
    try:
        positions = resample_by_arc_length(dense, cfg.step_m, cfg.frames)
    except ValueError as e:
        raise _Retry(str(e)) from None
    d = np.diff(positions, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    turn = np.arccos(np.clip(np.einsum("ij,ij->i", d[1:], d[:-1]), -1, 1))
    if turn.max(initial=0.0) > cfg.step_m / cfg.min_turn_radius:
        raise _Retry("turn tighter than min_turn_radius")
    return positions


def make_trajectory(
    plan: FloorPlan,
    cfg: TrajectoryConfig,
    rng: np.random.Generator,
    *,
    overlap: str = "replica",
    train: np.ndarray | None = None,
    tries: int = 100,
) -> np.ndarray:
    """``T_wc`` poses (frames, 4, 4) of one sequence.

    ``overlap`` relates the path to the training path ``train`` (poses). The
    training sequence itself is drawn with ``train=None``: it sweeps every room and
    pans its view.
    """
    if overlap not in OVERLAPS:
        raise ValueError(f"overlap must be one of {OVERLAPS}, got {overlap!r}")
    if overlap == "viewpoint":
        raise ValueError(
            "overlap='viewpoint' test frames are not a path: draw them with "
            "splatloc_train.synth.viewpoint.viewpoint_poses"
        )
    if overlap != "replica" and train is None:
        raise ValueError(f"overlap={overlap!r} needs the training poses (train=...)")
    if cfg.frames < 2:
        raise ValueError(f"TrajectoryConfig.frames must be >= 2, got {cfg.frames}")
    length = (cfg.frames - 1) * cfg.step_m
    spread = {"high": 0.0, "replica": 25.0}.get(overlap)
    follow = train if spread is not None else None
    for _ in range(tries):
        try:
            positions = _positions(plan, cfg, rng, length, overlap, train)
        except _Retry:
            continue
        for _ in range(10):  # new look-at targets for the same path
            try:
                return _orient(plan, positions, cfg, rng, follow, spread)
            except _Retry:
                continue
    raise RuntimeError(
        f"no collision-free path of {cfg.frames} frames in {tries} tries; the space is "
        "too cluttered: reduce LayoutConfig.furniture or TrajectoryConfig.clearance"
    )


def motion_stats(T_wc: np.ndarray) -> dict[str, float]:
    """Per-frame camera motion: median/max translation (cm) and rotation (deg)."""
    dt = np.linalg.norm(np.diff(T_wc[:, :3, 3], axis=0), axis=1) * 100
    dR = rotation_angle_deg(np.swapaxes(T_wc[:-1, :3, :3], 1, 2) @ T_wc[1:, :3, :3])
    return {
        "step_cm_median": round(float(np.median(dt)), 3),
        "rot_deg_median": round(float(np.median(dR)), 3),
        "rot_deg_max": round(float(np.max(dR)), 3),
    }
