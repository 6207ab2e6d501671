"""The Sequence contract every reader returns: lazy loading, validity, subsets."""

import numpy as np
import pytest

from splatloc_rt.camera import Camera
from splatloc_train.data import Dataset, Sequence

CAM = Camera(100, 100, 31.5, 23.5, 64, 48)


def make_sequence(n: int = 5) -> tuple[Sequence, list[int]]:
    loaded: list[int] = []

    def loader(i: int):
        loaded.append(i)
        rgb = np.full((48, 64, 3), i, np.uint8)
        return rgb, np.full((48, 64), 1.0 + i, np.float64)

    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = np.arange(n)
    T[2, 0, 0] = np.inf  # a tracking failure
    return Sequence(tuple(f"f{i}" for i in range(n)), T, CAM, loader), loaded


def test_images_load_lazily_and_invalid_poses_are_marked():
    seq, loaded = make_sequence()
    assert loaded == [] and len(seq) == 5
    assert seq.valid.tolist() == [True, True, False, True, True]
    assert np.all(np.isnan(seq.T_wc[2]))
    f = seq[3]
    assert loaded == [3]
    assert f.name == "f3" and f.valid and f.rgb[0, 0, 0] == 3
    assert f.depth.dtype == np.float32 and f.T_wc[0, 3] == 3
    assert not seq[-3].valid


def test_subset_keeps_laziness_and_order():
    seq, loaded = make_sequence()
    sub = seq.subset(range(0, 5, 2))
    assert sub.names == ("f0", "f2", "f4") and loaded == []
    assert [f.rgb[0, 0, 0] for f in sub] == [0, 2, 4]
    assert sub.valid.tolist() == [True, False, True]


def test_bad_input_is_explained():
    seq, _ = make_sequence()
    with pytest.raises(IndexError, match="out of range"):
        seq[5]
    with pytest.raises(ValueError, match=r"shape \(2, 4, 4\)"):
        Sequence(("a", "b"), np.eye(4)[None], CAM, lambda i: None)
    bad = Sequence(("a",), np.eye(4)[None], CAM, lambda i: (np.zeros((1, 1, 3)), 0))
    with pytest.raises(ValueError, match="do not match the camera size 64x48"):
        bad[0]
    ds = Dataset(root=".", format="replica", splits={"train": seq})
    assert ds.train is seq
    with pytest.raises(KeyError, match="has splits"):
        _ = ds.test
