"""INRIA 3DGS PLY writer, so standard splat viewers open what we export.

Layout (binary little-endian, one ``vertex`` element): x y z, nx ny nz, f_dc_0..2
(SH degree 0), opacity (logit), scale_0..2 (log), rot_0..3 (w, x, y, z), then any
extra float properties (ours: ``landmark_score``, ``saliency``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from splatloc_train.workspace import atomic_path

SH_C0 = 0.28209479177387814
"""Degree-0 spherical-harmonic constant: rgb = 0.5 + SH_C0 * f_dc."""


def write_gaussians_ply(
    path: Path | str,
    xyz: np.ndarray,
    rgb: np.ndarray,
    opacity: np.ndarray,
    scale: np.ndarray,
    quat_wxyz: np.ndarray,
    extra: Mapping[str, np.ndarray] | None = None,
) -> None:
    """Write Gaussians in the INRIA layout: rgb in [0, 1], opacity in (0, 1), scale
    in metres (stored as logs), quaternions (w, x, y, z)."""
    n = len(xyz)
    cols: dict[str, np.ndarray] = {}
    for i, a in enumerate("xyz"):
        cols[a] = np.asarray(xyz, np.float32)[:, i]
    for a in ("nx", "ny", "nz"):
        cols[a] = np.zeros(n, np.float32)
    dc = (np.asarray(rgb, np.float32) - 0.5) / SH_C0
    for i in range(3):
        cols[f"f_dc_{i}"] = dc[:, i]
    o = np.clip(np.asarray(opacity, np.float64), 1e-6, 1 - 1e-6)
    cols["opacity"] = np.log(o / (1 - o)).astype(np.float32)
    ls = np.log(np.maximum(np.asarray(scale, np.float64), 1e-9)).astype(np.float32)
    for i in range(3):
        cols[f"scale_{i}"] = ls[:, i]
    q = np.asarray(quat_wxyz, np.float32)
    for i in range(4):
        cols[f"rot_{i}"] = q[:, i]
    for k, v in (extra or {}).items():
        cols[k] = np.asarray(v, np.float32)
    for k, v in cols.items():
        if v.shape != (n,):
            raise ValueError(f"PLY property {k} has shape {v.shape}, expected ({n},)")
    data = np.empty(n, dtype=[(k, "<f4") for k in cols])
    for k, v in cols.items():
        data[k] = v
    header = "\n".join(
        ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
        + [f"property float {k}" for k in cols]
        + ["end_header\n"]
    )
    with atomic_path(Path(path)) as tmp:
        tmp.write_bytes(header.encode("ascii") + data.tobytes())


def read_ply_vertices(path: Path | str) -> np.ndarray:
    """Read a binary little-endian float-only PLY back (for tests and tools)."""
    raw = Path(path).read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    lines = raw[:end].decode("ascii").splitlines()
    if lines[:2] != ["ply", "format binary_little_endian 1.0"]:
        raise ValueError(f"{path}: not a binary little-endian PLY")
    n = int(next(ln.split()[2] for ln in lines if ln.startswith("element vertex")))
    names = [ln.split()[2] for ln in lines if ln.startswith("property float")]
    return np.frombuffer(raw[end:], dtype=[(k, "<f4") for k in names], count=n)
