"""Pinhole camera, the one camera model of the toolkit.

Pixel centres are at integer coordinates (a 640x480 image has its centre at
(319.5, 239.5)). Depth is metric planar z in metres, 0 = invalid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry import COLMAP_PIXEL_OFFSET


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics and image size, validated on construction."""

    fx: float
    """Focal length along x in pixels (> 0)."""
    fy: float
    """Focal length along y in pixels (> 0)."""
    cx: float
    """Principal point x in pixels, integer-centred convention."""
    cy: float
    """Principal point y in pixels, integer-centred convention."""
    width: int
    """Image width in pixels (> 0)."""
    height: int
    """Image height in pixels (> 0)."""

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not (
                math.isfinite(float(v))
            ):
                raise ValueError(f"Camera.{name} must be a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(
                f"Camera focal lengths must be positive, got fx={self.fx}, fy={self.fy}"
            )
        for name in ("width", "height"):
            v = getattr(self, name)
            if int(v) != v or int(v) <= 0:
                raise ValueError(f"Camera.{name} must be a positive integer, got {v!r}")
            object.__setattr__(self, name, int(v))

    @classmethod
    def pinhole(
        cls, fx: float, fy: float, cx: float, cy: float, width: int, height: int
    ) -> Camera:
        """The runtime API's spelling of the constructor."""
        return cls(fx, fy, cx, cy, width, height)

    @classmethod
    def from_K(cls, K: np.ndarray, width: int, height: int) -> Camera:
        """Camera from a 3x3 (or 4x4) intrinsic matrix; skew must be zero."""
        K = np.asarray(K, dtype=np.float64)
        if K.shape not in ((3, 3), (4, 4)):
            raise ValueError(f"K must be 3x3 or 4x4, got shape {K.shape}")
        if abs(K[0, 1]) > 1e-9:
            raise ValueError(
                f"K has skew {K[0, 1]}; only zero-skew pinhole is supported"
            )
        return cls(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height)

    @classmethod
    def from_colmap(
        cls, fx: float, fy: float, cx: float, cy: float, width: int, height: int
    ) -> Camera:
        """Camera from COLMAP/nerfstudio parameters (pixel centres at +0.5)."""
        return cls(
            fx, fy, cx - COLMAP_PIXEL_OFFSET, cy - COLMAP_PIXEL_OFFSET, width, height
        )

    def to_colmap(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in COLMAP/nerfstudio's pixel convention."""
        o = COLMAP_PIXEL_OFFSET
        return self.fx, self.fy, self.cx + o, self.cy + o

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix (float64)."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]]
        )

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)."""
        return self.width, self.height

    def scaled(self, width: int, height: int) -> Camera:
        """The same camera for an image resized to (width, height).

        Scales about the pixel-corner origin, so integer-centred principal points map
        correctly: cx' = (cx + 0.5) * sx - 0.5.
        """
        sx, sy = width / self.width, height / self.height
        return Camera(
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            width,
            height,
        )

    def project(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project camera-frame points (N, 3) -> pixels (N, 2) and depth z (N,).

        Points with z <= 0 get NaN pixels; callers test ``z > 0``.
        """
        p = np.asarray(points_cam, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {p.shape}")
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(z > 0, 1.0 / z, np.nan)
        uv = np.stack(
            [self.fx * p[:, 0] * inv + self.cx, self.fy * p[:, 1] * inv + self.cy],
            axis=1,
        )
        return uv, z

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Mask of pixels (N, 2) inside the image, optionally grown by ``margin``."""
        uv = np.asarray(uv)
        with np.errstate(invalid="ignore"):
            return (
                (uv[:, 0] >= -0.5 - margin)
                & (uv[:, 0] <= self.width - 0.5 + margin)
                & (uv[:, 1] >= -0.5 - margin)
                & (uv[:, 1] <= self.height - 0.5 + margin)
            )

    def backproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) with planar depths (N,) -> camera-frame points (N, 3)."""
        uv = np.asarray(uv, dtype=np.float64)
        d = np.asarray(depth, dtype=np.float64)
        if uv.ndim != 2 or uv.shape[1] != 2 or d.shape != uv.shape[:1]:
            raise ValueError(
                f"backproject needs uv (N, 2) and depth (N,), got {uv.shape}, {d.shape}"
            )
        x = (uv[:, 0] - self.cx) / self.fx * d
        y = (uv[:, 1] - self.cy) / self.fy * d
        return np.stack([x, y, d], axis=1)

    def backproject_depth(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A depth image (H, W) -> camera-frame points (M, 3) of valid pixels, and
        their flat pixel indices (M,)."""
        depth = self.check_depth(depth)
        idx = np.flatnonzero(depth > 0)
        v, u = np.divmod(idx, self.width)
        pts = self.backproject(
            np.stack([u, v], axis=1).astype(np.float64), depth.ravel()[idx]
        )
        return pts, idx

    def check_image(self, image: np.ndarray, name: str = "image") -> np.ndarray:
        """Validate an image against this camera: uint8, (H, W) or (H, W, 3)."""
        if not isinstance(image, np.ndarray):
            raise ValueError(
                f"{name} must be a numpy array, got {type(image).__name__}"
            )
        if image.dtype != np.uint8:
            raise ValueError(
                f"{name} must be uint8 RGB, got dtype {image.dtype}; "
                "convert with (img * 255).clip(0, 255).astype(np.uint8)"
            )
        if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
            raise ValueError(f"{name} must be HxW or HxWx3, got shape {image.shape}")
        if image.shape[:2] != (self.height, self.width):
            raise ValueError(
                f"{name} is {image.shape[1]}x{image.shape[0]} but the camera is "
                f"{self.width}x{self.height}; resize the image or use camera.scaled()"
            )
        return image

    def check_depth(self, depth: np.ndarray, name: str = "depth") -> np.ndarray:
        """Validate a depth map against this camera: float, (H, W), finite, >= 0."""
        depth = np.asarray(depth)
        if depth.shape != (self.height, self.width):
            raise ValueError(
                f"{name} must have shape {(self.height, self.width)}, got {depth.shape}"
            )
        if depth.dtype.kind != "f":
            raise ValueError(f"{name} must be float metres, got dtype {depth.dtype}")
        if not np.all(np.isfinite(depth)) or np.any(depth < 0):
            raise ValueError(f"{name} must be finite and >= 0 (0 marks invalid pixels)")
        return depth
