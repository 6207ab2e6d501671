"""Synthetic sequences for the dataset reader/writer tests (no tests of its own)."""

from __future__ import annotations

import numpy as np

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import make_pose, quat_wxyz_to_matrix
from splatloc_train.data import Sequence


def smooth_rgb(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Smooth colour gradients plus a little texture: JPEG-friendly, not constant."""
    y, x = np.mgrid[0:h, 0:w] / max(h, w)
    a, b, c = rng.uniform(0.5, 3.0, 3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    img = np.stack(
        [
            np.sin(a * 6 * x + ph[0]),
            np.cos(b * 6 * y + ph[1]),
            np.sin(c * 4 * (x + y) + ph[2]),
        ],
        axis=-1,
    )
    return np.clip(127.5 + 110 * img, 0, 255).astype(np.uint8)


def random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return make_pose(quat_wxyz_to_matrix(q), rng.uniform(-3, 3, (n, 3)))


def synthetic_sequence(
    camera: Camera, n: int = 4, seed: int = 0, invalid: tuple[int, ...] = (1,)
) -> Sequence:
    """``n`` frames: smooth RGB, depth 0.3-9 m with zero holes, random rigid poses.

    Frames in ``invalid`` get a NaN pose. Frames are generated in the loader, like the
    scene generator renders them on demand.
    """
    rng = np.random.default_rng(seed)
    T = random_poses(rng, n)
    T[list(invalid)] = np.nan
    h, w = camera.height, camera.width
    seeds = rng.integers(0, 2**31, n)

    def loader(i: int) -> tuple[np.ndarray, np.ndarray]:
        r = np.random.default_rng(seeds[i])
        depth = r.uniform(0.3, 9.0, (h, w)).astype(np.float32)
        depth[r.random((h, w)) < 0.1] = 0.0
        return smooth_rgb(r, h, w), depth

    return Sequence(tuple(f"f{i}" for i in range(n)), T, camera, loader)


def assert_depth_quantized(read: np.ndarray, truth: np.ndarray, scale: float) -> None:
    """Read depth equals truth rounded to the format's step, 0 staying 0."""
    assert read.dtype == np.float32 and read.shape == truth.shape
    expect = np.rint(truth.astype(np.float64) * scale)
    np.testing.assert_array_equal(np.rint(read.astype(np.float64) * scale), expect)
    assert np.all((read == 0) == (expect == 0))


def assert_poses_equal(read: Sequence, truth: Sequence, atol: float = 1e-12) -> None:
    np.testing.assert_array_equal(read.valid, truth.valid)
    v = truth.valid
    np.testing.assert_allclose(read.T_wc[v], truth.T_wc[v], rtol=0, atol=atol)
    assert np.all(np.isnan(read.T_wc[~v]))
