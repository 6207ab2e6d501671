"""Features of an in-plane turned, zoomed-out or stretched query, in the given
image's pixels.

ALIKED descriptors are neither rotation- nor scale-invariant: a surface the mapping
saw upright and the query sees turned (a phone held in portrait, a wall seen from
above at a steep pitch) or 3x closer gets descriptors that match nothing. Turning
the query back, or shrinking it so that the extractor's pyramid reaches the map's
scale, is exact (no depth needed) and costs one extraction; the localizer does it
only for frames the unwarped attempt rejects (``LocalizerOptions.query_warps``).
Stretching it along one image axis undoes some of the foreshortening of a surface
seen more obliquely than the mapping saw it (ASIFT's tilt simulation, with one
tilt instead of its grid of tilts and longitudes: the default stretches down).
"""

from __future__ import annotations

import cv2
import numpy as np

from .extract import Features

BORDER_PX = 8
"""Keypoints of a warped query closer than this (warped pixels) to the original
image's edge are dropped: the extractor fires on the step to the black fill."""


def warp_matrix(
    width: int,
    height: int,
    angle_deg: float,
    scale: float = 1.0,
    scale_y: float | None = None,
) -> np.ndarray:
    """2x3 affine that turns an image counter-clockwise by ``angle_deg``, then
    scales it by ``scale`` across and ``scale_y`` (default: ``scale``) down the
    turned image, about its centre (pixel centres at integers), keeping its size."""
    centre = ((width - 1) / 2.0, (height - 1) / 2.0)
    if scale_y is None or scale_y == scale:
        return cv2.getRotationMatrix2D(centre, float(angle_deg), float(scale))
    turn = cv2.getRotationMatrix2D(centre, float(angle_deg), 1.0)
    axes = np.array([float(scale), float(scale_y)])[:, None]
    # the stretch about the centre after the turn: x' = S (R x + t - c) + c
    return np.c_[axes * turn[:, :2], axes[:, 0] * (turn[:, 2] - centre) + centre]


def extract_warped(
    extractor,
    image: np.ndarray,
    angle_deg: float,
    scale: float = 1.0,
    scale_y: float | None = None,
) -> Features:
    """Run ``extractor`` on ``image`` warped by :func:`warp_matrix` (same size,
    black fill) and return the keypoints mapped back to ``image``'s pixels (best
    first, as extracted), without those on the fill."""
    h, w = image.shape[:2]
    scale_y = scale if scale_y is None else scale_y
    M = warp_matrix(w, h, angle_deg, scale, scale_y)
    flags = cv2.INTER_AREA if max(scale, scale_y) < 1 else cv2.INTER_LINEAR
    warped = cv2.warpAffine(image, M, (w, h), flags=flags)
    feats = extractor(warped)
    back = cv2.invertAffineTransform(M)
    kp = feats.keypoints.astype(np.float64) @ back[:, :2].T + back[:, 2]
    # a keypoint of the fill maps outside the image; keep a margin (in the warped
    # image's pixels) against its edge
    b = BORDER_PX / min(scale, scale_y, 1.0)
    x, y = kp[:, 0], kp[:, 1]
    keep = (x >= b) & (x <= w - 1 - b) & (y >= b) & (y <= h - 1 - b)
    return Features(
        kp[keep].astype(np.float32), feats.scores[keep], feats.descriptors[keep]
    )
