"""Replica as released by Semantic-NeRF: the layout SplatLoc trains on, and ours.

::

    <root>/meta.json                      optional: fx fy cx cy width height depth_scale
    <root>/Sequence_1/  (split "train")   Sequence_2/  (split "test")
        rgb/rgb_<i>.png                   8-bit RGB, i not zero-padded
        depth/depth_<i>.png               uint16, metres = value / depth_scale (1000)
        traj_w_c.txt                      one row-major 4x4 T_wc per line, single spaces

Frames are matched to trajectory lines in numeric order of ``i``, as SplatLoc's loader
does. Without ``meta.json`` the camera is Replica's (fx = fy = 320, cx = 319.5,
cy = 239.5, 640x480: habitat's 90 degree hfov). The scene generator writes this layout
too, so one reader serves real and synthetic scenes.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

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
    matrix_line,
    meta_json,
    paired_index,
    read_meta,
    read_trajectory,
    single_camera,
    staged_dir,
    write_image,
)
from .sequence import Dataset, Sequence

FOLDERS = {"train": "Sequence_1", "test": "Sequence_2"}
"""Split name -> sequence folder."""

DEFAULT_CAMERA = Camera(320.0, 320.0, 319.5, 239.5, 640, 480)
DEPTH_SCALE = 1000.0
TRAJECTORY = "traj_w_c.txt"

SEQUENCE_LAYOUT = "rgb/rgb_<i>.png, depth/depth_<i>.png and traj_w_c.txt"
EXPECTS = (
    f"Sequence_1/ and/or Sequence_2/, each with {SEQUENCE_LAYOUT} "
    "(optional meta.json beside them)"
)


def looks_like(path: Path) -> bool:
    """True when ``path`` holds at least one Semantic-NeRF Replica sequence."""
    return any((path / f / TRAJECTORY).is_file() for f in FOLDERS.values())


def read_replica(root: Path | str) -> Dataset:
    """Read a Semantic-NeRF Replica scene (or a generated one) as train/test splits."""
    root = existing_dir(root)
    camera, scale = read_meta(root, DEFAULT_CAMERA, DEPTH_SCALE)
    splits = {
        split: _read_sequence(root / folder, camera, scale)
        for split, folder in FOLDERS.items()
        if (root / folder).is_dir()
    }
    if not splits:
        raise DatasetFormatError(f"{root} is not a Replica scene: expected {EXPECTS}")
    return Dataset(root, "replica", splits)


def _read_sequence(folder: Path, camera: Camera, scale: float) -> Sequence:
    layout = f"a Replica sequence folder holds {SEQUENCE_LAYOUT}"
    rgb = indexed_files(folder / "rgb", "rgb_", ".png", layout)
    depth = indexed_files(folder / "depth", "depth_", ".png", layout)
    T_wc = read_trajectory(folder / TRAJECTORY, layout)
    index = paired_index(rgb, depth, len(T_wc), folder, folder / TRAJECTORY)
    loader = RGBDFiles(
        tuple(rgb[i] for i in index), tuple(depth[i] for i in index), scale
    )
    return Sequence(tuple(f"rgb_{i}" for i in index), T_wc, camera, loader)


def write_replica(
    root: Path | str,
    splits: Mapping[str, Sequence],
    *,
    meta: Mapping[str, object] | None = None,
    progress: bool = False,
) -> Path:
    """Write splits "train" -> Sequence_1 and "test" -> Sequence_2, plus meta.json.

    Frames are pulled from each Sequence one at a time, so a loader that renders on
    demand never has more than one frame in memory. ``meta`` is merged into
    meta.json after the camera fields; a ``depth_scale`` in it sets the depth
    quantization (default 1000, i.e. mm). Invalid poses are written as ``nan``.
    Returns ``root``.
    """
    check_splits(splits, tuple(FOLDERS), "Replica")
    camera = single_camera(splits, "Replica")
    scale = float((meta or {}).get("depth_scale", DEPTH_SCALE))  # type: ignore[arg-type]
    meta_text = meta_json(camera, scale, meta)
    with staged_dir(root, looks_like, "Replica") as tmp:
        for split, seq in splits.items():
            folder = tmp / FOLDERS[split]
            (folder / "rgb").mkdir(parents=True)
            (folder / "depth").mkdir()
            for i, f in frames(seq, progress, f"replica {split}"):
                write_image(folder / "rgb" / f"rgb_{i}.png", f.rgb)
                write_image(
                    folder / "depth" / f"depth_{i}.png", depth_to_uint16(f.depth, scale)
                )
            lines = "".join(matrix_line(T) + "\n" for T in seq.T_wc)
            (folder / TRAJECTORY).write_text(lines)
        (tmp / META_FILE).write_text(meta_text)
    return Path(root)
