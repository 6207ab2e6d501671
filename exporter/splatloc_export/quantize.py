"""Quantization of map contents, self-describing so the reader can undo it.

Positions: uint16 per axis over the landmarks' bounding box. A room of 10 m has a step
of 10 m / 65535 = 0.15 mm, a worst-case error of half a step per axis (0.13 mm
Euclidean): two orders of magnitude below the 1 cm localization target, at 6 bytes per
landmark instead of 12 (float32) or 24 (float64), so no finer scheme is needed. The
step and the measured maximum error are stored beside the grid.

Descriptors: fp16 (error <= 2^-11 relative), or int8 with a float32 scale per vector
(``scale = max|x| / 127``, error <= scale / 2 per component).

Dequantization is the reader's job and lives once in :mod:`splatloc_rt.mapfile`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from splatloc_rt.mapfile import QUANT_LEVELS, BakedDescriptors, dequantize_positions

Precision = Literal["fp32", "fp16", "int8"]
PRECISIONS: tuple[Precision, ...] = ("fp32", "fp16", "int8")
MIN_STEP = 1e-9
"""Smallest position step (metres); far below any float error that matters."""


@dataclass(frozen=True, eq=False)
class QuantizedPositions:
    """Positions on a uint16 grid and what it takes to undo it."""

    q: np.ndarray
    """(N, 3) uint16 grid coordinates."""
    origin: np.ndarray
    """(3,) float64 world position of q = 0 (metres)."""
    step: np.ndarray
    """(3,) float64 metres per grid unit (> 0)."""
    max_error: float
    """Measured largest Euclidean error of the round trip (metres)."""


def _finite(x, name: str, ndim: int) -> np.ndarray:
    a = np.asarray(x)
    if a.dtype.kind not in "fiu" or a.ndim != ndim:
        raise ValueError(
            f"{name} must be a {ndim}-D numeric array, got {a.dtype}{a.shape}"
        )
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or Inf; drop or fix those rows")
    return a


def quantize_positions(
    xyz: np.ndarray,
    box_min: np.ndarray | None = None,
    box_max: np.ndarray | None = None,
) -> QuantizedPositions:
    """Quantize (N, 3) world positions to uint16 per axis over a box.

    The box defaults to the positions' own bounds (the finest grid); a given box must
    contain every position. The step is at least 1 nm, so an axis of (near) zero
    extent stays exact instead of dividing by zero.
    """
    p = _finite(xyz, "xyz", 2).astype(np.float64)
    if p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"xyz must have shape (N>=1, 3), got {p.shape}")
    lo = p.min(0) if box_min is None else _finite(box_min, "box_min", 1).astype(float)
    hi = p.max(0) if box_max is None else _finite(box_max, "box_max", 1).astype(float)
    if lo.shape != (3,) or hi.shape != (3,) or np.any(hi < lo):
        raise ValueError(
            f"box must be two (3,) corners with min <= max, got {lo}, {hi}"
        )
    if np.any(p < lo) or np.any(p > hi):
        raise ValueError("xyz has positions outside the box; grow the box")
    extent = hi - lo
    step = np.maximum(extent / QUANT_LEVELS, MIN_STEP)
    q = np.clip(np.rint((p - lo) / step), 0, QUANT_LEVELS).astype(np.uint16)
    err = np.linalg.norm(dequantize_positions(q, lo, step) - p, axis=1)
    return QuantizedPositions(q, lo, step, float(err.max()))


def to_fp16(x: np.ndarray, name: str) -> np.ndarray:
    """float16 copy of ``x``; ValueError when a value overflows fp16 (|x| > 65504)."""
    with np.errstate(over="ignore"):  # overflow becomes inf, reported below
        h = np.asarray(x, dtype=np.float32).astype(np.float16)
    if not np.all(np.isfinite(h)):
        raise ValueError(f"{name} overflows float16 (|x| > 65504); store it as fp32")
    return h


def quantize_descriptors(
    desc: np.ndarray, precision: Precision, landmark_ids: np.ndarray | None = None
) -> BakedDescriptors:
    """Store (N, D) float descriptors as fp32, fp16, or int8 with per-vector scale;
    ``landmark_ids``: whose rows they are (view descriptors only)."""
    d = _finite(desc, "descriptors", 2).astype(np.float32)
    if precision == "fp32":
        return BakedDescriptors(d, landmark_ids=landmark_ids)
    if precision == "fp16":
        return BakedDescriptors(to_fp16(d, "descriptors"), landmark_ids=landmark_ids)
    if precision == "int8":
        scale = (np.abs(d).max(axis=1) / 127.0).astype(np.float32)
        safe = np.where(scale > 0, scale, 1.0)[:, None]
        q = np.clip(np.rint(d / safe), -127, 127).astype(np.int8)
        return BakedDescriptors(q, scale, landmark_ids)
    raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
