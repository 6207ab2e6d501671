"""gsplat 1.5 rasterization constants, defined once so the backends cannot drift.

Every backend (numba, torch reference, gsplat CUDA) imports these; a change here
changes all of them together.
"""

from __future__ import annotations

from splatloc_rt.geometry import COLMAP_PIXEL_OFFSET

TILE_SIZE = 16
"""Tile edge in pixels; Gaussians are binned and depth-sorted per tile."""

EPS2D = 0.3
"""Pixels^2 added to the projected covariance diagonal (gsplat's low-pass filter)."""

FOV_CLAMP_MARGIN = 0.3
"""The EWA Jacobian is evaluated at x/z clamped to the image extent plus this
fraction of the half field of view (gsplat's "1.3 fov" clamp)."""

RADIUS_SIGMAS = 3.33
"""Screen radius per axis = ceil(RADIUS_SIGMAS * sqrt(cov2d_ii)); beyond it
alpha < ALPHA_MIN for any opacity <= 1, so the bbox cull is exact."""

ALPHA_MAX = 0.999
"""Per-Gaussian alpha is clamped to this, so 1 / (1 - alpha) stays finite."""

ALPHA_MIN = 1.0 / 255.0
"""Contributions with alpha below this are skipped."""

T_MIN = 1e-4
"""A pixel stops before the Gaussian that would bring its transmittance to <= T_MIN."""

NEAR_PLANE = 0.01
"""Gaussians with camera z at or below this (metres) are culled."""

FAR_PLANE = 1e10
"""Gaussians with camera z at or beyond this are culled."""

GSPLAT_PIXEL_OFFSET = COLMAP_PIXEL_OFFSET
"""gsplat (like COLMAP) samples pixel i at i + 0.5; we sample it at i. Our means2d
and cx, cy are integer-centred; add this when talking to gsplat."""

DEPTH_ALPHA_FLOOR = 1e-10
"""Expected depth = accumulated depth / max(alpha, this), as gsplat's "ED" mode."""
