"""Gaussians as INRIA 3DGS PLY files (what 3DGS viewers and the reference loader
open) with our extra properties; columns are read by name."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..workspace import atomic_path
from .model import PARAM_NAMES, GaussianModel

SH_DEGREE = 3
"""Spherical-harmonics degree the PLY declares: the reference 3DGS loader
(``GaussianModel.load_ply``) asserts ``3 * (degree + 1) ** 2 - 3`` ``f_rest_*``
properties, 45 at its default degree 3. Ours are view-independent (degree 0), so the
45 higher-order coefficients are written as zeros: standard viewers open the file and
show the same colours."""

_PLY_HEAD = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
_PLY_REST = [f"f_rest_{i}" for i in range(3 * (SH_DEGREE + 1) ** 2 - 3)]
_PLY_BASE = (
    _PLY_HEAD
    + _PLY_REST
    + ["opacity"]
    + [f"scale_{i}" for i in range(3)]
    + [f"rot_{i}" for i in range(4)]
)
_PLY_EXTRA = ["landmark_score", "spawn_score", "is_key"]
_PLY_REQUIRED = [n for n in _PLY_BASE if not n.startswith(("nx", "ny", "nz", "f_rest"))]


def write_gaussians_ply(model: GaussianModel, path: Path | str) -> None:
    """INRIA 3DGS PLY, binary little-endian float32: x y z nx ny nz f_dc_0..2
    f_rest_0..44 (zeros: SH degree 3 declared, degree 0 used) opacity (logit)
    scale_0..2 (log) rot_0..3 (w, x, y, z), then ``landmark_score`` (learned, in
    [0, 1]), ``spawn_score`` (the marker) and ``is_key`` (0 / 1). Atomic."""
    n = len(model)
    with torch.no_grad():
        cols = np.concatenate(
            [
                model.means.numpy(),
                np.zeros((n, 3), np.float32),
                model.sh0.numpy(),
                np.zeros((n, len(_PLY_REST)), np.float32),
                model.opacity_logits.numpy()[:, None],
                model.log_scales.numpy(),
                model.quats.numpy(),
                torch.sigmoid(model.score_logits).numpy()[:, None],
                model.marker.numpy()[:, None],
                model.is_key.numpy()[:, None].astype(np.float32),
            ],
            axis=1,
        ).astype("<f4")
    names = _PLY_BASE + _PLY_EXTRA
    header = "\n".join(
        ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
        + [f"property float {k}" for k in names]
        + ["end_header\n"]
    )
    with atomic_path(Path(path)) as tmp:
        tmp.write_bytes(header.encode("ascii") + cols.tobytes())


def read_gaussians_ply(path: Path | str) -> GaussianModel:
    """A model from a 3DGS PLY, columns read by name: ours (:func:`write_gaussians_ply`)
    or any binary little-endian float32 file in the INRIA layout (any SH degree; the
    higher-order coefficients are dropped, our model is view-independent). Without
    our extra columns every Gaussian is a non-key one with score 0.5 and marker 0.
    Learned scores go back through a float64 logit, so saturated ones come back
    clipped to 1e-7."""
    raw = Path(path).read_bytes()
    end = raw.find(b"end_header\n")
    if not raw.startswith(b"ply\n") or end < 0:
        raise ValueError(f"{path}: not a PLY file")
    lines = raw[:end].decode("ascii", "replace").splitlines()
    if lines[1] != "format binary_little_endian 1.0":
        raise ValueError(f"{path}: expected binary_little_endian, got {lines[1]!r}")
    elements = [ln.split() for ln in lines if ln.startswith("element ")]
    if len(elements) != 1 or elements[0][1] != "vertex":
        raise ValueError(f"{path}: expected one 'vertex' element, got {elements}")
    n = int(elements[0][2])
    props = [ln.split() for ln in lines if ln.startswith("property ")]
    if any(p[1] != "float" for p in props):
        bad = [p[-1] for p in props if p[1] != "float"]
        raise ValueError(f"{path}: properties {bad} are not float32")
    names = [p[2] for p in props]
    missing = [k for k in _PLY_REQUIRED if k not in names]
    if missing:
        raise ValueError(f"{path}: not a 3DGS PLY, it lacks {missing}")
    body = raw[end + len(b"end_header\n") :]
    if len(body) != 4 * n * len(names):
        raise ValueError(f"{path}: truncated ({len(body)} bytes for {n} vertices)")
    v = np.frombuffer(body, [(k, "<f4") for k in names], count=n)

    def cols(*keys: str) -> np.ndarray:
        return np.stack([v[k] for k in keys], axis=1).astype(np.float32)

    def col(key: str, default: float) -> np.ndarray:
        if key in names:
            return v[key].astype(np.float32)
        return np.full(n, default, np.float32)

    score = np.clip(col("landmark_score", 0.5).astype(np.float64), 1e-7, 1 - 1e-7)
    params = dict(
        zip(
            PARAM_NAMES,
            [
                cols("x", "y", "z"),
                cols(*(f"rot_{i}" for i in range(4))),
                cols(*(f"scale_{i}" for i in range(3))),
                col("opacity", 0.0),
                cols("f_dc_0", "f_dc_1", "f_dc_2"),
                np.log(score / (1 - score)).astype(np.float32),
            ],
            strict=True,
        )
    )
    return GaussianModel.from_tensors(
        is_key=torch.from_numpy(col("is_key", 0.0) > 0.5),
        marker=torch.from_numpy(col("spawn_score", 0.0)),
        **{k: torch.from_numpy(np.ascontiguousarray(x)) for k, x in params.items()},
    )
