"""How much of each test frame the training frames saw.

Benchmarks report localisation recall against this: a test frame whose surfaces no
training frame saw cannot be localized by any map. Computed with the same ray caster
at a low resolution (a sampling simplification: 80 px wide, every 5th training frame,
as SplatLoc trains on ``Sequence_1[::5]``).
"""

from __future__ import annotations

import numpy as np

from splatloc_rt.camera import Camera

from .raycast import cast


def coverage(
    quads: np.ndarray,
    camera: Camera,
    train_T_wc: np.ndarray,
    test_T_wc: np.ndarray,
    *,
    width: int = 80,
    train_stride: int = 5,
    rel_tol: float = 0.02,
) -> np.ndarray:
    """(N_test,) fraction of each test frame's pixels that some training frame sees
    (projects inside it with the same depth to ``rel_tol``)."""
    small = camera.scaled(width, max(1, round(camera.height * width / camera.width)))
    train = np.asarray(train_T_wc)[::train_stride]
    train_depth = np.stack([cast(quads, small, T).depth for T in train])
    R_cw = np.swapaxes(train[:, :3, :3], 1, 2)
    t_cw = -np.einsum("nij,nj->ni", R_cw, train[:, :3, 3])
    out = np.zeros(len(test_T_wc))
    for k, T in enumerate(test_T_wc):
        pts, _ = small.backproject_depth(cast(quads, small, T).depth)
        if len(pts) == 0:
            continue
        world = pts @ T[:3, :3].T + T[:3, 3]
        cam = np.einsum("nij,mj->nmi", R_cw, world) + t_cw[:, None]
        z = cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.rint(small.fx * cam[..., 0] / z + small.cx)
            v = np.rint(small.fy * cam[..., 1] / z + small.cy)
        ok = (z > 0) & (u >= 0) & (u < small.width) & (v >= 0) & (v < small.height)
        ui = np.where(ok, u, 0).astype(np.intp)
        vi = np.where(ok, v, 0).astype(np.intp)
        zd = train_depth[np.arange(len(train))[:, None], vi, ui]
        seen = ok & (zd > 0) & (np.abs(zd - z) < rel_tol * z)
        out[k] = seen.any(axis=0).mean()
    return out
