"""The splatloc-synth command line."""

import json

import pytest

from splatloc_train.data import open_dataset
from splatloc_train.synth.cli import main


def test_cli_writes_a_scene_open_dataset_reads(tmp_path, capsys):
    out = tmp_path / "scene"
    args = [str(out), "--preset", "tiny", "--seed", "1", "--size", "160x120"]
    assert main([*args, "--depth-noise", "kinect", "--overlap", "low", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "frames per sequence: train 40, test 20" in text and "160x120" in text
    assert "ms per frame" in text
    ds = open_dataset(out)
    cam = ds.test.camera
    # --size scales the Replica intrinsics about the pixel corner.
    assert (cam.fx, cam.cx, cam.cy, cam.width, cam.height) == (80, 79.5, 59.5, 160, 120)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["depth_noise"] == "kinect" and meta["overlap"] == "low"
    assert ds.test[0].rgb.shape == (120, 160, 3)


def test_cli_rejects_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main([str(tmp_path / "x"), "--size", "640by480"])
    assert e.value.code == 2
    assert "--size must look like 640x480" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([str(tmp_path / "x"), "--preset", "castle"])
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    assert main([str(other), "--preset", "tiny", "--quiet"]) == 2
    assert "not an empty folder" in capsys.readouterr().err
    assert (other / "keep.txt").read_text() == "mine"


def test_cli_help_names_every_option(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    words = ("--preset", "--seed", "--depth-noise", "--size", "--overlap", "--roll")
    for word in (*words, "tiny"):
        assert word in text
