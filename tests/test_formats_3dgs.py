"""The formats 3DGS / NeRF users hold: nerfstudio transforms.json with depth, COLMAP
models (text and binary) with a depth folder, and lens distortion removed on read."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from test_data_helpers import (
    assert_depth_quantized,
    assert_poses_equal,
    synthetic_sequence,
)

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import c2w_opencv_to_opengl
from splatloc_train import data
from splatloc_train.data.tum import FREIBURG, FREIBURG_DISTORTION
from splatloc_train.data.undistort import Distortion, Undistorted, distort_image

SMALL = Camera(40.0, 41.0, 31.5, 23.5, 64, 48)


@pytest.mark.parametrize("binary", [False, True])
def test_colmap_round_trip_text_and_binary(binary, tmp_path):
    seq = synthetic_sequence(SMALL, 3, invalid=())
    root = data.write_colmap(tmp_path / "scene", seq, binary=binary)
    model = root / "sparse" / "0"
    assert (model / ("cameras.bin" if binary else "cameras.txt")).is_file()
    ds = data.open_dataset(root)
    assert ds.format == "colmap"
    got = ds["train"]
    assert got.camera == SMALL and len(got) == 3
    assert_poses_equal(got, seq)
    for a, b in zip(got, seq, strict=True):
        np.testing.assert_array_equal(a.rgb, b.rgb)
        assert_depth_quantized(a.depth, b.depth, 1000)
    assert got.images[0] == "images/000000.png"


def test_colmap_text_is_colmaps(tmp_path):
    """The principal point is written in COLMAP's convention (+0.5) and the pose as
    world-to-camera, so a COLMAP-produced file reads the same way."""
    seq = synthetic_sequence(SMALL, 1, invalid=())
    root = data.write_colmap(tmp_path / "s", seq)
    cam = (root / "sparse/0/cameras.txt").read_text().splitlines()[-1].split()
    assert cam[:4] == ["1", "PINHOLE", "64", "48"]
    assert [float(x) for x in cam[4:]] == [40.0, 41.0, 32.0, 24.0]
    text = (root / "sparse/0/images.txt").read_text().splitlines()
    img = next(ln for ln in text if ln and not ln.startswith("#")).split()
    q, t = np.array(img[1:5], float), np.array(img[5:8], float)
    from splatloc_rt.geometry import colmap_image_to_c2w

    np.testing.assert_allclose(colmap_image_to_c2w(q, t), seq.T_wc[0], atol=1e-12)


def test_colmap_opencv_camera_is_undistorted(tmp_path):
    seq = synthetic_sequence(SMALL, 1, invalid=())
    root = data.write_colmap(tmp_path / "s", seq)
    (root / "sparse/0/cameras.txt").write_text(
        "1 OPENCV 64 48 40 41 32 24 0.1 -0.05 0.001 0.002\n"
    )
    got = data.open_dataset(root)["train"]
    assert isinstance(got.loader, Undistorted)
    assert got.loader.distortion == Distortion(0.1, -0.05, 0.001, 0.002)
    assert got.camera == SMALL


def test_nerfstudio_round_trip_and_axes(tmp_path):
    splits = {
        "train": synthetic_sequence(SMALL, 3, seed=0, invalid=()),
        "test": synthetic_sequence(SMALL, 2, seed=1, invalid=()),
    }
    root = data.write_nerfstudio(tmp_path / "ns", splits)
    meta = json.loads((root / "transforms.json").read_text())
    # OpenGL axes on disk: camera y and z columns negated
    T0 = np.array(meta["frames"][0]["transform_matrix"])
    np.testing.assert_allclose(T0, c2w_opencv_to_opengl(splits["train"].T_wc[0]))
    np.testing.assert_allclose(T0[:3, 1], -splits["train"].T_wc[0][:3, 1])
    assert meta["cx"] == SMALL.cx + 0.5 and "depth_file_path" in meta["frames"][0]
    ds = data.open_dataset(root)
    assert ds.format == "nerfstudio" and sorted(ds.splits) == ["test", "train"]
    for split, truth in splits.items():
        got = ds[split]
        assert got.camera == SMALL
        assert_poses_equal(got, truth)
        for a, b in zip(got, truth, strict=True):
            np.testing.assert_array_equal(a.rgb, b.rgb)
            assert_depth_quantized(a.depth, b.depth, 1000)
        assert all((root / n).is_file() for n in got.images)


def test_nerfstudio_reads_other_writers_conventions(tmp_path):
    """depth_unit_scale_factor, no split lists (all frames train), OPENCV k1."""
    seq = synthetic_sequence(SMALL, 2, invalid=())
    root = data.write_nerfstudio(tmp_path / "ns", seq)
    meta = json.loads((root / "transforms.json").read_text())
    stored = []
    for f in meta["frames"]:  # depth stored in 0.1 mm units
        raw = cv2.imread(str(root / f["depth_file_path"]), cv2.IMREAD_UNCHANGED)
        stored.append(raw)
        cv2.imwrite(str(root / f["depth_file_path"]), (raw.astype(np.uint32) * 10)
                    .clip(0, 65535).astype(np.uint16))  # fmt: skip
    meta.update(depth_unit_scale_factor=1e-4, camera_model="OPENCV", k1=0.05)
    (root / "transforms.json").write_text(json.dumps(meta))
    got = data.open_dataset(root)["train"]
    assert isinstance(got.loader, Undistorted) and got.loader.distortion.k1 == 0.05
    d = got.loader.inner(0)[1]
    ok = stored[0] < 6500  # no saturation at 10x
    np.testing.assert_allclose(d[ok], stored[0][ok] / 1000, atol=1e-6)


def test_nerfstudio_errors_name_the_problem(tmp_path):
    seq = synthetic_sequence(SMALL, 1, invalid=())
    root = data.write_nerfstudio(tmp_path / "ns", seq)
    meta = json.loads((root / "transforms.json").read_text())
    del meta["frames"][0]["depth_file_path"]
    (root / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(data.DatasetFormatError, match="no depth_file_path"):
        data.open_dataset(root)


def _chart(cam: Camera) -> np.ndarray:
    """A checkerboard with a fine texture: undistortion errors show as shifts."""
    v, u = np.mgrid[0 : cam.height, 0 : cam.width]
    board = ((u // 40 + v // 40) % 2).astype(np.float64)
    tex = 0.5 + 0.5 * np.sin(u / 3.0) * np.cos(v / 4.0)
    g = (255 * (0.7 * board + 0.3 * tex)).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=2)


def test_tum_freiburg1_is_undistorted_with_tums_calibration(tmp_path):
    """A pinhole chart distorted by freiburg1's published coefficients reads back as
    the chart: far closer than the raw (distorted) frame, worst at the corners."""
    cam = FREIBURG[1]
    dist = FREIBURG_DISTORTION[1]
    assert dist.k1 == pytest.approx(0.2624) and dist.k3 == pytest.approx(1.1633)
    chart = _chart(cam)
    depth = np.full((cam.height, cam.width), 2.0, np.float32)
    T = np.eye(4)[None]
    raw_rgb = distort_image(chart, cam, dist)
    raw_depth = distort_image(depth, cam, dist)
    seq = data.Sequence(("f0",), T, cam, lambda i: (raw_rgb, raw_depth))
    root = data.write_tum(tmp_path / "rgbd_dataset_freiburg1_chart", seq)
    (root / "meta.json").unlink(missing_ok=True)  # the camera from the folder name
    got = data.open_dataset(root)["train"]
    assert got.camera == cam and isinstance(got.loader, Undistorted)
    rgb, d = got.loader(0)
    inner = np.zeros(chart.shape[:2], bool)
    inner[40:-40, 40:-40] = True
    err = np.abs(rgb.astype(float) - chart.astype(float))[..., 0]
    raw_err = np.abs(raw_rgb.astype(float) - chart.astype(float))[..., 0]
    assert err[inner].mean() < 0.3 * raw_err[inner].mean(), (
        err[inner].mean(),
        raw_err[inner].mean(),
    )
    assert np.all((d[inner] == 0) | (np.abs(d[inner] - 2.0) < 1e-3))
    # opting out reads the stored frames unchanged
    plain = data.read_tum(root, undistort=False)["train"]
    np.testing.assert_array_equal(plain[0].rgb, raw_rgb)
