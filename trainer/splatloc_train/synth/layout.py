"""Room and apartment grammar: textured quads plus the floor plan trajectories avoid.

World frame z-up, metres. Rooms sit in a row along x, all ``depth`` deep along y and
``height`` tall; neighbours share a wall slab with a doorway, so the camera sees through
into the next room. Furniture is cuboids (with yaw) standing on the floor, some with a
small object on top; posters are photo quads 1 cm in front of walls. The room centres
and the doorway corridors are kept free for camera paths.

Simplifications: outer walls have zero thickness; rooms of one apartment share depth and
height; lights are unshadowed but only light their own room.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .raycast import Atlas, Lights, Materials, make_quads
from .textures import Material, MaterialMaker

UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class LayoutConfig:
    """Size and contents of the generated space."""

    rooms: int = 1
    """Rooms in a row along x (1-3); neighbours are joined by a doorway."""
    room_width: tuple[float, float] = (4.0, 5.5)
    """Range of each room's extent along x, metres."""
    depth: tuple[float, float] = (4.0, 5.0)
    """Range of the (shared) extent along y, metres."""
    height: tuple[float, float] = (2.5, 2.9)
    """Range of the ceiling height, metres."""
    furniture: tuple[int, int] = (5, 8)
    """Range of cuboids per room (fewer if they do not fit)."""
    posters: tuple[int, int] = (6, 9)
    """Range of wall posters per room."""
    lights: int = 2
    """Point lights per room, under the ceiling."""
    door_width: float = 0.9
    """Doorway width, metres."""
    door_height: float = 2.05
    """Doorway height, metres."""
    wall_thickness: float = 0.12
    """Thickness of walls shared by two rooms, metres."""
    plain_fraction: float = 0.1
    """Share of walls and box faces painted plain (low texture); ceilings always are."""
    keep_free: float = 0.9
    """Radius of the furniture-free disc at each room centre, metres."""
    twins: bool = False
    """Deliberate twins: every room after the first gets copies (same size, same
    textures, same place relative to the room's -x corner) of the first room's
    furniture and of its posters on the y = 0 and y = depth walls, where they fit;
    the rest of each room (walls, floor, its other furniture and posters) stays its
    own. Repeated objects a room apart are what fools an inlier count."""


@dataclass(frozen=True)
class FloorPlan:
    """2D obstacles for trajectory planning (furniture counts as full height)."""

    x_edges: np.ndarray
    """(R + 1,) room boundaries along x; room r spans x_edges[r]..x_edges[r + 1]."""
    depth: float
    """Extent along y of every room."""
    height: float
    """Ceiling height."""
    segments: np.ndarray
    """(S, 2, 2) wall segments (end points)."""
    half_thickness: np.ndarray
    """(S,) half thickness of each segment."""
    boxes: np.ndarray
    """(B, 5) furniture footprints: centre x, y, half sizes, yaw."""
    doors: np.ndarray
    """(R - 1, 2) doorway centres (x, y)."""

    @property
    def rooms(self) -> int:
        return len(self.x_edges) - 1

    def room_of(self, xy: np.ndarray) -> np.ndarray:
        """Room index of points (N, 2)."""
        x = np.asarray(xy)[..., 0]
        return np.clip(np.searchsorted(self.x_edges, x) - 1, 0, self.rooms - 1)

    def clearance(self, xy: np.ndarray) -> np.ndarray:
        """Distance (N,) from points (N, 2) to the nearest wall or furniture; <= 0
        outside the space or inside an obstacle."""
        p = np.atleast_2d(np.asarray(xy, np.float64))
        a, b = self.segments[:, 0], self.segments[:, 1]
        ab = b - a
        t = np.einsum("nsk,sk->ns", p[:, None] - a, ab) / np.einsum("sk,sk->s", ab, ab)
        t = np.clip(t, 0.0, 1.0)
        near = a + t[..., None] * ab
        d = np.linalg.norm(p[:, None] - near, axis=2) - self.half_thickness
        dist = d.min(axis=1)
        if len(self.boxes):
            c, h, yaw = self.boxes[:, :2], self.boxes[:, 2:4], self.boxes[:, 4]
            cs, sn = np.cos(yaw), np.sin(yaw)
            rel = p[:, None] - c
            lx = np.abs(rel[..., 0] * cs + rel[..., 1] * sn) - h[:, 0]
            ly = np.abs(-rel[..., 0] * sn + rel[..., 1] * cs) - h[:, 1]
            out = np.hypot(np.maximum(lx, 0), np.maximum(ly, 0))
            dist = np.minimum(dist, np.where((lx < 0) & (ly < 0), 0.0, out).min(1))
        inside = (
            (p[:, 0] > self.x_edges[0])
            & (p[:, 0] < self.x_edges[-1])
            & (p[:, 1] > 0)
            & (p[:, 1] < self.depth)
        )
        return np.where(inside, dist, -1.0)


@dataclass(frozen=True)
class Scene:
    """Everything the ray caster and the trajectory planner need."""

    quads: np.ndarray
    """(Q, 6, 3) see :func:`~.raycast.make_quads`."""
    materials: Materials
    atlas: Atlas
    lights: Lights
    object_id: np.ndarray
    """(Q,) int32 instance id of each quad (a box and its faces share one)."""
    plan: FloorPlan
    summary: dict = field(default_factory=dict)
    """Counts for meta.json."""


class _Builder:
    """Accumulates quads with their materials."""

    def __init__(self, maker: MaterialMaker):
        self.maker = maker
        self.p0: list[np.ndarray] = []
        self.eu: list[np.ndarray] = []
        self.ev: list[np.ndarray] = []
        self.mats: list[Material] = []
        self.room: list[int] = []
        self.obj: list[int] = []
        self.next_obj = 0

    def new_object(self) -> int:
        self.next_obj += 1
        return self.next_obj - 1

    def add(self, p0, eu, ev, mat: Material, room: int, obj: int) -> None:
        self.p0.append(np.asarray(p0, float))
        self.eu.append(np.asarray(eu, float))
        self.ev.append(np.asarray(ev, float))
        self.mats.append(mat)
        self.room.append(room)
        self.obj.append(obj)

    def add_pieces(self, p0, eu, ev, mat, room, obj, pieces) -> None:
        """Sub-rectangles (a0, a1, b0, b1) of one face, sharing its texture mapping so
        the face reads as one continuous surface (a wall around a doorway)."""
        p0, eu, ev = (np.asarray(x, float) for x in (p0, eu, ev))
        for a0, a1, b0, b1 in pieces:
            sub = np.array([[a1 - a0, 0, a0], [0, b1 - b0, b0], [0, 0, 1.0]])
            m = Material(mat.source, mat.uv_to_px @ sub, mat.mix, mat.tint)
            self.add(
                p0 + a0 * eu + b0 * ev, (a1 - a0) * eu, (b1 - b0) * ev, m, room, obj
            )

    def surface(self, size_m, kind: str, plain_fraction: float) -> Material:
        """Material for a structural surface: ceilings plain, floors tiled, walls
        tiled or (``plain_fraction`` of them) painted."""
        if kind == "ceiling":
            return self.maker.plain(0.7, 0.9)
        if kind == "floor":
            return self.maker.tiled(size_m, 0.3, 0.6)
        if self.maker.rng.random() < plain_fraction:
            return self.maker.plain()
        return self.maker.tiled(size_m, 0.45, 0.85)

    def box(
        self, centre, half, yaw, z0, h, room, plain_fraction, photo=0.6, back=True
    ) -> None:
        """Sides and top of a yawed cuboid, one object id; ``back=False`` leaves out
        the -y face (it stands against a wall, unseen)."""
        obj = self.new_object()
        ux = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        uy = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        c = np.array([centre[0], centre[1], z0])
        hx, hy = half
        sides = [  # (corner, edge along the face), faces pointing +x, +y, -x, -y
            (c + hx * ux - hy * uy, 2 * hy * uy),
            (c + hx * ux + hy * uy, -2 * hx * ux),
            (c - hx * ux + hy * uy, -2 * hy * uy),
            (c - hx * ux - hy * uy, 2 * hx * ux),
        ]
        for p0, eu in sides if back else sides[:3]:
            self.add(
                p0, eu, h * UP, self._box_face(eu, h, plain_fraction, photo), room, obj
            )
        top = c - hx * ux - hy * uy + h * UP
        self.add(
            top, 2 * hx * ux, 2 * hy * uy,
            self._box_face(2 * hx * ux, 2 * hy, plain_fraction, photo), room, obj,
        )  # fmt: skip

    def _box_face(self, eu, lv, plain_fraction, photo) -> Material:
        size = (float(np.linalg.norm(eu)), float(lv))
        r = self.maker.rng.random()
        if r < plain_fraction:
            return self.maker.plain(0.3, 0.8)
        if r < plain_fraction + photo:
            return self.maker.photo(size)
        return self.maker.tiled(size, 0.3, 0.7)

    def build(self) -> tuple[np.ndarray, Materials, np.ndarray]:
        m = self.mats
        return (
            make_quads(np.array(self.p0), np.array(self.eu), np.array(self.ev)),
            Materials(
                source=np.array([x.source for x in m], np.int32),
                uv_to_px=np.array([x.uv_to_px for x in m], np.float64),
                mix=np.array([x.mix for x in m], np.float32),
                tint=np.array([x.tint for x in m], np.float32),
                room=np.array(self.room, np.int32),
            ),
            np.array(self.obj, np.int32),
        )


def _footprint(centre, half, yaw) -> np.ndarray:
    ux = np.array([np.cos(yaw), np.sin(yaw)])
    uy = np.array([-np.sin(yaw), np.cos(yaw)])
    s = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], float)
    return centre + s[:, :1] * half[0] * ux + s[:, 1:] * half[1] * uy


def _separated(a: np.ndarray, b: np.ndarray, gap: float) -> bool:
    """Separating-axis test for two convex quads (4, 2) with a gap."""
    for poly in (a, b):
        for k in range(4):
            e = poly[(k + 1) % 4] - poly[k]
            n = np.array([-e[1], e[0]]) / np.linalg.norm(e)
            pa, pb = a @ n, b @ n
            if pa.max() + gap < pb.min() or pb.max() + gap < pa.min():
                return True
    return False


def build_scene(cfg: LayoutConfig, atlas: Atlas, rng: np.random.Generator) -> Scene:
    """Draw a random apartment from ``cfg``."""
    if not 1 <= cfg.rooms <= 3:
        raise ValueError(f"LayoutConfig.rooms must be 1..3, got {cfg.rooms}")
    maker = MaterialMaker(atlas, rng)
    bld = _Builder(maker)
    R = cfg.rooms
    widths = rng.uniform(*cfg.room_width, R)
    x_edges = np.concatenate([[0.0], np.cumsum(widths)])
    D = float(rng.uniform(*cfg.depth))
    H = float(rng.uniform(*cfg.height))
    ht = cfg.wall_thickness / 2
    dw, dh = cfg.door_width, cfg.door_height
    door_y = rng.uniform(0.6 + dw / 2, D - 0.6 - dw / 2, max(R - 1, 0))
    pf = cfg.plain_fraction
    segments, half_t = [], []
    # Outer boundary (zero thickness), interior slabs split at the doors.
    X = x_edges[-1]
    for a, b in [
        ((0, 0), (X, 0)),
        ((X, 0), (X, D)),
        ((X, D), (0, D)),
        ((0, D), (0, 0)),
    ]:
        segments.append((a, b))
        half_t.append(0.0)
    for i, y in enumerate(door_y):
        x = x_edges[i + 1]
        segments += [((x, 0), (x, y - dw / 2)), ((x, y + dw / 2), (x, D))]
        half_t += [ht, ht]
    boxes: list[np.ndarray] = []
    posters = 0
    spans: list[tuple[int, int, int]] = []  # room 0 boxes: quad range, wall side
    twin_src: dict = {}
    twins_placed = 0
    for r in range(R):
        xa = x_edges[r] + (ht if r > 0 else 0.0)
        xb = x_edges[r + 1] - (ht if r < R - 1 else 0.0)
        w = xb - xa
        obj = bld.new_object()
        bld.add(
            (xa, 0, 0), (w, 0, 0), (0, D, 0), bld.surface((w, D), "floor", pf), r, obj
        )
        obj = bld.new_object()
        bld.add(
            (xa, D, H),
            (w, 0, 0),
            (0, -D, 0),
            bld.surface((w, D), "ceiling", pf),
            r,
            obj,
        )
        # (origin, unit direction along, length, inward normal, door centre or None)
        room_walls = [
            ((xa, 0.0), (1.0, 0.0), w, (0.0, 1.0), None),
            ((xb, D), (-1.0, 0.0), w, (0.0, -1.0), None),
            ((xa, D), (0.0, -1.0), D, (1.0, 0.0), door_y[r - 1] if r > 0 else None),
            ((xb, 0.0), (0.0, 1.0), D, (-1.0, 0.0), door_y[r] if r < R - 1 else None),
        ]
        for org, along, length, _, door in room_walls:
            p0 = np.array([org[0], org[1], 0.0])
            eu = length * np.array([along[0], along[1], 0.0])
            ev = H * UP
            mat = bld.surface((length, H), "wall", pf)
            obj = bld.new_object()
            if door is None:
                bld.add(p0, eu, ev, mat, r, obj)
                continue
            # Door interval in this wall's own coordinate a (0..1).
            s = abs(door - org[1]) / length
            a0, a1 = s - dw / 2 / length, s + dw / 2 / length
            b1 = dh / H
            bld.add_pieces(
                p0, eu, ev, mat, r, obj, [(0, a0, 0, 1), (a1, 1, 0, 1), (a0, a1, b1, 1)]
            )
        # Door jambs of the slab to the right of this room.
        if r < R - 1:
            x = x_edges[r + 1]
            y0, y1 = door_y[r] - dw / 2, door_y[r] + dw / 2
            mat = maker.plain(0.6, 0.9)
            obj = bld.new_object()
            for y in (y0, y1):
                bld.add((x - ht, y, 0), (2 * ht, 0, 0), (0, 0, dh), mat, r, obj)
            bld.add((x - ht, y0, dh), (2 * ht, 0, 0), (0, dw, 0), mat, r, obj)
        if cfg.twins and r > 0:
            dx = xa - x_edges[0]
            got, taken = _copy_twins(bld, twin_src, dx, r, xa, xb, D, door_y, cfg)
            boxes += [b for b, _ in got]
            twins_placed += len(got) + sum(len(v) for v in taken.values())
            boxes += _furnish(
                bld, cfg, rng, r, xa, xb, D, door_y, placed=[f for _, f in got]
            )
            posters += _posters(bld, cfg, rng, r, room_walls, H, taken=taken)
            continue
        q0 = len(bld.p0)
        room_boxes = _furnish(bld, cfg, rng, r, xa, xb, D, door_y, spans=spans)
        boxes += room_boxes
        q1 = len(bld.p0)
        posters += _posters(bld, cfg, rng, r, room_walls, H)
        if r == 0:
            twin_src = {
                "boxes": list(zip(room_boxes, spans, strict=True)),
                "posters": (q1, len(bld.p0)),
                "furniture": (q0, q1),
            }
    quads, materials, obj_id = bld.build()
    lights = _lights(cfg, rng, x_edges, D, H)
    plan = FloorPlan(
        x_edges=x_edges,
        depth=D,
        height=H,
        segments=np.array(segments, np.float64),
        half_thickness=np.array(half_t),
        boxes=np.array(boxes, np.float64).reshape(-1, 5),
        doors=np.stack([x_edges[1:-1], door_y], axis=1) if R > 1 else np.zeros((0, 2)),
    )
    summary = {
        "rooms": R,
        "size_m": [round(float(X), 3), round(D, 3), round(H, 3)],
        "quads": len(quads),
        "furniture": len(boxes),
        "posters": posters,
        "lights": len(lights.position),
    }
    if cfg.twins:
        summary["twins"] = twins_placed
    return Scene(quads, materials, atlas, lights, obj_id, plan, summary)


def _keep_out(cfg, r, xa, xb, door_y) -> list[np.ndarray]:
    """Footprints that must stay free in room r: its doorway corridors."""
    keep_out = []
    for i in (r - 1, r):
        if 0 <= i < len(door_y):
            x = xa if i == r - 1 else xb
            keep_out.append(
                _footprint(
                    np.array([x, door_y[i]]), np.array([1.2, cfg.door_width]), 0.0
                )
            )
    return keep_out


def _fits(fp, c, cfg, xa, xb, D, keep_out, placed) -> bool:
    """A furniture footprint inside the room, off its centre, corridors and others."""
    centre = np.array([(xa + xb) / 2, D / 2])
    margin = 0.015
    return not (
        fp[:, 0].min() < xa + margin
        or fp[:, 0].max() > xb - margin
        or fp[:, 1].min() < margin
        or fp[:, 1].max() > D - margin
        or np.min(np.linalg.norm(fp - centre, axis=1)) < cfg.keep_free
        or np.linalg.norm(c - centre) < cfg.keep_free + 0.3
        or not all(_separated(fp, k, 0.0) for k in keep_out)
        or not all(_separated(fp, p, 0.05) for p in placed)
    )


def _copy_twins(bld, src, dx, r, xa, xb, D, door_y, cfg):
    """Copy the first room's furniture (free-standing or against a y wall) and its
    posters on the y walls, shifted by dx along x, where they fit in room r.
    Returns ([(box row, footprint)], poster intervals taken per wall)."""
    keep_out = _keep_out(cfg, r, xa, xb, door_y)
    shift = np.array([dx, 0.0, 0.0])
    got: list[tuple[np.ndarray, np.ndarray]] = []

    def copy(q0, q1):
        objs: dict[int, int] = {}
        for q in range(q0, q1):
            o = objs.setdefault(bld.obj[q], bld.new_object())
            bld.add(bld.p0[q] + shift, bld.eu[q], bld.ev[q], bld.mats[q], r, o)

    for box, (q0, q1, side) in src["boxes"]:
        if side in (1, 3):  # against an x wall: would stand in the open, back-less
            continue
        row = box.copy()
        row[0] += dx
        fp = _footprint(row[:2], row[2:4], row[4])
        if _fits(fp, row[:2], cfg, xa, xb, D, keep_out, [f for _, f in got]):
            copy(q0, q1)
            got.append((row, fp))
    taken: dict[int, list[tuple[float, float]]] = {}
    for q in range(*src["posters"]):
        p0, eu = bld.p0[q], bld.eu[q]
        if abs(eu[1]) > 1e-9 or abs(eu[2]) > 1e-9:
            continue  # on an x wall
        x0, x1 = sorted((p0[0] + dx, p0[0] + eu[0] + dx))
        if x0 < xa + 0.2 or x1 > xb - 0.2:
            continue
        k = 0 if p0[1] < D / 2 else 1  # wall 0 runs +x from xa, wall 1 -x from xb
        iv = (x0 - xa, x1 - xa) if k == 0 else (xb - x1, xb - x0)
        copy(q, q + 1)
        taken.setdefault(k, []).append((iv[0] - 0.05, iv[1] + 0.05))
    return got, taken


def _furnish(
    bld, cfg, rng, r, xa, xb, D, door_y, placed=None, spans=None
) -> list[np.ndarray]:
    """Non-overlapping cuboids, mostly against walls, off the centre and doorways.
    ``placed``: footprints already in the room (they count towards the number);
    ``spans`` collects (first quad, end quad, wall side or -1) per box."""
    keep_out = _keep_out(cfg, r, xa, xb, door_y)
    placed = list(placed or [])
    out = []
    n = int(rng.integers(cfg.furniture[0], cfg.furniture[1] + 1)) - len(placed)
    for _ in range(max(n, 0) * 30):
        if len(out) == n:
            break
        half = np.array([rng.uniform(0.2, 0.8), rng.uniform(0.15, 0.4)])
        h = float(
            rng.choice(
                [rng.uniform(0.3, 0.8), rng.uniform(0.7, 1.1), rng.uniform(1.2, 1.9)]
            )
        )
        against_wall = rng.random() < 0.8
        side = -1
        if against_wall:  # its -y face towards the wall
            side = int(rng.integers(4))
            jitter = rng.normal(0, np.radians(3))
            yaw = side * np.pi / 2 + jitter
            gap = 0.02 + half[1] + half[0] * abs(np.sin(jitter))
            if side == 0:
                c = (rng.uniform(xa + 0.9, xb - 0.9), gap)
            elif side == 1:
                c = (xb - gap, rng.uniform(0.9, D - 0.9))
            elif side == 2:
                c = (rng.uniform(xa + 0.9, xb - 0.9), D - gap)
            else:
                c = (xa + gap, rng.uniform(0.9, D - 0.9))
            c = np.array(c)
        else:
            yaw = rng.uniform(0, np.pi)
            c = np.array([rng.uniform(xa + 0.8, xb - 0.8), rng.uniform(0.8, D - 0.8)])
        fp = _footprint(c, half, yaw)
        if not _fits(fp, c, cfg, xa, xb, D, keep_out, placed):
            continue
        q_first = len(bld.p0)
        placed.append(fp)
        out.append(np.array([c[0], c[1], half[0], half[1], yaw]))
        bld.box(c, half, yaw, 0.0, h, r, cfg.plain_fraction, back=not against_wall)
        if rng.random() < 0.4:  # a small object on top
            sh = np.array(
                [
                    rng.uniform(0.05, min(0.2, half[0])),
                    rng.uniform(0.05, min(0.15, half[1])),
                ]
            )
            off = (half - sh) * rng.uniform(-0.8, 0.8, 2)
            ux = np.array([np.cos(yaw), np.sin(yaw)])
            uy = np.array([-np.sin(yaw), np.cos(yaw)])
            sc = c + off[0] * ux + off[1] * uy
            bld.box(
                sc,
                sh,
                yaw + rng.normal(0, 0.5),
                h,
                rng.uniform(0.08, 0.35),
                r,
                0.0,
                0.9,
            )
        if spans is not None:
            spans.append((q_first, len(bld.p0), side))
    return out


def _posters(bld, cfg, rng, r, room_walls, H, taken=None) -> int:
    """Photo quads 1 cm in front of the walls, not over doorways or each other
    (``taken``: intervals per wall already covered)."""
    taken = {k: list(v) for k, v in (taken or {}).items()}
    n = int(rng.integers(cfg.posters[0], cfg.posters[1] + 1))
    count = 0
    for _ in range(n * 20):
        if count == n:
            break
        k = int(rng.integers(4))
        org, along, length, normal, door = room_walls[k]
        w = rng.uniform(0.4, 1.2)
        h = float(np.clip(w * rng.uniform(0.6, 1.5), 0.3, 1.2))
        z0 = rng.uniform(0.9, max(0.9, H - 0.2 - h))
        if w > length - 0.4:
            continue
        s0 = rng.uniform(0.2, length - 0.2 - w)
        iv = (s0 - 0.05, s0 + w + 0.05)
        blocked = taken.get(k, [])
        if door is not None:
            sd = abs(door - org[1])
            blocked = [
                *blocked,
                (sd - cfg.door_width / 2 - 0.1, sd + cfg.door_width / 2 + 0.1),
            ]
        if any(iv[0] < b and a < iv[1] for a, b in blocked):
            continue
        taken.setdefault(k, []).append(iv)
        a = np.array([*along, 0.0])
        p0 = np.array([*org, z0]) + s0 * a + 0.01 * np.array([*normal, 0.0])
        bld.add(p0, w * a, h * UP, bld.maker.photo((w, h)), r, bld.new_object())
        count += 1
    return count


def _lights(cfg, rng, x_edges, D, H) -> Lights:
    pos, rgb, room = [], [], []
    for r in range(len(x_edges) - 1):
        for _ in range(cfg.lights):
            pos.append(
                [
                    rng.uniform(x_edges[r] + 0.8, x_edges[r + 1] - 0.8),
                    rng.uniform(0.8, D - 0.8),
                    H - 0.3,
                ]
            )
            warm = rng.uniform(-0.08, 0.08)
            rgb.append(np.array([1.0 + warm, 1.0, 1.0 - warm]) * rng.uniform(0.8, 1.2))
            room.append(r)
    return Lights(
        np.array(pos, np.float64),
        np.array(rgb, np.float32),
        np.array(room, np.int32),
        0.22,
    )
