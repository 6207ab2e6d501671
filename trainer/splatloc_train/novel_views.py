"""Landmark descriptors from views the mapping never took (on by default).

ALIKED is neither viewpoint- nor scale-invariant, and the fused descriptor of a
landmark is the mean over the keyframes' own viewpoints: a query 30-45 degrees off
every keyframe matches it poorly. Each keyframe's RGB-D can therefore be re-rendered
from virtual cameras orbiting the point it looks at (``NOVEL_VIEW_YAWS``: 35 degrees
to either side) and from cameras closer to it (``CLOSE_UPS``: twice as close
straight on, 1.7x as close 30 degrees to either side), ALIKED runs on
those renders, and the descriptors sampled at the landmarks each render sees are
merged into the landmark's descriptor (orbits) or kept beside it (close-ups: the map's
``view_descriptors``, matched by the more similar) — a view-synthesis use of the map
that the SplatLoc paper does not make.

On by default (:class:`NovelViewConfig`; ``splatloc-train --no-novel-views``
turns it off): on the room and apartment viewpoint splits 270 -> 282 of 375 frames
right, wrong poses 4 -> 6 (README, "Decisions"). The render is a z-buffered
forward warp of the keyframe's pixels, each splatted as a square as large as its
magnification, with the disocclusion holes inpainted; a landmark next to a hole is
not sampled.
This is a simplification of rendering the Gaussian map (which needs its 15-minute
training): it cannot fill what the keyframe did not see, and a warp of one keyframe
cannot add detail it did not resolve.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from numba import njit

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import look_at

from .keyframes import visible_landmarks

_UP = np.array([0.0, 0.0, 1.0])
NOVEL_VIEW_YAWS = (35.0, -35.0)
"""The measured setting, the default: 35 degrees either side."""
CLOSE_UPS = ((0.0, 0.5), (30.0, 0.6), (-30.0, 0.6))
"""The measured setting, the default: (yaw_deg, distance share) of each close-up —
one straight in at half the keyframe's distance, two 30 degrees to either side at
0.6 of it."""


def _yaw_ok(a: float) -> bool:
    """An orbit angle the virtual camera can take: finite, within (-90, 90)."""
    return bool(np.isfinite(a) and abs(a) < 90)


@dataclass(frozen=True)
class NovelViewConfig:
    """Which virtual views each keyframe is rendered from, and how they merge."""

    yaw_deg: tuple[float, ...] = NOVEL_VIEW_YAWS
    """Orbits of the camera about the vertical through the point it looks at
    (the median depth of the central ninth of the image); () with no
    ``close_ups`` skips the stage. Tried and not kept (README, "Decisions"):
    pitch orbits of 25 degrees beside these, and a camera moved halfway to the
    point with its focal length halved."""
    close_ups: tuple[tuple[float, float], ...] = CLOSE_UPS
    """(yaw_deg, share) of each virtual camera moved towards the point the keyframe
    looks at: orbited by ``yaw_deg`` about it, at ``share`` of the keyframe's
    distance (0.5: twice as close). Their descriptors are not merged: each is kept
    beside the landmark's own (map section ``view_descriptors``), and a query
    matches the landmark by the most similar. Merging a close-up into the mean
    instead (a camera halfway in, its focal length halved) lost 3 frames; the
    measured choices are in README, "Decisions"."""
    weight: float = 0.5
    """Weight of each orbit's mean descriptor against the fused one (1)."""
    depth_tolerance: float = 0.05
    """A render sees a landmark when its warped depth agrees within this (metres)."""
    hole_margin_px: int = 3
    """Landmarks within this many pixels of a disocclusion hole are not sampled."""

    def __post_init__(self) -> None:
        if not all(_yaw_ok(a) for a in self.yaw_deg):
            raise ValueError(
                f"NovelViewConfig.yaw_deg must be finite angles in (-90, 90), "
                f"got {self.yaw_deg}"
            )
        if not all(
            isinstance(c, tuple | list) and len(c) == 2 and _yaw_ok(c[0])
            and np.isfinite(c[1]) and 0 < c[1] < 1
            for c in self.close_ups
        ):  # fmt: skip
            raise ValueError(
                "NovelViewConfig.close_ups must be (yaw_deg in (-90, 90), distance "
                f"share in (0, 1)) pairs, got {self.close_ups}"
            )
        if not self.weight > 0:
            raise ValueError(f"NovelViewConfig.weight must be > 0, got {self.weight}")

    @property
    def views(self) -> tuple[tuple[float, float], ...]:
        """(yaw_deg, distance share) of every virtual camera: the orbits, then the
        close-ups."""
        return tuple((y, 1.0) for y in self.yaw_deg) + tuple(
            (float(y), float(f)) for y, f in self.close_ups
        )


@njit(cache=True)
def _splat(u, v, z, size, rgb, height, width):
    """Z-buffered squares of ``size`` pixels centred at (u, v)."""
    out = np.zeros((height, width, 3), np.uint8)
    zbuf = np.full((height, width), np.inf, np.float32)
    for i in range(len(u)):
        s = size[i]
        x0 = int(np.floor(u[i] - 0.5 * s + 0.5))
        y0 = int(np.floor(v[i] - 0.5 * s + 0.5))
        for y in range(max(y0, 0), min(y0 + s, height)):
            for x in range(max(x0, 0), min(x0 + s, width)):
                if z[i] < zbuf[y, x]:
                    zbuf[y, x] = z[i]
                    out[y, x, 0] = rgb[i, 0]
                    out[y, x, 1] = rgb[i, 1]
                    out[y, x, 2] = rgb[i, 2]
    return out, zbuf


def forward_warp(
    rgb: np.ndarray,
    depth: np.ndarray,
    camera: Camera,
    T_src: np.ndarray,
    T_dst: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The RGB-D frame ``rgb``/``depth`` seen from ``T_src`` re-rendered at ``T_dst``
    (same intrinsics): (uint8 RGB with holes inpainted, planar depth with 0 in
    holes, bool hole mask)."""
    pts, idx = camera.backproject_depth(depth)
    world = pts @ T_src[:3, :3].T + T_src[:3, 3]
    pc = (world - T_dst[:3, 3]) @ T_dst[:3, :3]
    front = pc[:, 2] > 0.05
    uv, z = camera.project(pc[front])
    # a source pixel covers about (z_src / z_dst)^2 target pixels
    size = np.clip(np.ceil(1.3 * pts[front, 2] / z), 1, 6).astype(np.int64)
    colours = np.ascontiguousarray(rgb.reshape(-1, 3)[idx[front]])
    image, zbuf = _splat(
        uv[:, 0], uv[:, 1], z.astype(np.float32), size, colours, camera.height,
        camera.width,
    )  # fmt: skip
    hole = ~np.isfinite(zbuf)
    image = cv2.inpaint(image, hole.astype(np.uint8), 3, cv2.INPAINT_TELEA)
    return image, np.where(hole, 0.0, zbuf).astype(np.float32), hole


def virtual_poses(
    T_wc: np.ndarray, depth: np.ndarray, config: NovelViewConfig
) -> list[np.ndarray | None]:
    """The cameras of ``config.views`` looking at the point the keyframe looks at:
    orbiting it by each ``yaw_deg``, then orbited and moved towards it by each
    ``close_ups`` pair (None where a view is undefined: a keyframe without valid
    central depth, or one looking straight down or up)."""
    h, w = depth.shape
    centre = depth[h // 3 : 2 * h // 3, w // 3 : 2 * w // 3]
    if not np.any(centre > 0):
        return [None] * len(config.views)
    target = T_wc[:3, 3] + float(np.median(centre[centre > 0])) * T_wc[:3, 2]
    out = []
    for yaw, share in config.views:
        a = np.radians(yaw)
        R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        eye = target + share * (R @ (T_wc[:3, 3] - target))
        try:
            out.append(look_at(eye, target, _UP))
        except ValueError:
            out.append(None)
    return out


def novel_view_descriptors(
    frames: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    camera: Camera,
    xyz: np.ndarray,
    net,
    config: NovelViewConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Mean unit descriptor of each landmark over the renders that see it, per
    virtual view (index into ``config.views``).

    ``frames`` yields (rgb, depth, T_wc, ids of the landmarks the keyframe sees);
    ``net`` is the feature network that made the map (:mod:`.features.networks`).
    Returns (descriptors (V, N, D) float32, unit or zero; counts (V, N) int32).
    """
    n, dim = len(xyz), net.dim
    sums = np.zeros((len(config.views), n, dim), np.float64)
    counts = np.zeros((len(config.views), n), np.int32)
    grow = np.ones((2 * config.hole_margin_px + 1,) * 2, np.uint8)
    for rgb, depth, T_wc, seen in frames:
        for k, T_v in enumerate(virtual_poses(T_wc, depth, config)):
            if T_v is None:
                continue
            image, vdepth, hole = forward_warp(rgb, depth, camera, T_wc, T_v)
            ids = seen[
                visible_landmarks(
                    xyz[seen], T_v, camera, vdepth, config.depth_tolerance
                )
            ]
            if len(ids) == 0:
                continue
            pc = (xyz[ids] - T_v[:3, 3]) @ T_v[:3, :3]
            uv, _ = camera.project(pc)
            near_hole = cv2.dilate(hole.astype(np.uint8), grow) > 0
            ui = np.clip(np.rint(uv[:, 0]).astype(np.int64), 0, camera.width - 1)
            vi = np.clip(np.rint(uv[:, 1]).astype(np.int64), 0, camera.height - 1)
            keep = ~near_hole[vi, ui]
            ids, uv = ids[keep], uv[keep]
            if len(ids) == 0:
                continue
            with torch.inference_mode():
                x = torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255.0
                enc = net.encode(x)
                d = net.describe(enc, torch.from_numpy(uv).float()).numpy()
            sums[k, ids] += d
            counts[k, ids] += 1
    norm = np.linalg.norm(sums, axis=2, keepdims=True)
    return (sums / np.maximum(norm, 1e-12)).astype(np.float32), counts


def merge_descriptors(
    fused: np.ndarray, views: np.ndarray, counts: np.ndarray, weight: float
) -> np.ndarray:
    """Unit ``fused + weight * sum of the views that saw each landmark``."""
    seen = (counts > 0)[..., None]
    d = np.asarray(fused, np.float32) + weight * np.sum(views * seen, axis=0)
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
