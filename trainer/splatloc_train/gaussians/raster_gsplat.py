"""gsplat CUDA rasterization behind the same contract as the CPU backends.

gsplat is imported inside the function, and only after CUDA is confirmed: on a
machine with nvcc but no GPU, touching ``gsplat.cuda._wrapper`` starts a
minutes-long JIT build that then fails. The projection stays ours (same math),
so the backends differ only in the blending kernel.
"""

from __future__ import annotations

import torch

from .constants import GSPLAT_PIXEL_OFFSET, TILE_SIZE


def rasterize_gsplat(
    means2d: torch.Tensor,
    conics: torch.Tensor,
    opacities: torch.Tensor,
    feats: torch.Tensor,
    radii: torch.Tensor,
    depths: torch.Tensor,
    width: int,
    height: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Same contract as :func:`raster_numba.rasterize_numba`, on CUDA tensors."""
    if not torch.cuda.is_available():
        raise RuntimeError(
            "backend='gsplat' needs CUDA, and torch.cuda.is_available() is False; "
            "use backend='numba' (CPU) or 'auto'"
        )
    if means2d.device.type != "cuda":
        raise ValueError(
            f"backend='gsplat' needs CUDA tensors, got {means2d.device}; "
            "move the Gaussians with .cuda() or use backend='numba'"
        )
    try:
        from gsplat.cuda._wrapper import (
            isect_offset_encode,
            isect_tiles,
            rasterize_to_pixels,
        )
    except ImportError as err:
        raise RuntimeError(
            "backend='gsplat' needs the gsplat package (pip install gsplat==1.5.3 "
            "packaging; its CUDA code compiles on first use)"
        ) from err
    tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
    tiles_y = (height + TILE_SIZE - 1) // TILE_SIZE
    # The one conversion to gsplat's pixel convention (centres at +0.5).
    means_gs = (means2d + GSPLAT_PIXEL_OFFSET)[None]
    _, isect_ids, flatten_ids = isect_tiles(
        means_gs.detach(),
        radii[None].contiguous(),
        depths.detach()[None].contiguous(),
        TILE_SIZE,
        tiles_x,
        tiles_y,
    )
    offsets = isect_offset_encode(isect_ids, 1, tiles_x, tiles_y)
    image, alpha = rasterize_to_pixels(
        means_gs,
        conics[None],
        feats[None],
        opacities[None],
        width,
        height,
        TILE_SIZE,
        offsets,
        flatten_ids,
    )
    return image[0], alpha[0]
