"""TSDF + descriptor fusion in sparse voxel blocks, and the fused surface.

The official SplatLoc code fuses 256-D descriptors into a dense torch volume and clamps
them to [0, 255] (zeroing every negative component of a unit descriptor). Here:

- Space is cut into ``block_size``^3 voxel blocks, allocated on demand for the blocks
  the truncation band of a depth frame touches. A sorted array of packed block keys is
  the hash map (vectorised ``searchsorted`` lookups, no Python loop per block).
- Each block holds TSDF and weight per voxel. Descriptor and colour live in a second
  pool of *feature slots*, given only to voxels that were ever within the truncation
  band (|sdf| <= trunc), which is where the surface is. On the generated ``room``
  (60 keyframes, 128-D ALIKED) that is 260 MB, 6.0 MB per observed m^2, against
  ~855 MB with a descriptor in every block voxel and ~2.5 GB for a dense volume.
- Descriptors are a weighted running average, never clamped; they are re-normalised
  only where they are read (at surface points).

Voxel centres sit at integer multiples of ``voxel_size`` in world coordinates, so a
point's continuous voxel coordinate is simply ``p / voxel_size``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import invert_pose, is_rigid

_KEY_BITS = 21
_KEY_OFFSET = 1 << (_KEY_BITS - 1)
_KEY_MASK = (1 << _KEY_BITS) - 1


@dataclass(frozen=True)
class FusionConfig:
    """TSDF and feature-fusion parameters (defaults: SplatLoc's 2 cm, 2 voxels)."""

    voxel_size: float = 0.02
    """Voxel edge in metres."""
    trunc_voxels: float = 2.0
    """Truncation distance in voxels; voxels farther behind the surface are untouched
    and only voxels within it receive descriptors."""
    block_size: int = 8
    """Voxels per block edge; blocks are the unit of allocation."""
    max_depth: float = 8.0
    """Depth beyond this (metres) is ignored, like the far plane of a sensor."""
    chunk_blocks: int = 8
    """Blocks per edge of the padded region meshed at once by marching cubes."""

    def __post_init__(self) -> None:
        for name in ("voxel_size", "trunc_voxels", "max_depth"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"FusionConfig.{name} must be a positive number")
        for name in ("block_size", "chunk_blocks"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"FusionConfig.{name} must be a positive integer")

    @property
    def trunc(self) -> float:
        """Truncation distance in metres."""
        return self.trunc_voxels * self.voxel_size


@dataclass(frozen=True)
class Surface:
    """A triangle mesh of the fused zero level set with per-vertex attributes."""

    vertices: np.ndarray
    """(V, 3) float64 world coordinates."""
    faces: np.ndarray
    """(F, 3) int64 vertex indices; the winding's normal points to free space."""
    normals: np.ndarray
    """(V, 3) float32 unit normals, pointing to free space (towards the cameras)."""
    descriptors: np.ndarray
    """(V, D) float32 unit descriptors, trilinear in the feature volume."""
    colors: np.ndarray
    """(V, 3) uint8 RGB."""
    valid: np.ndarray
    """(V,) bool: False where no corner of the vertex's cell carries a descriptor."""

    @property
    def area(self) -> float:
        """Total triangle area in m^2."""
        return float(_face_areas(self.vertices, self.faces).sum())


@dataclass(frozen=True)
class SurfaceSamples:
    """Points drawn uniformly by area on the fused surface, for training the field."""

    points: np.ndarray
    """(N, 3) float64."""
    normals: np.ndarray
    """(N, 3) float32 unit normals (barycentric blend of the vertex normals)."""
    descriptors: np.ndarray
    """(N, D) float32 unit descriptors, trilinear in the feature volume at the point."""
    colors: np.ndarray
    """(N, 3) uint8 RGB."""


class FeatureVolume:
    """Sparse TSDF + descriptor volume: ``integrate`` frames, ``extract_surface``."""

    def __init__(self, descriptor_dim: int, config: FusionConfig | None = None):
        if not (isinstance(descriptor_dim, (int, np.integer)) and descriptor_dim >= 1):
            raise ValueError(
                f"descriptor_dim must be a positive integer, got {descriptor_dim!r}"
            )
        self.config = config or FusionConfig()
        self.descriptor_dim = int(descriptor_dim)
        nvox = self.config.block_size**3
        self._num_blocks = 0
        self._coords = np.zeros((0, 3), np.int32)
        self._tsdf = np.zeros((0, nvox), np.float32)
        self._weight = np.zeros((0, nvox), np.float32)
        self._slot = np.zeros((0, nvox), np.int32)
        self._keys_sorted = np.zeros(0, np.int64)
        self._ids_sorted = np.zeros(0, np.int64)
        self._num_slots = 0
        self._feat = np.zeros((0, self.descriptor_dim), np.float32)
        self._color = np.zeros((0, 3), np.float32)
        self._feat_weight = np.zeros(0, np.float32)
        self.frames_integrated = 0

    # ------------------------------------------------------------------ state

    @property
    def num_blocks(self) -> int:
        """Allocated voxel blocks."""
        return self._num_blocks

    @property
    def num_feature_slots(self) -> int:
        """Voxels that carry a descriptor (ever within the truncation band)."""
        return self._num_slots

    @property
    def memory_bytes(self) -> int:
        """Bytes of the used part of all arrays (capacity slack excluded)."""
        nvox = self.config.block_size**3
        per_block = nvox * (4 + 4 + 4) + 3 * 4 + 2 * 8
        per_slot = (self.descriptor_dim + 3 + 1) * 4
        return self._num_blocks * per_block + self._num_slots * per_slot

    # ------------------------------------------------------------ integration

    def integrate(
        self,
        depth: np.ndarray,
        T_wc: np.ndarray,
        camera: Camera,
        descriptors: np.ndarray,
        rgb: np.ndarray,
        weight: float = 1.0,
    ) -> None:
        """Fuse one RGB-D frame with its dense descriptor map.

        Args:
            depth: (H, W) float metres, 0 = invalid.
            T_wc: (4, 4) camera-to-world pose (OpenCV axes).
            camera: intrinsics; the arrays must have its size.
            descriptors: (H, W, D) float32 dense descriptor map (any scale).
            rgb: (H, W, 3) uint8.
            weight: observation weight of this frame (> 0) for all running averages.
        """
        depth, R_cw, t_cw, desc, rgb = self._check_frame(
            depth, T_wc, camera, descriptors, rgb, weight
        )
        cfg = self.config
        keys = _band_block_keys(
            depth,
            R_cw.T.copy(),
            -R_cw.T @ t_cw,
            camera.fx,
            camera.fy,
            camera.cx,
            camera.cy,
            cfg.voxel_size * cfg.block_size,
            cfg.trunc,
            cfg.voxel_size / 2,
            cfg.max_depth,
        )
        block_ids = self._allocate(np.unique(keys))
        if len(block_ids) == 0:
            self.frames_integrated += 1
            return
        pix = np.empty((len(block_ids), cfg.block_size**3), np.int32)
        _integrate_tsdf(
            block_ids,
            self._coords,
            self._tsdf,
            self._weight,
            depth,
            R_cw,
            t_cw,
            camera.fx,
            camera.fy,
            camera.cx,
            camera.cy,
            cfg.voxel_size,
            cfg.block_size,
            cfg.trunc,
            cfg.max_depth,
            float(weight),
            pix,
        )
        rows, lins = np.nonzero(pix >= 0)
        blocks = block_ids[rows]
        slots = self._slot[blocks, lins]
        new = slots < 0
        if np.any(new):
            fresh = self._new_slots(int(new.sum()))
            slots[new] = fresh
            self._slot[blocks[new], lins[new]] = fresh
        _integrate_features(
            slots.astype(np.int64),
            pix[rows, lins].astype(np.int64),
            desc.reshape(-1, self.descriptor_dim),
            rgb.reshape(-1, 3),
            self._feat,
            self._color,
            self._feat_weight,
            float(weight),
        )
        self.frames_integrated += 1

    def _check_frame(self, depth, T_wc, camera, descriptors, rgb, weight):
        if not isinstance(camera, Camera):
            raise ValueError(
                f"camera must be a splatloc_rt.camera.Camera, got {type(camera)}"
            )
        depth = np.ascontiguousarray(camera.check_depth(depth), dtype=np.float32)
        T = np.asarray(T_wc, dtype=np.float64)
        if not is_rigid(T, atol=1e-5):
            raise ValueError(
                "T_wc must be a finite rigid 4x4 camera-to-world transform "
                "(skip frames whose pose is invalid)"
            )
        T_cw = invert_pose(T)
        desc = np.asarray(descriptors)
        shape = (camera.height, camera.width, self.descriptor_dim)
        if desc.shape != shape:
            raise ValueError(
                f"descriptors must have shape {shape} (H, W, descriptor_dim), got "
                f"{desc.shape}; upsample the map to the image size"
            )
        if desc.dtype.kind != "f" or not np.all(np.isfinite(desc)):
            raise ValueError("descriptors must be a finite float array")
        desc = np.ascontiguousarray(desc, dtype=np.float32)
        rgb = camera.check_image(rgb, "rgb")
        if rgb.ndim != 3:
            raise ValueError(f"rgb must be HxWx3 uint8, got shape {rgb.shape}")
        if not (np.isfinite(weight) and weight > 0):
            raise ValueError(f"weight must be a positive finite number, got {weight}")
        return depth, T_cw[:3, :3].copy(), T_cw[:3, 3].copy(), desc, rgb

    def _lookup(self, keys: np.ndarray) -> np.ndarray:
        """Block index per packed key, -1 where the block is not allocated."""
        if len(self._keys_sorted) == 0:
            return np.full(keys.shape, -1, np.int64)
        pos = np.searchsorted(self._keys_sorted, keys)
        pos = np.minimum(pos, len(self._keys_sorted) - 1)
        found = self._keys_sorted[pos] == keys
        return np.where(found, self._ids_sorted[pos], -1)

    def _allocate(self, keys: np.ndarray) -> np.ndarray:
        """Block indices of unique ``keys``, allocating the missing blocks."""
        ids = self._lookup(keys)
        missing = keys[ids < 0]
        if len(missing):
            start = self._num_blocks
            n = start + len(missing)
            self._coords = _grow(self._coords, n)
            self._tsdf = _grow(self._tsdf, n, fill=1.0)
            self._weight = _grow(self._weight, n)
            self._slot = _grow(self._slot, n, fill=-1)
            self._coords[start:n] = _unpack_keys(missing)
            new_ids = np.arange(start, n, dtype=np.int64)
            ids[ids < 0] = new_ids
            all_keys = np.concatenate([self._keys_sorted, missing])
            all_ids = np.concatenate([self._ids_sorted, new_ids])
            order = np.argsort(all_keys, kind="stable")
            self._keys_sorted, self._ids_sorted = all_keys[order], all_ids[order]
            self._num_blocks = n
        return ids

    def _new_slots(self, count: int) -> np.ndarray:
        start = self._num_slots
        n = start + count
        self._feat = _grow(self._feat, n)
        self._color = _grow(self._color, n)
        self._feat_weight = _grow(self._feat_weight, n)
        self._num_slots = n
        return np.arange(start, n, dtype=np.int32)

    # ----------------------------------------------------------------- queries

    def voxel_values(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tsdf, weight) of the voxels whose centres are nearest to ``points``.

        Unallocated voxels read tsdf 1 and weight 0. The TSDF is in units of the
        truncation distance (sdf / trunc, clipped to at most 1).
        """
        g = np.rint(_as_points(points) / self.config.voxel_size).astype(np.int64)
        bid, lin = self._voxel_index(g)
        ok = bid >= 0
        tsdf = np.ones(len(g), np.float32)
        w = np.zeros(len(g), np.float32)
        tsdf[ok] = self._tsdf[bid[ok], lin[ok]]
        w[ok] = self._weight[bid[ok], lin[ok]]
        return tsdf, w

    def _voxel_index(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(block index or -1, linear voxel index in block) of integer voxels."""
        bs = self.config.block_size
        b = np.floor_divide(g, bs)
        loc = g - b * bs
        lin = (loc[:, 0] * bs + loc[:, 1]) * bs + loc[:, 2]
        return self._lookup(_pack_keys(b)), lin

    def interpolate(
        self, points: np.ndarray, chunk: int = 65536
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Trilinear descriptors and colours at ``points`` (N, 3).

        Corners without a descriptor are left out and the weights renormalised.
        Returns (descriptors (N, D) float32 unit, colors (N, 3) uint8, valid (N,)).
        """
        p = _as_points(points)
        D = self.descriptor_dim
        desc = np.zeros((len(p), D), np.float32)
        col = np.zeros((len(p), 3), np.float32)
        wsum = np.zeros(len(p), np.float64)
        for s in range(0, len(p), chunk):
            g = p[s : s + chunk] / self.config.voxel_size
            base = np.floor(g).astype(np.int64)
            f = g - base
            for corner in range(8):
                off = np.array([(corner >> 2) & 1, (corner >> 1) & 1, corner & 1])
                w = np.prod(np.where(off == 1, f, 1.0 - f), axis=1)
                bid, lin = self._voxel_index(base + off)
                slot = np.full(len(g), -1, np.int64)
                ok = bid >= 0
                slot[ok] = self._slot[bid[ok], lin[ok]]
                ok = (slot >= 0) & (w > 0)
                if not np.any(ok):
                    continue
                rows = np.flatnonzero(ok) + s
                wk = w[ok].astype(np.float32)[:, None]
                desc[rows] += wk * self._feat[slot[ok]]
                col[rows] += wk * self._color[slot[ok]]
                wsum[rows] += w[ok]
        valid = wsum > 1e-9
        norm = np.linalg.norm(desc, axis=1)
        valid &= norm > 1e-12
        desc[valid] /= norm[valid, None]
        desc[~valid] = 0.0
        col[valid] /= wsum[valid, None].astype(np.float32)
        colors = np.clip(np.rint(col), 0, 255).astype(np.uint8)
        return desc, colors, valid

    # ---------------------------------------------------------------- surface

    def extract_surface(self) -> Surface:
        """Marching cubes on the TSDF, region by region with a one-voxel overlap.

        Each region of ``chunk_blocks``^3 blocks is meshed together with the first
        voxel layer of its +x/+y/+z neighbours, so every cell belongs to exactly one
        region; the duplicated vertices on region faces are then welded, giving one
        seamless mesh. Faces in cells with an unobserved corner are dropped.
        """
        cfg = self.config
        bs, C = cfg.block_size, cfg.chunk_blocks
        if self._num_blocks == 0:
            raise ValueError("the volume is empty: integrate frames before meshing")
        coords = self._coords[: self._num_blocks].astype(np.int64)
        chunks = np.unique(np.floor_divide(coords, C), axis=0)
        span = np.arange(C + 1)
        grid = np.stack(np.meshgrid(span, span, span, indexing="ij"), -1).reshape(-1, 3)
        n = C * bs + 1
        verts, faces, count = [], [], 0
        for chunk in chunks:
            ids = self._lookup(_pack_keys(chunk * C + grid))
            tsdf = np.ones((len(ids), bs**3), np.float32)
            seen = np.zeros((len(ids), bs**3), bool)
            ok = ids >= 0
            tsdf[ok] = self._tsdf[ids[ok]]
            seen[ok] = self._weight[ids[ok]] > 0
            tsdf = _stitch(tsdf, C + 1, bs)[:n, :n, :n]
            seen = _stitch(seen, C + 1, bs)[:n, :n, :n]
            if not np.any(seen & (tsdf < 0)):
                continue
            v, f, _, _ = marching_cubes(tsdf, 0.0, allow_degenerate=False)
            cell = np.floor(v[f].mean(axis=1)).astype(np.int64)
            cell = np.clip(cell, 0, n - 2)
            keep = _cell_seen(seen)[cell[:, 0], cell[:, 1], cell[:, 2]]
            if not np.any(keep):
                continue
            verts.append(v.astype(np.float64) + chunk * C * bs)
            faces.append(f[keep].astype(np.int64) + count)
            count += len(v)
        if not faces:
            raise ValueError("no surface found: no observed zero crossing of the TSDF")
        vertices, faces_all = _weld(np.concatenate(verts), np.concatenate(faces))
        vertices *= cfg.voxel_size
        normals = _vertex_normals(vertices, faces_all)
        desc, colors, valid = self.interpolate(vertices)
        return Surface(vertices, faces_all, normals, desc, colors, valid)

    def sample_surface(
        self, n: int, rng: np.random.Generator, surface: Surface | None = None
    ) -> SurfaceSamples:
        """``n`` points uniform by area on the surface, with interpolated attributes.

        Only faces whose three vertices carry a descriptor are sampled, so every
        sample has one. Pass ``surface`` to reuse an extracted mesh.
        """
        if not (isinstance(n, (int, np.integer)) and n >= 1):
            raise ValueError(f"n must be a positive integer, got {n!r}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError("rng must be a numpy Generator (np.random.default_rng)")
        surf = surface if surface is not None else self.extract_surface()
        faces = surf.faces[np.all(surf.valid[surf.faces], axis=1)]
        area = _face_areas(surf.vertices, faces)
        if len(faces) == 0 or area.sum() <= 0:
            raise ValueError("the surface has no faces with descriptors to sample")
        pick = rng.choice(len(faces), size=n, p=area / area.sum())
        r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
        bary = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
        tri = faces[pick]
        points = np.einsum("nk,nkd->nd", bary, surf.vertices[tri])
        normals = np.einsum("nk,nkd->nd", bary, surf.normals[tri].astype(np.float64))
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        desc, colors, valid = self.interpolate(points)
        if not np.all(valid):  # a sample can only lose all corners by round-off
            desc[~valid] = surf.descriptors[tri[~valid, 0]]
        return SurfaceSamples(points, normals.astype(np.float32), desc, colors)


# ------------------------------------------------------------------ helpers


def _as_points(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
        raise ValueError(f"points must be a finite (N, 3) array, got shape {p.shape}")
    return p


def _grow(a: np.ndarray, n: int, fill: float = 0) -> np.ndarray:
    """``a`` with room for at least ``n`` rows (capacity doubles; new rows = fill)."""
    if n <= len(a):
        return a
    out = np.full((max(n, 2 * len(a), 64), *a.shape[1:]), fill, dtype=a.dtype)
    out[: len(a)] = a
    return out


def _pack_keys(b: np.ndarray) -> np.ndarray:
    """Integer block coordinates (N, 3) -> one int64 key each (21 bits per axis)."""
    b = np.asarray(b, np.int64) + _KEY_OFFSET
    return (b[:, 0] << (2 * _KEY_BITS)) | (b[:, 1] << _KEY_BITS) | b[:, 2]


def _unpack_keys(k: np.ndarray) -> np.ndarray:
    b = np.stack(
        [k >> (2 * _KEY_BITS), (k >> _KEY_BITS) & _KEY_MASK, k & _KEY_MASK], axis=1
    )
    return (b - _KEY_OFFSET).astype(np.int32)


def _stitch(blocks: np.ndarray, m: int, bs: int) -> np.ndarray:
    """(m^3, bs^3) block rows in x-major order -> one (m*bs)^3 dense array."""
    a = blocks.reshape(m, m, m, bs, bs, bs).transpose(0, 3, 1, 4, 2, 5)
    return a.reshape(m * bs, m * bs, m * bs)


def _cell_seen(seen: np.ndarray) -> np.ndarray:
    """Cells (n-1)^3 whose eight corner voxels were all observed."""
    out = np.ones(tuple(s - 1 for s in seen.shape), bool)
    for c in range(8):
        i, j, k = (c >> 2) & 1, (c >> 1) & 1, c & 1
        out &= seen[i : i + out.shape[0], j : j + out.shape[1], k : k + out.shape[2]]
    return out


def _weld(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge coincident vertices (region seams), drop unused ones and degenerate
    faces. Coordinates are in voxel units; seam duplicates differ by float32
    round-off (~1e-5), far below the 1e-3 merge distance."""
    used = np.unique(faces)
    vertices = vertices[used]
    faces = np.searchsorted(used, faces)
    pairs = cKDTree(vertices).query_pairs(1e-3, output_type="ndarray")
    if len(pairs):
        n = len(vertices)
        graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), (n, n))
        _, label = connected_components(graph, directed=False)
        first = np.full(label.max() + 1, n, np.int64)
        np.minimum.at(first, label, np.arange(n))
        keep = np.unique(first)
        remap = np.searchsorted(keep, first[label])
        vertices, faces = vertices[keep], remap[faces]
    ok = (
        (faces[:, 0] != faces[:, 1])
        & (faces[:, 1] != faces[:, 2])
        & (faces[:, 0] != faces[:, 2])
    )
    return vertices, faces[ok]


def _face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    v = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals from the face winding (towards positive TSDF)."""
    v = vertices[faces]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    n = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    return n.astype(np.float32)


# ------------------------------------------------------------------ kernels


@nb.njit(cache=True, parallel=True)
def _band_block_keys(
    depth, R_wc, t_wc, fx, fy, cx, cy, block_m, trunc, step, max_depth
):  # pragma: no cover - numba
    """Packed keys of the blocks met by each valid pixel's ray inside the band
    z in [d - trunc, d + trunc] (sampled every ``step`` metres; repeats across
    pixels are left to ``np.unique``).

    A voxel centre lies >= half a voxel inside its block and within half a pixel
    footprint of a ray, so steps of half a voxel cannot skip a block a band voxel
    needs (footprints up to ~8 mm, i.e. depth <= ~5 m at fx = 600).
    """
    H, W = depth.shape
    ns = int(np.floor(2 * trunc / step)) + 1
    keys = np.full((H * W, ns), -1, np.int64)
    for p in nb.prange(H * W):
        v, u = p // W, p % W
        d = depth[v, u]
        if d <= 0 or d > max_depth:
            continue
        rx, ry = (u - cx) / fx, (v - cy) / fy
        prev = np.int64(-1)
        for s in range(ns):
            z = d - trunc + s * step
            if z <= 0:
                continue
            xc, yc = rx * z, ry * z
            key = np.int64(0)
            for a in range(3):
                w = R_wc[a, 0] * xc + R_wc[a, 1] * yc + R_wc[a, 2] * z + t_wc[a]
                b = np.int64(np.floor(w / block_m)) + _KEY_OFFSET
                key = (key << _KEY_BITS) | b
            if key != prev:  # consecutive samples mostly share a block
                keys[p, s] = key
                prev = key
    flat = keys.ravel()
    return flat[flat >= 0]


@nb.njit(cache=True, parallel=True)
def _integrate_tsdf(
    block_ids,
    coords,
    tsdf,
    weight,
    depth,
    R_cw,
    t_cw,
    fx,
    fy,
    cx,
    cy,
    voxel,
    bs,
    trunc,
    max_depth,
    w_obs,
    pix_out,
):  # pragma: no cover - numba
    """Update TSDF/weight of every voxel of the listed blocks (projective, nearest
    pixel, planar sdf = depth - z like KinectFusion/Open3D). ``pix_out`` gets the
    flat pixel index for voxels within the band (they take a descriptor), else -1."""
    H, W = depth.shape
    nvox = bs * bs * bs
    for m in nb.prange(block_ids.shape[0]):
        b = block_ids[m]
        for lin in range(nvox):
            pix_out[m, lin] = -1
            px = (coords[b, 0] * bs + lin // (bs * bs)) * voxel
            py = (coords[b, 1] * bs + (lin // bs) % bs) * voxel
            pz = (coords[b, 2] * bs + lin % bs) * voxel
            z = R_cw[2, 0] * px + R_cw[2, 1] * py + R_cw[2, 2] * pz + t_cw[2]
            if z <= 1e-6:
                continue
            x = R_cw[0, 0] * px + R_cw[0, 1] * py + R_cw[0, 2] * pz + t_cw[0]
            y = R_cw[1, 0] * px + R_cw[1, 1] * py + R_cw[1, 2] * pz + t_cw[1]
            u = int(np.floor(fx * x / z + cx + 0.5))
            v = int(np.floor(fy * y / z + cy + 0.5))
            if u < 0 or u >= W or v < 0 or v >= H:
                continue
            d = depth[v, u]
            if d <= 0 or d > max_depth:
                continue
            sdf = d - z
            if sdf < -trunc:
                continue
            obs = min(1.0, sdf / trunc)
            w0 = weight[b, lin]
            tsdf[b, lin] = (tsdf[b, lin] * w0 + obs * w_obs) / (w0 + w_obs)
            weight[b, lin] = w0 + w_obs
            if sdf <= trunc:
                pix_out[m, lin] = v * W + u


@nb.njit(cache=True, parallel=True)
def _integrate_features(
    slots, pix, desc, rgb, feat, color, feat_weight, w_obs
):  # pragma: no cover - numba
    """Weighted running mean of descriptor and colour per slot (each slot at most
    once per frame, so the parallel loop has no races). No clamping."""
    D = feat.shape[1]
    for i in nb.prange(slots.shape[0]):
        s, p = slots[i], pix[i]
        w0 = feat_weight[s]
        a = w_obs / (w0 + w_obs)
        for k in range(D):
            feat[s, k] += (desc[p, k] - feat[s, k]) * a
        for k in range(3):
            color[s, k] += (rgb[p, k] - color[s, k]) * a
        feat_weight[s] = w0 + w_obs
