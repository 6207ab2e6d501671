"""7-Scenes (Microsoft, Shotton et al. 2013), one scene folder such as ``chess``.

::

    TrainSplit.txt, TestSplit.txt        lines "sequence1" ... -> folders seq-01 ...
    seq-XX/frame-%06d.color.png          640x480 RGB
    seq-XX/frame-%06d.depth.png          640x480 uint16 mm, 65535 = invalid
    seq-XX/frame-%06d.pose.txt           4x4 T_wc of the depth camera

Each split concatenates its sequences; frame names are ``seq-XX/frame-XXXXXX``.
The release has no calibration: the camera defaults to the depth sensor's
585/585/320/240, which ``meta.json`` beside the splits overrides.

Registration caveat: colour and depth come from the Kinect's two cameras and are
*not* registered; the pose is the depth camera's. Pairing a colour pixel with the
depth at the same pixel is off by the Kinect baseline (a few pixels, more near the
camera). Like most 7-Scenes users we accept that; ACE's "calibrated" depth
re-projects depth into colour with a fixed extrinsic instead.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from splatloc_rt.camera import Camera

from .fileio import (
    META_FILE,
    DatasetFormatError,
    RGBDFiles,
    check_splits,
    depth_to_uint16,
    existing_dir,
    frames,
    indexed_files,
    matrix_rows,
    meta_json,
    read_matrix_file,
    read_meta,
    require_file,
    single_camera,
    staged_dir,
    write_image,
)
from .sequence import Dataset, Sequence

DEFAULT_CAMERA = Camera(585.0, 585.0, 320.0, 240.0, 640, 480)
DEPTH_SCALE = 1000.0
INVALID_DEPTH = 65535
SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt"}
WRITTEN_AS = {"train": 1, "test": 2}
"""Sequence number the writer gives each split (seq-01, seq-02)."""
EXPECTS = (
    "TrainSplit.txt and/or TestSplit.txt naming sequences, and seq-XX/ folders with "
    "frame-%06d.{color.png,depth.png,pose.txt}"
)
_SEQUENCE = re.compile(r"sequence(\d+)", re.IGNORECASE)


def looks_like(path: Path) -> bool:
    """True when ``path`` is a 7-Scenes scene folder.

    A split file alone is not enough: ScanNet-style exports of other datasets
    (PNeRFLoc's) carry TrainSplit.txt too, but no ``seq-XX/`` folders.
    """
    return any((path / f).is_file() for f in SPLIT_FILES.values()) and any(
        p.is_dir() for p in path.glob("seq-*")
    )


def _sequence_folders(path: Path) -> list[str]:
    folders = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        m = _SEQUENCE.fullmatch(line.strip())
        if not m:
            raise DatasetFormatError(f"{path}:{n}: expected 'sequenceN', got {line!r}")
        folders.append(f"seq-{int(m.group(1)):02d}")
    return folders


def read_scenes7(root: Path | str) -> Dataset:
    """Read a 7-Scenes scene; TrainSplit.txt/TestSplit.txt give "train"/"test"."""
    root = existing_dir(root)
    camera, scale = read_meta(root, DEFAULT_CAMERA, DEPTH_SCALE)
    splits = {}
    for split, name in SPLIT_FILES.items():
        if not (root / name).is_file():
            continue
        names, rgb, depth, T_wc = [], [], [], []
        for folder in _sequence_folders(root / name):
            layout = f"{root / name} names {folder}, which needs {EXPECTS}"
            stems = indexed_files(root / folder, "frame-", ".pose.txt", layout)
            for i in sorted(stems):
                stem = root / folder / f"frame-{i:06d}"
                names.append(f"{folder}/{stem.name}")
                rgb.append(require_file(stem.with_suffix(".color.png"), layout))
                depth.append(require_file(stem.with_suffix(".depth.png"), layout))
                T_wc.append(read_matrix_file(stems[i]))
        if not names:
            raise DatasetFormatError(f"{root / name} names no sequences")
        loader = RGBDFiles(tuple(rgb), tuple(depth), scale, INVALID_DEPTH)
        splits[split] = Sequence(tuple(names), np.stack(T_wc), camera, loader)
    if not splits:
        raise DatasetFormatError(f"{root} is not a 7-Scenes scene: expected {EXPECTS}")
    return Dataset(root, "scenes7", splits)


def write_scenes7(
    root: Path | str, splits: Mapping[str, Sequence], *, progress: bool = False
) -> Path:
    """Write "train" as seq-01 and "test" as seq-02, plus meta.json with the camera.

    Depth is mm with 65535 reserved for invalid, so valid depth saturates at
    65.534 m. The release has no invalid poses; ours are written as nan rows.
    """
    check_splits(splits, tuple(SPLIT_FILES), "7-Scenes")
    camera = single_camera(splits, "7-Scenes")
    with staged_dir(root, looks_like, "7-Scenes") as tmp:
        for split, seq in splits.items():
            n = WRITTEN_AS[split]
            folder = tmp / f"seq-{n:02d}"
            folder.mkdir()
            for i, f in frames(seq, progress, f"7-scenes {split}"):
                stem = folder / f"frame-{i:06d}"
                write_image(stem.with_suffix(".color.png"), f.rgb)
                raw = depth_to_uint16(f.depth, DEPTH_SCALE, INVALID_DEPTH - 1)
                raw[raw == 0] = INVALID_DEPTH
                write_image(stem.with_suffix(".depth.png"), raw)
                stem.with_suffix(".pose.txt").write_text(matrix_rows(f.T_wc))
            (tmp / SPLIT_FILES[split]).write_text(f"sequence{n}\n")
        (tmp / META_FILE).write_text(meta_json(camera, DEPTH_SCALE))
    return Path(root)
