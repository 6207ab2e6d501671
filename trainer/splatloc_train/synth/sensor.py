"""Camera and depth-sensor models applied to the ray caster's exact output.

Colour: auto-exposure random walk, per-sequence white balance, vignetting,
Poisson-Gaussian noise in linear light, gamma, 8 bits. Depth: exact planar z (Replica
style), or a Kinect-like structured-light model: projector shadows, lateral jitter,
disparity noise and quantisation (steps grow as z^2), range and incidence limits,
dropouts along depth discontinuities, speckle holes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

DEPTH_NOISE = ("none", "kinect")
"""Depth models the generator offers."""


@dataclass(frozen=True)
class SensorConfig:
    """Photometric pipeline of the colour camera."""

    exposure_sigma: float = 0.02
    """Std of the per-frame log-gain step of the auto-exposure random walk."""
    exposure_range: tuple[float, float] = (0.75, 1.35)
    """Clip range of the exposure gain."""
    white_balance: float = 0.04
    """Per-sequence white-balance gains are 1 +- this, per channel."""
    vignetting: float = 0.3
    """Brightness falls off as 1 - vignetting * r^2 (r = 1 at the image corner)."""
    gamma: float = 2.2
    """Display gamma applied after noise."""
    noise_shot: float = 8e-4
    """Poisson part of the noise variance, proportional to linear intensity."""
    noise_read: float = 2e-5
    """Gaussian (read-out) part of the noise variance."""


@dataclass(frozen=True)
class KinectConfig:
    """Structured-light depth sensor (Kinect v1 class), in its own pixel units."""

    baseline: float = 0.075
    """Projector offset along the camera's +x axis, metres."""
    focal_px: float = 580.0
    """Focal length of the IR camera, pixels (sets the disparity scale)."""
    disparity_sigma: float = 1.0 / 6.0
    """Disparity noise std, IR pixels."""
    disparity_step: float = 1.0 / 8.0
    """Disparity quantisation, IR pixels."""
    lateral_sigma: float = 0.5
    """Std of the random pixel shift of each depth sample, output pixels."""
    range_m: tuple[float, float] = (0.4, 6.0)
    """Valid depth range, metres."""
    max_incidence_deg: float = 78.0
    """Surfaces seen more obliquely than this return no depth."""
    edge_ratio: float = 0.06
    """A 3x3 depth range above this fraction of z marks a discontinuity."""
    edge_dropout: float = 0.7
    """Probability that a discontinuity pixel returns no depth."""
    speckle: float = 0.0025
    """Fraction of pixels seeding random 2x2 px holes."""


def exposure_walk(n: int, cfg: SensorConfig, rng: np.random.Generator) -> np.ndarray:
    """(n,) auto-exposure gains: a clipped multiplicative random walk."""
    g = np.empty(n)
    gain = 1.0
    steps = rng.normal(0.0, cfg.exposure_sigma, n)
    for i in range(n):
        gain = float(np.clip(gain * np.exp(steps[i]), *cfg.exposure_range))
        g[i] = gain
    return g


def white_balance(cfg: SensorConfig, rng: np.random.Generator) -> np.ndarray:
    """(3,) per-channel gains for one sequence."""
    return 1.0 + rng.uniform(-cfg.white_balance, cfg.white_balance, 3)


def vignette(width: int, height: int, strength: float) -> np.ndarray:
    """(H, W) gain map, 1 at the centre, 1 - strength at the corners."""
    u = (np.arange(width) - (width - 1) / 2) / ((width - 1) / 2)
    v = (np.arange(height) - (height - 1) / 2) / ((height - 1) / 2)
    r2 = (u[None, :] ** 2 + v[:, None] ** 2) / 2.0
    return (1.0 - strength * r2).astype(np.float32)


def develop(
    radiance: np.ndarray,
    gain: float,
    wb: np.ndarray,
    vig: np.ndarray,
    cfg: SensorConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """Linear radiance (H, W, 3) -> uint8 RGB through the camera pipeline."""
    x = radiance * (vig[:, :, None] * (gain * wb).astype(np.float32)[None, None])
    np.clip(x, 0.0, 1.0, out=x)
    sigma = np.sqrt(cfg.noise_shot * x + cfg.noise_read)
    x += sigma * rng.standard_normal(x.shape, dtype=np.float32)
    np.clip(x, 0.0, 1.0, out=x)
    return np.round(255.0 * x ** (1.0 / cfg.gamma)).astype(np.uint8)


def kinect_depth(
    depth: np.ndarray,
    cos_incidence: np.ndarray,
    shadow: np.ndarray,
    cfg: KinectConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """Exact depth (H, W) -> structured-light depth, 0 = invalid."""
    h, w = depth.shape
    z = depth.astype(np.float64)
    bad = (
        (z <= 0) | shadow | (cos_incidence < np.cos(np.radians(cfg.max_incidence_deg)))
    )
    # Depth discontinuities, judged on the exact depth.
    zmax = ndimage.maximum_filter(z, size=3)
    zmin = ndimage.minimum_filter(np.where(z > 0, z, np.inf), size=3)
    edge = (zmax - zmin) > cfg.edge_ratio * np.maximum(z, 1e-6)
    bad |= edge & (rng.random((h, w)) < cfg.edge_dropout)
    # Lateral jitter: each pixel reports a nearby sample (nearest, keeps edges sharp).
    vv, uu = np.mgrid[0:h, 0:w]
    su = np.clip(np.rint(uu + rng.normal(0, cfg.lateral_sigma, (h, w))), 0, w - 1)
    sv = np.clip(np.rint(vv + rng.normal(0, cfg.lateral_sigma, (h, w))), 0, h - 1)
    su, sv = su.astype(np.intp), sv.astype(np.intp)
    z, bad = z[sv, su], bad[sv, su]
    # Disparity noise and quantisation.
    fb = cfg.focal_px * cfg.baseline
    with np.errstate(divide="ignore"):
        d = np.where(z > 0, fb / np.maximum(z, 1e-6), 0.0)
    d = d + rng.normal(0, cfg.disparity_sigma, (h, w))
    d = np.round(d / cfg.disparity_step) * cfg.disparity_step
    with np.errstate(divide="ignore"):
        zn = np.where(d > 0, fb / np.maximum(d, 1e-9), 0.0)
    bad |= (zn < cfg.range_m[0]) | (zn > cfg.range_m[1])
    holes = ndimage.binary_dilation(
        rng.random((h, w)) < cfg.speckle, structure=np.ones((2, 2), bool)
    )
    bad |= holes
    return np.where(bad, 0.0, zn).astype(np.float32)
