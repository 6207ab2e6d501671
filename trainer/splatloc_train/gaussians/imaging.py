"""Images and their camera at 1/s resolution: the Gaussian map and the alpha
features train on s x s block means."""

from __future__ import annotations

import numpy as np

from splatloc_rt.camera import Camera


def downscaled_camera(camera: Camera, s: int) -> Camera:
    """The camera of images cropped to a multiple of ``s`` and shrunk by ``s``."""
    w, h = camera.width // s, camera.height // s
    if w < 16 or h < 16:
        raise ValueError(f"downscale {s} leaves {w}x{h} pixels; use a smaller one")
    cropped = Camera(camera.fx, camera.fy, camera.cx, camera.cy, w * s, h * s)
    return cropped.scaled(w, h)


def pixel_blocks(a: np.ndarray, s: int) -> np.ndarray:
    """[h, w, s*s, ...] view of the s x s blocks of ``a`` (cropped to fit)."""
    h, w = a.shape[0] // s, a.shape[1] // s
    b = a[: h * s, : w * s].reshape(h, s, w, s, *a.shape[2:])
    return np.moveaxis(b, 2, 1).reshape(h, w, s * s, *a.shape[2:])
