"""Features of an in-plane turned or zoomed-out query, in the given image's pixels.

ALIKED descriptors are neither rotation- nor scale-invariant: a surface the mapping
saw upright and the query sees turned (a phone held in portrait, a wall seen from
above at a steep pitch) or 3x closer gets descriptors that match nothing. Turning
the query back, or shrinking it so that the extractor's pyramid reaches the map's
scale, is exact (no depth needed) and costs one extraction; the localizer does it
only for frames the unwarped attempt rejects (``LocalizerOptions.query_warps``).
"""

from __future__ import annotations

import cv2
import numpy as np

from .extract import Features

BORDER_PX = 8
"""Keypoints of a warped query closer than this (warped pixels) to the original
image's edge are dropped: the extractor fires on the step to the black fill."""


def warp_matrix(
    width: int, height: int, angle_deg: float, scale: float = 1.0
) -> np.ndarray:
    """2x3 affine that turns an image counter-clockwise by ``angle_deg`` and scales
    it about its centre (pixel centres at integers), keeping its size."""
    centre = ((width - 1) / 2.0, (height - 1) / 2.0)
    return cv2.getRotationMatrix2D(centre, float(angle_deg), float(scale))


def extract_warped(
    extractor, image: np.ndarray, angle_deg: float, scale: float = 1.0
) -> Features:
    """Run ``extractor`` on ``image`` turned by ``angle_deg`` and scaled by
    ``scale`` (same size, black fill) and return the keypoints mapped back to
    ``image``'s pixels (best first, as extracted), without those on the fill."""
    h, w = image.shape[:2]
    M = warp_matrix(w, h, angle_deg, scale)
    flags = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    warped = cv2.warpAffine(image, M, (w, h), flags=flags)
    feats = extractor(warped)
    back = cv2.invertAffineTransform(M)
    kp = feats.keypoints.astype(np.float64) @ back[:, :2].T + back[:, 2]
    # a keypoint of the fill maps outside the image; keep a margin (in the warped
    # image's pixels) against its edge
    b = BORDER_PX / min(scale, 1.0)
    x, y = kp[:, 0], kp[:, 1]
    keep = (x >= b) & (x <= w - 1 - b) & (y >= b) & (y <= h - 1 - b)
    return Features(
        kp[keep].astype(np.float32), feats.scores[keep], feats.descriptors[keep]
    )
