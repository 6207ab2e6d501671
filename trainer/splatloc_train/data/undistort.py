"""OpenCV radial-tangential lens distortion, removed when a dataset is read.

Every stage downstream (fusion, the extractor, PnP, the map) assumes a pinhole
camera, so a reader whose format stores distortion (TUM freiburg1/2, nerfstudio and
COLMAP ``OPENCV`` cameras) wraps its loader in :class:`Undistorted`: colour is
resampled bilinearly and depth by nearest neighbour (depth must not be blended
across edges) onto the same pinhole intrinsics; pixels that fall outside the
distorted image become black colour and invalid (0) depth.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from splatloc_rt.camera import Camera

from .sequence import FrameLoader, Sequence


@dataclass(frozen=True)
class Distortion:
    """OpenCV's ``(k1, k2, p1, p2, k3)`` on normalised coordinates, pixel centres at
    integer coordinates (the convention of ``cv2.undistort`` and of ours)."""

    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    def __post_init__(self) -> None:
        if not np.all(np.isfinite(self.coeffs)):
            raise ValueError(f"distortion coefficients must be finite, got {self}")

    @property
    def coeffs(self) -> np.ndarray:
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3], np.float64)

    @property
    def is_zero(self) -> bool:
        return not np.any(self.coeffs)


@lru_cache(maxsize=8)
def _maps(camera: Camera, distortion: Distortion) -> tuple[np.ndarray, np.ndarray]:
    """For every pinhole pixel, where it lies in the distorted image."""
    K = camera.K.astype(np.float64)
    return cv2.initUndistortRectifyMap(
        K, distortion.coeffs, None, K, camera.size, cv2.CV_32FC1
    )


@dataclass(frozen=True)
class Undistorted:
    """A :data:`FrameLoader` giving ``inner``'s frames without lens distortion."""

    inner: FrameLoader
    camera: Camera
    distortion: Distortion

    @property
    def rgb(self):
        """The inner loader's colour files (image names for hloc), if it has them."""
        return getattr(self.inner, "rgb", None)

    def __call__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        rgb, depth = self.inner(i)
        mx, my = _maps(self.camera, self.distortion)
        rgb = cv2.remap(rgb, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        depth = cv2.remap(
            np.ascontiguousarray(depth, np.float32),
            mx,
            my,
            cv2.INTER_NEAREST,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0.0,
        )
        return rgb, depth


def undistorted(seq: Sequence, distortion: Distortion) -> Sequence:
    """``seq`` with its frames undistorted (``seq`` itself when there is none)."""
    if distortion.is_zero:
        return seq
    return dataclasses.replace(
        seq, loader=Undistorted(seq.loader, seq.camera, distortion)
    )


def distort_image(image: np.ndarray, camera: Camera, distortion: Distortion):
    """What a lens with ``distortion`` makes of a pinhole ``image`` (tests, and
    writers that must store distorted frames): the inverse of :class:`Undistorted`."""
    h, w = image.shape[:2]
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pts = np.stack([u.ravel(), v.ravel()], 1)[:, None, :]
    K = camera.K.astype(np.float64)
    und = cv2.undistortPoints(pts, K, distortion.coeffs, P=K).reshape(h, w, 2)
    interp = cv2.INTER_LINEAR if image.ndim == 3 else cv2.INTER_NEAREST
    return cv2.remap(
        image,
        und[..., 0].astype(np.float32),
        und[..., 1].astype(np.float32),
        interp,
        borderMode=cv2.BORDER_CONSTANT,
    )
