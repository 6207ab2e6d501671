"""Binned numba ray caster over textured planar quads.

A scene is a few hundred rectangles (walls, floor, doors, box faces, posters), so a ray
meets each candidate exactly: depth is the ray-plane distance, with no mesh or
rasterisation error. Each quad is binned into the image tiles its near-clipped
projection covers, so a pixel tests only the few quads of its tile. Rows run in
parallel (``prange``); every pixel writes only its own outputs, so there are no races.

Quad array layout, ``quads`` float64 (Q, 6, 3): origin ``p0``, edges ``e_u``, ``e_v``
(orthogonal; the rectangle is ``p0 + a e_u + b e_v`` for a, b in [0, 1]), unit normal,
and the dual edges ``e_u / |e_u|^2``, ``e_v / |e_v|^2`` that turn a hit point into
(a, b) with one dot product each.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from splatloc_rt.camera import Camera

TILE = 16
"""Tile edge in pixels for binning."""
NEAR = 0.01
"""Near plane in metres; hits closer than this are ignored."""


@dataclass(frozen=True)
class Materials:
    """Per-quad appearance: up to two texture layers blended, a tint, a room."""

    source: np.ndarray
    """int32 (Q, 2): texture index per layer, -1 = none (plain colour = tint)."""
    uv_to_px: np.ndarray
    """float64 (Q, 2, 2, 3): per layer, affine map (a, b, 1) -> texel (x, y)."""
    mix: np.ndarray
    """float32 (Q,): weight of layer 2 (0 = layer 1 only)."""
    tint: np.ndarray
    """float32 (Q, 3): linear RGB multiplier (the albedo of plain surfaces)."""
    room: np.ndarray
    """int32 (Q,): room the surface faces; only that room's lights shine on it."""


@dataclass(frozen=True)
class Atlas:
    """All texture images, linear RGB float32, concatenated into one flat array."""

    texels: np.ndarray
    """float32 (P, 3)."""
    offset: np.ndarray
    """int64 (S,): first texel of each image."""
    width: np.ndarray
    """int64 (S,)."""
    height: np.ndarray
    """int64 (S,)."""


@dataclass(frozen=True)
class Lights:
    """Point lights (Lambert, falloff 1 / (1 + 0.1 d^2)) plus ambient."""

    position: np.ndarray
    """float64 (L, 3) world positions."""
    rgb: np.ndarray
    """float32 (L, 3) linear intensities."""
    room: np.ndarray
    """int32 (L,): room each light is in (no light passes through walls)."""
    ambient: float
    """Ambient term added to every surface."""


@dataclass(frozen=True)
class Hits:
    """What one cast returns, at pixel centres unless noted."""

    radiance: np.ndarray | None
    """float32 (H, W, 3) linear radiance (supersampled if asked); None if not shaded."""
    depth: np.ndarray
    """float32 (H, W) planar z in metres, 0 = no hit."""
    quad: np.ndarray
    """int32 (H, W) index of the quad hit, -1 = none."""
    cos_incidence: np.ndarray
    """float32 (H, W) |cos| between the ray and the surface normal."""


def quad_corners(quads: np.ndarray) -> np.ndarray:
    """(Q, 4, 3) corners p0, p0 + e_u, p0 + e_u + e_v, p0 + e_v."""
    p0, eu, ev = quads[:, 0], quads[:, 1], quads[:, 2]
    return np.stack([p0, p0 + eu, p0 + eu + ev, p0 + ev], axis=1)


def make_quads(p0: np.ndarray, e_u: np.ndarray, e_v: np.ndarray) -> np.ndarray:
    """Pack rectangles (origins, edges: (N, 3) each) into the (N, 6, 3) layout; the
    edges must be orthogonal."""
    p0, e_u, e_v = (np.atleast_2d(np.asarray(x, np.float64)) for x in (p0, e_u, e_v))
    lu = np.einsum("ij,ij->i", e_u, e_u)
    lv = np.einsum("ij,ij->i", e_v, e_v)
    if np.any(lu <= 0) or np.any(lv <= 0):
        raise ValueError("make_quads: quad edges must be non-zero")
    if np.any(np.abs(np.einsum("ij,ij->i", e_u, e_v)) > 1e-9 * np.sqrt(lu * lv)):
        raise ValueError("make_quads: quad edges e_u and e_v must be orthogonal")
    n = np.cross(e_u, e_v)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return np.stack([p0, e_u, e_v, n, e_u / lu[:, None], e_v / lv[:, None]], axis=1)


@njit(cache=True)
def _bin_quads(corners, R_cw, t_cw, fx, fy, cx, cy, width, height, margin):
    """Tile lists (CSR: start (T+1,), items) of quads whose clipped projection, grown
    by ``margin`` pixels, overlaps each tile."""
    nq = corners.shape[0]
    tw = (width + TILE - 1) // TILE
    th = (height + TILE - 1) // TILE
    box = np.full((nq, 4), -1, np.int64)  # tile x0, x1, y0, y1 (inclusive)
    cam = np.empty((4, 3))
    poly = np.empty((8, 3))
    for q in range(nq):
        for k in range(4):
            for r in range(3):
                cam[k, r] = (
                    R_cw[r, 0] * corners[q, k, 0]
                    + R_cw[r, 1] * corners[q, k, 1]
                    + R_cw[r, 2] * corners[q, k, 2]
                    + t_cw[r]
                )
        # Sutherland-Hodgman against z >= NEAR.
        m = 0
        for k in range(4):
            a = cam[k]
            b = cam[(k + 1) % 4]
            ina = a[2] >= NEAR
            inb = b[2] >= NEAR
            if ina:
                poly[m] = a
                m += 1
            if ina != inb:
                s = (NEAR - a[2]) / (b[2] - a[2])
                poly[m] = a + s * (b - a)
                m += 1
        if m == 0:
            continue
        umin = vmin = 1e30
        umax = vmax = -1e30
        for k in range(m):
            u = fx * poly[k, 0] / poly[k, 2] + cx
            v = fy * poly[k, 1] / poly[k, 2] + cy
            umin = min(umin, u)
            umax = max(umax, u)
            vmin = min(vmin, v)
            vmax = max(vmax, v)
        umin -= margin
        vmin -= margin
        umax += margin
        vmax += margin
        if umax < -0.5 or vmax < -0.5 or umin > width - 0.5 or vmin > height - 0.5:
            continue
        x0 = max(0, int(np.floor(max(umin, 0.0) / TILE)))
        x1 = min(tw - 1, int(np.floor(min(umax, width - 1.0) / TILE)))
        y0 = max(0, int(np.floor(max(vmin, 0.0) / TILE)))
        y1 = min(th - 1, int(np.floor(min(vmax, height - 1.0) / TILE)))
        box[q, 0], box[q, 1], box[q, 2], box[q, 3] = x0, x1, y0, y1
    count = np.zeros(tw * th + 1, np.int64)
    for q in range(nq):
        if box[q, 0] < 0:
            continue
        for ty in range(box[q, 2], box[q, 3] + 1):
            for tx in range(box[q, 0], box[q, 1] + 1):
                count[ty * tw + tx + 1] += 1
    start = np.cumsum(count)
    items = np.empty(start[-1], np.int64)
    fill = start[:-1].copy()
    for q in range(nq):
        if box[q, 0] < 0:
            continue
        for ty in range(box[q, 2], box[q, 3] + 1):
            for tx in range(box[q, 0], box[q, 1] + 1):
                t = ty * tw + tx
                items[fill[t]] = q
                fill[t] += 1
    return start, items


@njit(cache=True, inline="always")
def _nearest(quads, items, lo, hi, ox, oy, oz, dx, dy, dz):
    """Closest quad along the ray among items[lo:hi]: (t, q, a, b); q = -1 if none."""
    best = 1e30
    bq = -1
    ba = 0.0
    bb = 0.0
    for k in range(lo, hi):
        q = items[k]
        nx, ny, nz = quads[q, 3, 0], quads[q, 3, 1], quads[q, 3, 2]
        den = nx * dx + ny * dy + nz * dz
        if abs(den) < 1e-12:
            continue
        px = quads[q, 0, 0] - ox
        py = quads[q, 0, 1] - oy
        pz = quads[q, 0, 2] - oz
        t = (nx * px + ny * py + nz * pz) / den
        if t <= NEAR or t >= best:
            continue
        hx = t * dx - px
        hy = t * dy - py
        hz = t * dz - pz
        a = hx * quads[q, 4, 0] + hy * quads[q, 4, 1] + hz * quads[q, 4, 2]
        if a < 0.0 or a > 1.0:
            continue
        b = hx * quads[q, 5, 0] + hy * quads[q, 5, 1] + hz * quads[q, 5, 2]
        if b < 0.0 or b > 1.0:
            continue
        best = t
        bq = q
        ba = a
        bb = b
    return best, bq, ba, bb


@njit(cache=True, fastmath=True, inline="always")
def _bilinear_add(texels, off, w, h, x, y, wgt, out):
    """out += wgt * bilinear texel at (x, y), wrapping around (tileable textures)."""
    x -= 0.5
    y -= 0.5
    fx0 = np.floor(x)
    fy0 = np.floor(y)
    wx = x - fx0
    wy = y - fy0
    x0 = int(fx0) % w
    y0 = int(fy0) % h
    x1 = x0 + 1 if x0 + 1 < w else 0
    y1 = y0 + 1 if y0 + 1 < h else 0
    i00 = off + y0 * w + x0
    i01 = off + y0 * w + x1
    i10 = off + y1 * w + x0
    i11 = off + y1 * w + x1
    w00 = wgt * (1 - wx) * (1 - wy)
    w01 = wgt * wx * (1 - wy)
    w10 = wgt * (1 - wx) * wy
    w11 = wgt * wx * wy
    for c in range(3):
        out[c] += (
            w00 * texels[i00, c]
            + w01 * texels[i01, c]
            + w10 * texels[i10, c]
            + w11 * texels[i11, c]
        )


@njit(cache=True, fastmath=True, inline="always")
def _shade(
    q, a, b, t, ox, oy, oz, dx, dy, dz, quads, source, uv_to_px, mix, tint, room,
    texels, toff, tw, th, lpos, lrgb, lroom, ambient, out,
):  # fmt: skip
    """Linear radiance of a hit into out[0:3]."""
    for c in range(3):
        out[c] = 0.0
    for layer in range(2):
        s = source[q, layer]
        wgt = 1.0 - mix[q] if layer == 0 else mix[q]
        if s < 0 or wgt <= 0.0:
            continue
        m = uv_to_px[q, layer]
        x = m[0, 0] * a + m[0, 1] * b + m[0, 2]
        y = m[1, 0] * a + m[1, 1] * b + m[1, 2]
        _bilinear_add(texels, toff[s], tw[s], th[s], x, y, wgt, out)
    if source[q, 0] < 0:
        for c in range(3):
            out[c] = 1.0
    # Two-sided Lambert: the normal faces the viewer.
    nx, ny, nz = quads[q, 3, 0], quads[q, 3, 1], quads[q, 3, 2]
    if nx * dx + ny * dy + nz * dz > 0:
        nx, ny, nz = -nx, -ny, -nz
    hx = ox + t * dx
    hy = oy + t * dy
    hz = oz + t * dz
    e0 = e1 = e2 = ambient
    for li in range(lpos.shape[0]):
        if lroom[li] != room[q]:
            continue
        lx = lpos[li, 0] - hx
        ly = lpos[li, 1] - hy
        lz = lpos[li, 2] - hz
        d2 = lx * lx + ly * ly + lz * lz
        cos = (nx * lx + ny * ly + nz * lz) / np.sqrt(d2)
        if cos <= 0:
            continue
        g = cos / (1.0 + 0.1 * d2)
        e0 += g * lrgb[li, 0]
        e1 += g * lrgb[li, 1]
        e2 += g * lrgb[li, 2]
    out[0] *= e0 * tint[q, 0]
    out[1] *= e1 * tint[q, 1]
    out[2] *= e2 * tint[q, 2]


@njit(cache=True, parallel=True, fastmath=True)
def _render(
    quads, start, items, R_wc, centre, fx, fy, cx, cy, width, height, shade, ss,
    source, uv_to_px, mix, tint, room, texels, toff, tw, th, lpos, lrgb, lroom,
    ambient,
):  # fmt: skip
    tiles_x = (width + TILE - 1) // TILE
    depth = np.zeros((height, width), np.float32)
    qid = np.full((height, width), -1, np.int32)
    cosi = np.zeros((height, width), np.float32)
    rad = np.zeros((height if shade else 1, width if shade else 1, 3), np.float32)
    ox, oy, oz = centre[0], centre[1], centre[2]
    nsub = ss * ss
    for v in prange(height):
        col = np.empty(3)
        for u in range(width):
            tile = (v // TILE) * tiles_x + u // TILE
            lo, hi = start[tile], start[tile + 1]
            xc = (u - cx) / fx
            yc = (v - cy) / fy
            dx = R_wc[0, 0] * xc + R_wc[0, 1] * yc + R_wc[0, 2]
            dy = R_wc[1, 0] * xc + R_wc[1, 1] * yc + R_wc[1, 2]
            dz = R_wc[2, 0] * xc + R_wc[2, 1] * yc + R_wc[2, 2]
            t, q, a, b = _nearest(quads, items, lo, hi, ox, oy, oz, dx, dy, dz)
            if q >= 0:
                # The camera-frame ray has z = 1, so t is the planar depth.
                depth[v, u] = t
                qid[v, u] = q
                nd = quads[q, 3, 0] * dx + quads[q, 3, 1] * dy + quads[q, 3, 2] * dz
                cosi[v, u] = abs(nd) / np.sqrt(dx * dx + dy * dy + dz * dz)
            if not shade:
                continue
            acc0 = acc1 = acc2 = 0.0
            for k in range(nsub):
                if ss > 1:
                    su = u + ((k % ss) + 0.5) / ss - 0.5
                    sv = v + ((k // ss) + 0.5) / ss - 0.5
                    xs = (su - cx) / fx
                    ys = (sv - cy) / fy
                    sdx = R_wc[0, 0] * xs + R_wc[0, 1] * ys + R_wc[0, 2]
                    sdy = R_wc[1, 0] * xs + R_wc[1, 1] * ys + R_wc[1, 2]
                    sdz = R_wc[2, 0] * xs + R_wc[2, 1] * ys + R_wc[2, 2]
                    st, sq, sa, sb = _nearest(
                        quads, items, lo, hi, ox, oy, oz, sdx, sdy, sdz
                    )
                else:
                    sdx, sdy, sdz, st, sq, sa, sb = dx, dy, dz, t, q, a, b
                if sq < 0:
                    continue
                _shade(
                    sq, sa, sb, st, ox, oy, oz, sdx, sdy, sdz, quads, source,
                    uv_to_px, mix, tint, room, texels, toff, tw, th, lpos, lrgb,
                    lroom, ambient, col,
                )  # fmt: skip
                acc0 += col[0]
                acc1 += col[1]
                acc2 += col[2]
            rad[v, u, 0] = acc0 / nsub
            rad[v, u, 1] = acc1 / nsub
            rad[v, u, 2] = acc2 / nsub
    return rad, depth, qid, cosi


@njit(cache=True, parallel=True)
def _shadowed(quads, start, items, qid, depth, R_wc, centre, baseline, fx, fy, cx, cy):
    """True where the segment from the projector (camera + baseline along camera x) to
    the surface point is blocked, or the point is outside the projector's view."""
    height, width = depth.shape
    tiles_x = (width + TILE - 1) // TILE
    out = np.zeros((height, width), np.bool_)
    px = centre[0] + baseline * R_wc[0, 0]
    py = centre[1] + baseline * R_wc[1, 0]
    pz = centre[2] + baseline * R_wc[2, 0]
    for v in prange(height):
        for u in range(width):
            z = depth[v, u]
            if z <= 0:
                continue
            xc = (u - cx) / fx * z
            yc = (v - cy) / fy * z
            wx = centre[0] + R_wc[0, 0] * xc + R_wc[0, 1] * yc + R_wc[0, 2] * z
            wy = centre[1] + R_wc[1, 0] * xc + R_wc[1, 1] * yc + R_wc[1, 2] * z
            wz = centre[2] + R_wc[2, 0] * xc + R_wc[2, 1] * yc + R_wc[2, 2] * z
            up = fx * (xc - baseline) / z + cx
            if up < 0.0 or up > width - 1.0:
                out[v, u] = True
                continue
            tile = (v // TILE) * tiles_x + int(up) // TILE
            dx, dy, dz = wx - px, wy - py, wz - pz
            t, q, _, _ = _nearest(
                quads, items, start[tile], start[tile + 1], px, py, pz, dx, dy, dz
            )
            # t is in units of the segment length; the surface itself is at t = 1.
            if q >= 0 and q != qid[v, u] and t < 1.0 - 1e-4:
                out[v, u] = True
    return out


def _world_to_cam(T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    R_wc = np.ascontiguousarray(T_wc[:3, :3], dtype=np.float64)
    centre = np.ascontiguousarray(T_wc[:3, 3], dtype=np.float64)
    return R_wc.T.copy(), -R_wc.T @ centre


def cast(
    quads: np.ndarray,
    camera: Camera,
    T_wc: np.ndarray,
    *,
    materials: Materials | None = None,
    atlas: Atlas | None = None,
    lights: Lights | None = None,
    supersample: int = 1,
) -> Hits:
    """Cast one ray per pixel centre from an OpenCV camera at ``T_wc``.

    With ``materials``, ``atlas`` and ``lights`` it also shades, averaging
    ``supersample`` x ``supersample`` sub-pixel rays for colour (depth, quad id and
    incidence stay exact at the pixel centre).
    """
    T_wc = np.asarray(T_wc, dtype=np.float64)
    if T_wc.shape != (4, 4) or not np.all(np.isfinite(T_wc)):
        raise ValueError(f"T_wc must be a finite 4x4 pose, got shape {T_wc.shape}")
    if quads.ndim != 3 or quads.shape[1:] != (6, 3):
        raise ValueError(f"quads must be (Q, 6, 3) from make_quads, got {quads.shape}")
    if supersample not in (1, 2, 3, 4):
        raise ValueError(f"supersample must be 1..4, got {supersample}")
    shade = materials is not None and atlas is not None and lights is not None
    if not shade and (materials, atlas, lights) != (None, None, None):
        raise ValueError("cast: pass materials, atlas and lights together to shade")
    R_cw, t_cw = _world_to_cam(T_wc)
    c = camera
    start, items = _bin_quads(
        quad_corners(quads), R_cw, t_cw, c.fx, c.fy, c.cx, c.cy, c.width, c.height, 1.0
    )
    if shade:
        m, a, li = materials, atlas, lights
        extra = (
            m.source, m.uv_to_px, m.mix, m.tint, m.room, a.texels, a.offset, a.width,
            a.height, li.position, li.rgb, li.room, float(li.ambient),
        )  # fmt: skip
    else:
        z2, z3 = np.zeros((0, 2), np.int32), np.zeros((0, 3), np.float32)
        extra = (
            z2, np.zeros((0, 2, 2, 3)), np.zeros(0, np.float32), z3,
            np.zeros(0, np.int32), z3, np.zeros(0, np.int64), np.zeros(0, np.int64),
            np.zeros(0, np.int64), np.zeros((0, 3)), z3, np.zeros(0, np.int32), 0.0,
        )  # fmt: skip
    rad, depth, qid, cosi = _render(
        quads, start, items, T_wc[:3, :3].copy(), T_wc[:3, 3].copy(), c.fx, c.fy,
        c.cx, c.cy, c.width, c.height, shade, supersample, *extra,
    )  # fmt: skip
    return Hits(rad if shade else None, depth, qid, cosi)


def projector_shadow(
    quads: np.ndarray, camera: Camera, T_wc: np.ndarray, hits: Hits, baseline: float
) -> np.ndarray:
    """bool (H, W): pixels a structured-light projector ``baseline`` metres along the
    camera's +x axis cannot illuminate (occluded, or outside its field of view)."""
    T_wc = np.asarray(T_wc, dtype=np.float64)
    R_wc = T_wc[:3, :3].copy()
    T_wp = T_wc.copy()
    T_wp[:3, 3] = T_wc[:3, 3] + baseline * R_wc[:, 0]
    R_cw, t_cw = _world_to_cam(T_wp)
    c = camera
    start, items = _bin_quads(
        quad_corners(quads), R_cw, t_cw, c.fx, c.fy, c.cx, c.cy, c.width, c.height, 1.0
    )
    return _shadowed(
        quads, start, items, hits.quad, hits.depth, R_wc, T_wc[:3, 3].copy(),
        float(baseline), c.fx, c.fy, c.cx, c.cy,
    )  # fmt: skip
