"""Every writer/reader pair round-trips a synthetic sequence; open_dataset finds it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from test_data_helpers import (
    assert_depth_quantized,
    assert_poses_equal,
    synthetic_sequence,
)

from splatloc_rt.camera import Camera
from splatloc_train import data

SMALL = Camera(40.0, 41.0, 31.5, 23.5, 64, 48)
VGA = Camera(572.0, 572.0, 320.0, 240.0, 640, 480)


@dataclass(frozen=True)
class Case:
    write: object
    read: object
    camera: Camera
    depth_scale: float
    splits: tuple[str, ...]
    """Split names written; one name means the writer takes a bare Sequence."""
    jpeg: bool
    """Colour is lossy (JPEG, possibly resized): compared with a tolerance."""
    keeps_invalid: bool = True
    """False when the format drops frames without a pose (TUM)."""


BOTH, ONE = ("train", "test"), ("train",)
CASES = {
    "replica": Case(data.write_replica, data.read_replica, SMALL, 1000, BOTH, False),
    "niceslam": Case(data.write_niceslam, data.read_niceslam, SMALL, 6553.5, ONE, True),
    "scenes12": Case(data.write_scenes12, data.read_scenes12, VGA, 1000, BOTH, True),
    "scenes7": Case(data.write_scenes7, data.read_scenes7, SMALL, 1000, BOTH, False),
    "tum": Case(data.write_tum, data.read_tum, SMALL, 5000, ONE, False, False),
    "scannet": Case(data.write_scannet, data.read_scannet, VGA, 1000, ONE, True),
    "nerfstudio": Case(
        data.write_nerfstudio, data.read_nerfstudio, SMALL, 1000, BOTH, False, False
    ),
    "colmap": Case(data.write_colmap, data.read_colmap, SMALL, 1000, ONE, False, False),
}


def _write(case: Case, root, splits):
    if len(case.splits) == 1:
        return case.write(root, splits["train"])
    return case.write(root, splits)


@pytest.mark.parametrize("fmt", sorted(CASES))
def test_round_trip(fmt, tmp_path):
    case = CASES[fmt]
    n = 3 if case.camera is VGA else 4
    splits = {
        s: synthetic_sequence(case.camera, n, seed=k, invalid=(1,) if k == 0 else ())
        for k, s in enumerate(case.splits)
    }
    root = _write(case, tmp_path / "scene", splits)
    assert root == tmp_path / "scene" and sorted(
        p.name for p in tmp_path.iterdir()
    ) == ["scene"]
    for ds in (case.read(root), data.open_dataset(root), data.open_dataset(tmp_path)):
        assert ds.format == fmt and ds.root == root
        assert sorted(ds.splits) == sorted(case.splits)
    for split, truth in splits.items():
        seq = ds[split]
        if not case.keeps_invalid:  # TUM: frames without ground truth are dropped
            truth = truth.subset(np.flatnonzero(truth.valid))
        assert len(seq) == len(truth) and len(set(seq.names)) == len(seq)
        assert seq.camera == case.camera
        assert_poses_equal(seq, truth)
        for a, b in zip(seq, truth, strict=True):
            assert a.rgb.dtype == np.uint8 and a.rgb.shape == b.rgb.shape
            if case.jpeg:
                err = np.abs(a.rgb.astype(int) - b.rgb.astype(int))
                assert err.mean() < 3.0 and np.percentile(err, 99) < 16
            else:
                np.testing.assert_array_equal(a.rgb, b.rgb)
            assert_depth_quantized(a.depth, b.depth, case.depth_scale)


def test_open_dataset_explains_what_it_found(tmp_path):
    with pytest.raises(data.DatasetFormatError, match="empty folder") as e:
        data.open_dataset(tmp_path)
    for name in data.FORMATS:
        assert f"  {name}: " in str(e.value)
    (tmp_path / "notes.txt").write_text("x")
    (tmp_path / "photos").mkdir()
    with pytest.raises(data.DatasetFormatError, match="holds notes.txt, photos/"):
        data.open_dataset(tmp_path)
    with pytest.raises(data.DatasetFormatError, match="does not exist"):
        data.open_dataset(tmp_path / "missing")
    with pytest.raises(ValueError, match="format must be 'auto' or one of"):
        data.open_dataset(tmp_path, format="blender")


def test_open_dataset_parent_with_several_scenes_and_interrupted_writes(tmp_path):
    seq = synthetic_sequence(SMALL, 2, invalid=())
    data.write_replica(tmp_path / "a", {"train": seq})
    data.write_scenes7(tmp_path / "b", {"train": seq})
    with pytest.raises(data.DatasetFormatError, match=r"2 scenes: a \(replica\), b"):
        data.open_dataset(tmp_path)
    assert data.open_dataset(tmp_path / "b", format="scenes7").format == "scenes7"
    (tmp_path / "c.partial" / "Sequence_1").mkdir(parents=True)
    with pytest.raises(data.DatasetFormatError, match="write was interrupted"):
        data.open_dataset(tmp_path / "c")


def test_scannet_style_export_with_split_files_is_not_taken_for_7scenes(tmp_path):
    root = data.write_scannet(tmp_path / "exported", synthetic_sequence(SMALL, 2))
    (root / "TrainSplit.txt").write_text("sequence1\n")  # PNeRFLoc's exports have it
    assert data.open_dataset(root).format == "scannet"
