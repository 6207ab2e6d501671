"""3D Gaussians: projection, differentiable rasterization (numba / torch / gsplat)."""

from .raster import RasterInfo, rasterize

__all__ = ["RasterInfo", "rasterize"]
