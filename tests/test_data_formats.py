"""Format quirks: 12-Scenes info/split parsing, 7-Scenes invalid depth, TUM
association and intrinsics, ScanNet numeric order, NICE-SLAM cam_params lookup."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from test_data_helpers import synthetic_sequence

from splatloc_rt.camera import Camera
from splatloc_train import data
from splatloc_train.data.fileio import read_depth_raw, write_image
from splatloc_train.data.tum import FREIBURG, ROS_DEFAULT, associate

SMALL = Camera(40.0, 41.0, 31.5, 23.5, 64, 48)
VGA = Camera(572.0, 572.0, 320.0, 240.0, 640, 480)

# ------------------------------------------------------------------------ 12-Scenes


@pytest.fixture
def scene12(tmp_path):
    splits = {
        "train": synthetic_sequence(VGA, 2, seed=3, invalid=()),
        "test": synthetic_sequence(VGA, 1, seed=4, invalid=()),
    }
    return data.write_scenes12(tmp_path / "kitchen", splits)


def test_scenes12_parses_info_by_key_and_the_real_split_quirks(scene12):
    info = (scene12 / "info.txt").read_text().splitlines()
    assert all(line.endswith(" ") for line in info)
    # Reordered keys, another depth camera, extra spacing: parsing is by key.
    depth_k = (
        "m_calibrationDepthIntrinsic = 580 0 319.5 -0 0 581 239 -0 0 0 1 0 0 0 0 1 "
    )
    lines = [ln for ln in info if not ln.startswith("m_calibrationDepthIntrinsic")]
    (scene12 / "info.txt").write_text("\n".join([depth_k, *reversed(lines)]) + "\n")
    split = (scene12 / "split.txt").read_text()
    assert "]  [start=" in split  # the release's two spaces
    (scene12 / "split.txt").write_text(
        "sequence0 [frames=1]  [start=0 ; end=0]\n"
        "sequence1 [frames=1]  [start=1 ; end=1]\n"
        "sequence2 [frames=1]  [start=2 ; end=2]\n\n"
    )
    (scene12 / "data" / "frame-000002.pose.txt").write_text(
        "-1.#INF -1.#INF -1.#INF -1.#INF\n" * 4
    )
    ds = data.read_scenes12(scene12)
    assert ds.train.camera == Camera(580, 581, 319.5, 239, 640, 480)
    assert ds.test.names == ("frame-000000",)
    assert ds.train.names == ("frame-000001", "frame-000002")
    assert ds.train.valid.tolist() == [True, False]
    # Colour is stored at 1296x968 and comes back at the depth resolution.
    assert read_depth_raw(scene12 / "data" / "frame-000000.depth.png").shape == (
        480,
        640,
    )
    assert ds.test[0].rgb.shape == (480, 640, 3)


def test_scenes12_bad_files_name_the_problem(scene12):
    (scene12 / "split.txt").write_text("sequence0 frames=3\n")
    with pytest.raises(data.DatasetFormatError, match=r"split.txt:1: expected"):
        data.read_scenes12(scene12)
    info = (scene12 / "info.txt").read_text().splitlines()
    (scene12 / "info.txt").write_text(
        "\n".join(ln for ln in info if "m_depthWidth" not in ln)
    )
    with pytest.raises(data.DatasetFormatError, match="lacks m_depthWidth"):
        data.read_scenes12(scene12)
    with pytest.raises(ValueError, match="needs both 'train' and 'test'"):
        data.write_scenes12(
            scene12.parent / "x", {"train": synthetic_sequence(VGA, 1, invalid=())}
        )


# ------------------------------------------------------------------------- 7-Scenes


def test_scenes7_invalid_depth_split_files_and_default_camera(tmp_path):
    seq = synthetic_sequence(SMALL, 3, invalid=())
    root = data.write_scenes7(tmp_path / "chess", {"train": seq, "test": seq})
    raw = read_depth_raw(root / "seq-01" / "frame-000000.depth.png")
    holes = seq[0].depth == 0
    assert np.all(raw[holes] == 65535) and np.all(raw[~holes] < 65535)
    assert np.all(data.read_scenes7(root).train[0].depth[holes] == 0)
    # Real layout: several sequences per split, no meta.json, 585/585/320/240.
    shutil.copytree(root / "seq-02", root / "seq-03")
    (root / "TrainSplit.txt").write_text("sequence1\nSequence3\n")
    (root / "meta.json").unlink()
    ds = data.read_scenes7(root)
    assert ds.train.names[2:4] == ("seq-01/frame-000002", "seq-03/frame-000000")
    assert len(ds.train) == 6 and len(ds.test) == 3
    assert ds.train.camera == Camera(585, 585, 320, 240, 640, 480)
    (root / "TestSplit.txt").write_text("seq 2\n")
    with pytest.raises(data.DatasetFormatError, match="expected 'sequenceN'"):
        data.read_scenes7(root)


# ------------------------------------------------------------------------------ TUM


def _greedy(a, b, max_difference):
    """TUM associate.py's rule, brute force over all pairs."""
    pairs = sorted(
        (abs(x - y), i, j)
        for i, x in enumerate(a)
        for j, y in enumerate(b)
        if abs(x - y) < max_difference
    )
    used_a, used_b, out = set(), set(), []
    for _, i, j in pairs:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            out.append((i, j))
    return sorted(out)


def test_tum_association_matches_associate_py():
    rng = np.random.default_rng(5)
    for _ in range(20):
        a = np.sort(rng.uniform(0, 2, 40))
        b = rng.uniform(0, 2, 50)  # unsorted on purpose
        ia, ib = associate(a, b, 0.02)
        assert list(zip(ia.tolist(), ib.tolist(), strict=True)) == _greedy(a, b, 0.02)


def test_tum_drops_frames_without_depth_or_pose_within_max_difference(tmp_path):
    seq = synthetic_sequence(SMALL, 5, invalid=())
    root = data.write_tum(tmp_path / "rgbd_dataset_freiburg2_xyz", seq, jitter=0.0)
    depth = (root / "depth.txt").read_text().splitlines()
    t2 = float(depth[3 + 2].split()[0])  # 3 comment lines, then frame 0, 1, 2...
    depth[3 + 2] = depth[3 + 2].replace(f"{t2:.6f} ", f"{t2 + 0.03:.6f} ", 1)
    (root / "depth.txt").write_text("\n".join(depth) + "\n")
    gt = (root / "groundtruth.txt").read_text().splitlines()
    del gt[3 + 4]  # no pose near frame 4
    (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")

    ds = data.read_tum(root)
    stamps = [ln.split()[0] for ln in (root / "rgb.txt").read_text().splitlines()[3:]]
    assert ds.train.names == tuple(stamps[k] for k in (0, 1, 3))
    np.testing.assert_allclose(ds.train.T_wc, seq.T_wc[[0, 1, 3]], atol=1e-12)
    assert len(data.read_tum(root, max_difference=0.05).train) == 4
    jittered = data.write_tum(tmp_path / "other", seq, jitter=0.005)
    with pytest.raises(data.DatasetFormatError, match="no colour frame has both"):
        data.read_tum(jittered, max_difference=1e-6)


def test_tum_camera_from_folder_name_meta_or_argument(tmp_path):
    seq = synthetic_sequence(SMALL, 2, invalid=())
    for name, cam in (
        ("rgbd_dataset_freiburg1_desk", FREIBURG[1]),
        ("fr3_office", FREIBURG[3]),
        ("my_capture", ROS_DEFAULT),
    ):
        root = data.write_tum(tmp_path / name, seq)
        assert data.read_tum(root).train.camera == SMALL  # meta.json from the writer
        (root / "meta.json").unlink()
        assert data.read_tum(root).train.camera == cam
        assert data.read_tum(root, camera=SMALL).train.camera == SMALL


# -------------------------------------------------------------------------- ScanNet


def test_scannet_sorts_numerically_and_reads_minus_inf_poses(tmp_path):
    seq = synthetic_sequence(SMALL, 12, seed=2, invalid=(10,))
    root = data.write_scannet(tmp_path / "scene0000_00", seq)
    assert (root / "pose" / "10.txt").read_text().startswith("-inf -inf")
    K = np.loadtxt(root / "intrinsic" / "intrinsic_color.txt")
    np.testing.assert_allclose(K[:3, :3], SMALL.scaled(1296, 968).K)
    ds = data.read_scannet(root)
    assert ds.train.names[:3] == ("0", "1", "2") and ds.train.names[10] == "10"
    assert ds.train.valid.tolist() == [i != 10 for i in range(12)]
    np.testing.assert_allclose(ds.train.T_wc[11], seq.T_wc[11], atol=1e-12)


# ------------------------------------------------------------------------ NICE-SLAM


def test_niceslam_reads_cam_params_one_level_up(tmp_path):
    seq = synthetic_sequence(SMALL, 2, invalid=())
    root = data.write_niceslam(tmp_path / "Replica" / "room0", seq)
    params = json.loads((root / "cam_params.json").read_text())
    assert params["camera"]["scale"] == 6553.5 and params["camera"]["w"] == 64
    (root / "cam_params.json").replace(root.parent / "cam_params.json")
    assert data.read_niceslam(root).train.camera == SMALL
    (root.parent / "cam_params.json").unlink()
    assert data.read_niceslam(root).train.camera == Camera(
        600, 600, 599.5, 339.5, 1200, 680
    )
    assert data.open_dataset(tmp_path / "Replica").format == "niceslam"
    (root / "cam_params.json").write_text('{"camera": {"w": 64}}')
    with pytest.raises(data.DatasetFormatError, match="must hold"):
        data.read_niceslam(root)


def test_frames_with_wrong_images_fail_on_access(tmp_path):
    seq = synthetic_sequence(SMALL, 2, invalid=())
    root = data.write_replica(tmp_path / "s", {"train": seq})
    write_image(
        root / "Sequence_1" / "rgb" / "rgb_1.png", np.zeros((10, 10, 3), np.uint8)
    )
    write_image(
        root / "Sequence_1" / "depth" / "depth_0.png", np.zeros((48, 64, 3), np.uint8)
    )
    train = data.read_replica(root).train
    with pytest.raises(data.DatasetFormatError, match="single-channel 16-bit PNG"):
        train[0]
    with pytest.raises(ValueError, match="do not match the camera size 64x48"):
        train[1]
