"""Semantic-NeRF Replica reader/writer: round trip, numeric order, meta.json, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_data_helpers import (
    assert_depth_quantized,
    assert_poses_equal,
    synthetic_sequence,
)

from splatloc_rt.camera import Camera
from splatloc_train.data import DatasetFormatError, read_replica, write_replica
from splatloc_train.data.fileio import write_image

CAM = Camera(40.0, 41.0, 31.5, 23.5, 64, 48)


def test_round_trip_is_exact(tmp_path):
    train = synthetic_sequence(CAM, 4, seed=1, invalid=(1,))
    test = synthetic_sequence(CAM, 3, seed=2, invalid=())
    out = write_replica(
        tmp_path / "scene",
        {"train": train, "test": test},
        meta={"seed": np.int64(7), "note": "x"},
    )
    assert out == tmp_path / "scene"
    assert not (tmp_path / "scene.partial").exists()
    meta = json.loads((out / "meta.json").read_text())
    assert meta["fx"] == 40.0 and meta["depth_scale"] == 1000.0 and meta["seed"] == 7

    ds = read_replica(out)
    assert ds.format == "replica" and sorted(ds.splits) == ["test", "train"]
    for split, truth in (("train", train), ("test", test)):
        seq = ds[split]
        assert seq.camera == CAM
        assert seq.names == tuple(f"rgb_{i}" for i in range(len(truth)))
        assert_poses_equal(seq, truth)
        for a, b in zip(seq, truth, strict=True):
            np.testing.assert_array_equal(a.rgb, b.rgb)
            assert_depth_quantized(a.depth, b.depth, 1000.0)
    # Exactly the text SplatLoc's np.loadtxt(delimiter=" ") parses: 16 single-spaced.
    line = (out / "Sequence_1" / "traj_w_c.txt").read_text().splitlines()[0]
    assert len(line.split(" ")) == 16 and "  " not in line


def test_defaults_to_replica_camera_and_sorts_numerically(tmp_path):
    seq_dir = tmp_path / "Sequence_1"
    (seq_dir / "rgb").mkdir(parents=True)
    (seq_dir / "depth").mkdir()
    n = 12
    for i in range(n):
        write_image(
            seq_dir / "rgb" / f"rgb_{i}.png", np.full((480, 640, 3), i, np.uint8)
        )
        write_image(
            seq_dir / "depth" / f"depth_{i}.png",
            np.full((480, 640), 1000 + i, np.uint16),
        )
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = np.arange(n)
    (seq_dir / "traj_w_c.txt").write_text(
        "".join(" ".join(f"{x:g}" for x in t.ravel()) + "\n" for t in T)
    )
    seq = read_replica(tmp_path).train
    assert seq.camera == Camera(320, 320, 319.5, 239.5, 640, 480)
    assert seq.names[:3] == ("rgb_0", "rgb_1", "rgb_2") and seq.names[-1] == "rgb_11"
    f = seq[10]  # lexicographic order would put rgb_10 at position 2
    assert f.rgb[0, 0, 0] == 10 and f.depth[0, 0] == np.float32(1.010)
    assert f.T_wc[0, 3] == 10


def test_meta_json_overrides_intrinsics_and_depth_scale(tmp_path):
    seq = synthetic_sequence(CAM, 2, invalid=())
    out = write_replica(tmp_path / "s", {"train": seq}, meta={"depth_scale": 4000})
    ds = read_replica(out)
    assert ds.train.camera == CAM
    assert_depth_quantized(ds.train[0].depth, seq[0].depth, 4000.0)
    meta = json.loads((out / "meta.json").read_text())
    meta.update(fx=55.5, cy=20.0, extra_key=[1, 2])
    (out / "meta.json").write_text(json.dumps(meta))
    cam = read_replica(out).train.camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (55.5, 41.0, 31.5, 20.0)


def test_writer_rejects_contradicting_meta_and_foreign_folders(tmp_path):
    seq = synthetic_sequence(CAM, 2)
    with pytest.raises(ValueError, match="meta\\['fx'\\]"):
        write_replica(tmp_path / "a", {"train": seq}, meta={"fx": 1.0})
    with pytest.raises(ValueError, match="not \\['val'\\]"):
        write_replica(tmp_path / "a", {"val": seq})
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / "thesis.tex").write_text("precious")
    with pytest.raises(FileExistsError, match="not an empty folder"):
        write_replica(tmp_path / "home", {"train": seq})
    assert (tmp_path / "home" / "thesis.tex").read_text() == "precious"


def test_rewrite_replaces_and_interrupted_write_leaves_no_dataset(tmp_path):
    out = write_replica(tmp_path / "s", {"train": synthetic_sequence(CAM, 3)})
    write_replica(out, {"train": synthetic_sequence(CAM, 2)})
    assert len(read_replica(out).train) == 2

    def broken(i):
        if i == 1:
            raise KeyboardInterrupt
        return synthetic_sequence(CAM, 3).loader(i)

    seq = synthetic_sequence(CAM, 3)
    bad = type(seq)(seq.names, seq.T_wc, CAM, broken)
    with pytest.raises(KeyboardInterrupt):
        write_replica(tmp_path / "t", {"train": bad})
    assert not (tmp_path / "t").exists() and not (tmp_path / "t.partial").exists()
    assert len(read_replica(out).train) == 2


def test_bad_folders_fail_with_clear_messages(tmp_path):
    out = write_replica(tmp_path / "s", {"train": synthetic_sequence(CAM, 3)})
    traj = out / "Sequence_1" / "traj_w_c.txt"
    lines = traj.read_text().splitlines()
    traj.write_text("\n".join([lines[0], "1 2 three", lines[2]]) + "\n")
    with pytest.raises(DatasetFormatError, match=r"traj_w_c.txt:2: expected 16"):
        read_replica(out)
    traj.write_text("\n".join(lines[:2]) + "\n")
    with pytest.raises(DatasetFormatError, match="2 poses but there are 3 frames"):
        read_replica(out)
    for p in (out / "Sequence_1" / "depth").iterdir():
        p.unlink()
    (out / "Sequence_1" / "depth").rmdir()
    with pytest.raises(DatasetFormatError, match=r"missing folder .*depth"):
        read_replica(out)
    with pytest.raises(DatasetFormatError, match="does not exist"):
        read_replica(tmp_path / "nope")
    with pytest.raises(DatasetFormatError, match="not a Replica scene"):
        read_replica(tmp_path)
    (out / "meta.json").write_text('{"fx": "big"}')
    with pytest.raises(DatasetFormatError, match="fx must be a number"):
        read_replica(out)
