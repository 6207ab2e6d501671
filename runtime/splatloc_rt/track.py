"""Frame-to-frame tracking for video: the landmarks of the last pose, followed into
the next frame by pyramidal Lucas-Kanade optical flow.

A handheld camera at 30 fps moves ~2.5 cm and ~0.7 deg between frames (the generated
test paths), so its landmarks move a few pixels. Following them costs a few ms where
an extraction costs 50-250 ms. The pose still comes from PnP against the map's 3D
landmarks, so it does not drift the way visual odometry does. Two checks drop the
tracks that slip: flow run backwards must come back within ``fb_max_px``, and PnP
must count the track as an inlier. Tracks localize frames on their own only once
a second full localization agreed with them (``Tracks.confirmed``); a full
localization renews them when too few remain, or after a set number of frames
(``LocalizerOptions.video_*``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Tracks:
    """Landmarks seen in one frame: where they are, and which ones they are."""

    gray: np.ndarray
    """(H, W) uint8 frame the points lie in."""
    points: np.ndarray
    """(N, 2) float32 pixels."""
    landmark_ids: np.ndarray
    """(N,) int64 ids of the landmarks at ``points``."""
    age: int = 0
    """Frames followed since the full localization that found them."""
    confidence: float = 0.0
    """``LocalizeResult.confidence`` of that localization."""
    confirmed: bool = False
    """True once a second, independent localization agreed with the pose these
    tracks gave: only confirmed tracks localize frames on their own, so that one
    wrong pose is not carried on for ``video_refresh_frames`` frames."""


def gray(image: np.ndarray) -> np.ndarray:
    """RGB uint8 to the grey image the flow runs on."""
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def start(
    image: np.ndarray, rows: np.ndarray, confidence: float, confirmed: bool = False
) -> Tracks:
    """Tracks from a pose's match rows ``(u, v, landmark id, inlier)``
    (``LocalizeResult.inliers``): its inliers only."""
    keep = rows[:, 3] > 0
    return Tracks(
        gray(image),
        np.ascontiguousarray(rows[keep, :2], np.float32),
        rows[keep, 2].astype(np.int64),
        confidence=confidence,
        confirmed=confirmed,
    )


def follow(
    tracks: Tracks,
    next_gray: np.ndarray,
    *,
    window_px: int = 21,
    levels: int = 3,
    fb_max_px: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(points (M, 2) float32, landmark ids (M,)) of the tracks found in
    ``next_gray``: those LK finds forwards and, run backwards from there, back
    within ``fb_max_px`` of where they started."""
    if len(tracks.points) == 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, np.int64)
    p0 = tracks.points.reshape(-1, 1, 2)
    lk = {
        "winSize": (window_px, window_px),
        "maxLevel": levels,
        "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03),
    }
    p1, ok1, _ = cv2.calcOpticalFlowPyrLK(tracks.gray, next_gray, p0, None, **lk)
    back, ok2, _ = cv2.calcOpticalFlowPyrLK(next_gray, tracks.gray, p1, None, **lk)
    fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
    h, w = next_gray.shape
    q = p1.reshape(-1, 2)
    inside = (q[:, 0] >= 0) & (q[:, 1] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] <= h - 1)
    keep = ok1.ravel().astype(bool) & ok2.ravel().astype(bool) & (fb < fb_max_px)
    keep &= inside
    return np.ascontiguousarray(q[keep]), tracks.landmark_ids[keep]
