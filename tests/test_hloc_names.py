"""hloc pose files name each query by its image path relative to the dataset root,
the names hloc's evaluation (and COLMAP) use."""

from __future__ import annotations

import numpy as np
import pytest
from test_data_helpers import synthetic_sequence
from test_data_roundtrip import CASES, _write

from splatloc_eval.evaluate import evaluate_sequence, write_results
from splatloc_rt.geometry import invert_pose
from splatloc_rt.localizer import LocalizeResult
from splatloc_train import data


@pytest.mark.parametrize("fmt", sorted(CASES))
def test_every_reader_names_frames_by_image_path(fmt, tmp_path):
    case = CASES[fmt]
    splits = {
        s: synthetic_sequence(case.camera, 2, seed=k, invalid=())
        for k, s in enumerate(case.splits)
    }
    root = _write(case, tmp_path / "scene", splits)
    ds = data.open_dataset(root)
    for split in case.splits:
        seq = ds[split]
        assert seq.images is not None and len(seq.images) == len(seq)
        for name in seq.images:
            assert not name.startswith("/") and "\\" not in name, name
            assert (root / name).is_file(), name
        # a view on some frames keeps their names
        assert seq.subset([1]).image_name(0) == seq.images[1]


def test_scenes7_names_are_hlocs(tmp_path):
    seq = synthetic_sequence(CASES["scenes7"].camera, 2, invalid=())
    root = data.write_scenes7(tmp_path / "chess", {"test": seq})
    names = data.open_dataset(root)["test"].images
    assert names[0].endswith("/frame-000000.color.png"), names
    assert names[0].startswith("seq-"), names


class _Oracle:
    """Returns each frame's true pose, so every frame gets a pose line."""

    def __init__(self, seq):
        self.seq, self.i = seq, 0

    def localize(self, image, camera):
        f = self.seq[self.i]
        self.i += 1
        return LocalizeResult(success=True, cam_from_world=invert_pose(f.T_wc))


def test_poses_file_uses_image_paths(tmp_path):
    seq = synthetic_sequence(CASES["replica"].camera, 3, invalid=())
    root = data.write_replica(tmp_path / "room", {"train": seq, "test": seq})
    test = data.open_dataset(root)["test"]
    records, summary = evaluate_sequence(_Oracle(test), test, progress=False)
    write_results(tmp_path / "eval", records, summary)
    lines = (tmp_path / "eval" / "poses.txt").read_text().splitlines()
    assert [ln.split()[0] for ln in lines] == list(test.images)
    assert all((root / ln.split()[0]).is_file() for ln in lines)
    q = np.array(lines[0].split()[1:5], float)
    assert abs(np.linalg.norm(q) - 1) < 1e-6


class _Gravity(_Oracle):
    """An oracle that keeps the gravity each call was given."""

    def __init__(self, seq):
        super().__init__(seq)
        self.given = []

    def localize(self, image, camera, gravity=None):
        self.given.append(gravity)
        if not np.isfinite(self.seq[self.i].T_wc).all():
            self.i += 1
            return LocalizeResult(success=False, cam_from_world=np.eye(4))
        return super().localize(image, camera)


def test_the_simulated_imu_gives_each_frame_its_true_gravity():
    from splatloc_eval.evaluate import WORLD_DOWN, SimulatedImu

    seq = synthetic_sequence(CASES["replica"].camera, 4, invalid=(2,))
    oracle = _Gravity(seq)
    evaluate_sequence(oracle, seq, progress=False, imu=SimulatedImu(0.0))
    for i, g in enumerate(oracle.given):
        if i == 2:  # no ground truth, no gravity
            assert g is None
        else:
            np.testing.assert_allclose(g, seq[i].T_wc[:3, :3].T @ WORLD_DOWN)
    # a localize(image, camera) without gravity still works
    seq = synthetic_sequence(CASES["replica"].camera, 2, invalid=())
    records, _ = evaluate_sequence(_Oracle(seq), seq, progress=False)
    assert len(records) == 2 and all(r["success"] for r in records)
