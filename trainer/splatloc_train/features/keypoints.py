"""Keypoint selection on a dense score map, shared by mapping and the query graph.

One implementation serves the torch path and the exported ONNX extractor (it is traced
into the graph), so map and query keypoints are selected identically. The steps follow
ALIKED's DKD detector: max-pool NMS with two suppression rounds, border removal, a
score threshold, top-K, soft-argmax sub-pixel refinement in the NMS window; then the
score and the descriptor are read bilinearly at the refined point and the descriptor
is re-normalised. Coordinates are pixels with centres at integers (x right, y down).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class KeypointConfig:
    """How keypoints are picked from a score map."""

    max_keypoints: int = 1024
    """Upper bound K on the keypoints returned (the best K by NMS score)."""
    score_threshold: float = 0.0
    """Keep only local maxima whose score is strictly above this (in [0, 1)). The
    default keeps every maximum, i.e. DKD's top-K mode."""
    nms_radius: int = 2
    """NMS window radius r (window 2r+1); also the border width removed and the
    radius of the sub-pixel refinement window."""
    temperature: float = 0.1
    """Soft-argmax temperature of the sub-pixel refinement (DKD's tuned value)."""

    def __post_init__(self) -> None:
        if int(self.max_keypoints) != self.max_keypoints or self.max_keypoints < 1:
            raise ValueError(
                f"max_keypoints must be a positive integer, got {self.max_keypoints!r}"
            )
        if not 0.0 <= self.score_threshold < 1.0:
            raise ValueError(
                f"score_threshold must be in [0, 1), got {self.score_threshold!r}"
            )
        if int(self.nms_radius) != self.nms_radius or self.nms_radius < 1:
            raise ValueError(
                f"nms_radius must be a positive integer, got {self.nms_radius!r}"
            )
        if not self.temperature > 0.0:
            raise ValueError(f"temperature must be > 0, got {self.temperature!r}")


def nms(score: torch.Tensor, radius: int) -> torch.Tensor:
    """Score map [1, 1, H, W] with every non-maximum set to 0.

    A pixel is a maximum when it equals the max of its (2r+1)^2 window; two rounds then
    recover maxima that were only shadowed by suppressed neighbours (DKD/SuperPoint).
    """

    def pool(x: torch.Tensor) -> torch.Tensor:
        return F.max_pool2d(x, 2 * radius + 1, stride=1, padding=radius)

    is_max = score == pool(score)
    for _ in range(2):
        suppressed = pool(is_max.float()) > 0
        rest = torch.where(suppressed, 0.0, score)
        is_max = is_max | ((rest == pool(rest)) & ~suppressed)
    return torch.where(is_max, score, 0.0)


def bilinear(
    lookup: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    xy: torch.Tensor,
    height: int,
    width: int,
) -> torch.Tensor:
    """Bilinear interpolation at points ``xy`` [N, 2] (pixel units, inside the
    ``height`` x ``width`` image) of values ``lookup(rows, cols) -> [N, C]`` defined at
    integer pixels; returns [N, C]."""
    x, y = xy[:, 0], xy[:, 1]
    x0f, y0f = torch.floor(x), torch.floor(y)
    fx, fy = (x - x0f)[:, None], (y - y0f)[:, None]
    x0 = x0f.long().clamp(0, width - 1)
    y0 = y0f.long().clamp(0, height - 1)
    x1 = (x0 + 1).clamp(max=width - 1)
    y1 = (y0 + 1).clamp(max=height - 1)
    # One lookup for all four corners keeps the exported graph small.
    v = lookup(torch.cat((y0, y0, y1, y1)), torch.cat((x0, x1, x0, x1)))
    v = v.reshape(4, -1, v.shape[-1])
    top = v[0] * (1 - fx) + v[1] * fx
    bottom = v[2] * (1 - fx) + v[3] * fx
    return top * (1 - fy) + bottom * fy


def bilinear_sample(maps: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Read ``maps`` [C, H, W] (or [1, C, H, W]) at points ``xy`` [N, 2] (pixel units,
    inside the map); returns [N, C]. Four gathers instead of ``grid_sample``: cheaper
    for few points. Reshapes, never indexes, the batch axis: an exported ``[0]`` is a
    Gather that copies the whole map."""
    c, h, w = maps.shape[-3:]
    flat = maps.reshape(c, h * w)
    return bilinear(
        lambda yi, xi: flat.index_select(1, yi * w + xi).t(), xy, int(h), int(w)
    )


def detect(
    score: torch.Tensor, cfg: KeypointConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """Keypoints of one score map [1, 1, H, W] in [0, 1].

    Returns:
        keypoints [N, 2] float (x, y) and their scores [N] (bilinear at the refined
        point), N <= ``cfg.max_keypoints``, ordered by decreasing NMS (peak) score.
    """
    _, _, h, w = score.shape
    r = cfg.nms_radius
    if h <= 2 * r or w <= 2 * r:
        raise ValueError(
            f"score map {w}x{h} is too small for nms_radius={r}: both sides must be "
            f"> {2 * r}; use a larger image or a smaller nms_radius"
        )
    # Border removal: zero the r-wide frame (a crop and a zero pad: no HxW constant
    # in the exported graph).
    peaks = F.pad(nms(score, r).reshape(h, w)[r : h - r, r : w - r], (r, r, r, r))
    top, index = torch.topk(peaks.reshape(-1), min(cfg.max_keypoints, h * w))
    # topk is sorted, so the kept maxima are a prefix; its length depends on the data.
    n = (top > cfg.score_threshold).sum().item()
    torch._check(n >= 0)
    torch._check(n <= index.shape[0])
    index = index[:n]
    iy, ix = index // w, index % w

    # Soft-argmax of the raw scores in the (2r+1)^2 window around each maximum
    # (zeros outside the image, like DKD's unfold).
    k = 2 * r + 1
    offs = torch.arange(k, device=score.device, dtype=score.dtype) - r
    dy, dx = offs.repeat_interleave(k), offs.repeat(k)
    padded = F.pad(score.reshape(h, w), (r, r, r, r)).reshape(-1)
    win = (iy[:, None] + r + dy.long()) * (w + 2 * r) + (ix[:, None] + r + dx.long())
    weights = torch.softmax(padded[win] / cfg.temperature, dim=1)  # [N, k*k]
    xy = torch.stack((ix, iy), dim=1).to(score.dtype)
    xy = xy + weights @ torch.stack((dx, dy), dim=1)
    return xy, bilinear_sample(score, xy)[:, 0]


def select_keypoints(
    score: torch.Tensor, desc: torch.Tensor, cfg: KeypointConfig
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`detect` on ``score`` [1, 1, H, W], then descriptors bilinearly read
    from the dense map ``desc`` [1, D, H, W] and re-normalised ([N, D])."""
    xy, scores = detect(score, cfg)
    return xy, scores, F.normalize(bilinear_sample(desc, xy), p=2.0, dim=1)
