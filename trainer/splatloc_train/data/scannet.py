"""ScanNet as exported by SensReader (``SensorData.py``), one scene folder.

::

    color/<i>.jpg                     1296x968 JPEG, i not zero-padded
    depth/<i>.png                     640x480 uint16 mm, 0 = invalid
    pose/<i>.txt                      4x4 T_wc; "-inf" entries mark untracked frames
    intrinsic/intrinsic_depth.txt     4x4 (also intrinsic_color.txt, extrinsic_*.txt)

As NICE-SLAM does, colour is resized to the depth resolution and the depth
intrinsics serve both (colour and depth are registered by the exporter up to the
resolution change). The image size is that of the first depth image. The export is
one sequence with no test split, so the dataset has only "train".
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from splatloc_rt.camera import Camera

from .fileio import (
    RGBDFiles,
    depth_to_uint16,
    existing_dir,
    frames,
    indexed_files,
    intrinsics4,
    matrix_rows,
    read_depth_raw,
    read_matrix_file,
    require_file,
    resize_rgb,
    staged_dir,
    write_image,
)
from .sequence import Dataset, Sequence

COLOR_SIZE = (1296, 968)
"""(width, height) of the colour images the writer produces."""
FOLDERS = ("color", "depth", "pose", "intrinsic")
EXPECTS = "color/<i>.jpg, depth/<i>.png, pose/<i>.txt and intrinsic/intrinsic_depth.txt"


def looks_like(path: Path) -> bool:
    """True when ``path`` is a ScanNet export folder."""
    return all((path / f).is_dir() for f in FOLDERS)


def read_scannet(root: Path | str) -> Dataset:
    """Read a ScanNet export as one "train" sequence at the depth resolution."""
    root = existing_dir(root)
    layout = f"a ScanNet export holds {EXPECTS}"
    poses = indexed_files(root / "pose", "", ".txt", layout)
    index = sorted(poses)
    rgb = [require_file(root / "color" / f"{i}.jpg", layout) for i in index]
    depth = [require_file(root / "depth" / f"{i}.png", layout) for i in index]
    K = read_matrix_file(
        require_file(root / "intrinsic" / "intrinsic_depth.txt", layout)
    )
    h, w = read_depth_raw(depth[0]).shape
    camera = Camera.from_K(K[:3, :3], w, h)
    T_wc = np.stack([read_matrix_file(poses[i]) for i in index])
    loader = RGBDFiles(tuple(rgb), tuple(depth), 1000.0, size=camera.size)
    seq = Sequence(tuple(str(i) for i in index), T_wc, camera, loader)
    return Dataset(root, "scannet", {"train": seq})


def write_scannet(
    root: Path | str, sequence: Sequence, *, progress: bool = False
) -> Path:
    """Write a ScanNet export: colour upscaled to 1296x968 JPEG, depth in mm.

    Invalid poses are written as ``-inf`` like SensReader; extrinsics are identity.
    """
    camera = sequence.camera
    with staged_dir(root, looks_like, "ScanNet") as tmp:
        for f in FOLDERS:
            (tmp / f).mkdir()
        for i, f in frames(sequence, progress, "scannet"):
            write_image(tmp / "color" / f"{i}.jpg", resize_rgb(f.rgb, *COLOR_SIZE))
            write_image(tmp / "depth" / f"{i}.png", depth_to_uint16(f.depth, 1000.0))
            (tmp / "pose" / f"{i}.txt").write_text(matrix_rows(f.T_wc, "-inf"))
        for name, cam in (("color", camera.scaled(*COLOR_SIZE)), ("depth", camera)):
            (tmp / "intrinsic" / f"intrinsic_{name}.txt").write_text(
                matrix_rows(intrinsics4(cam))
            )
            (tmp / "intrinsic" / f"extrinsic_{name}.txt").write_text(
                matrix_rows(np.eye(4))
            )
    return Path(root)
