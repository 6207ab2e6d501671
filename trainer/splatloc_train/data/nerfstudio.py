"""nerfstudio ``transforms.json`` with depth, as ``ns-process-data`` and most 3DGS /
NeRF tools write it.

::

    transforms.json      fl_x fl_y cx cy w h (camera_model PINHOLE or OPENCV with
                         k1 k2 p1 p2), frames: [{file_path, depth_file_path,
                         transform_matrix}], optional train_filenames / val_filenames
                         / test_filenames, optional depth_unit_scale_factor
    images/<name>.png    colour
    depth/<name>.png     16-bit depth, stored value x depth_unit_scale_factor = metres
                         (nerfstudio's default factor 1e-3: millimetres)

``transform_matrix`` is camera-to-world in OpenGL/Blender axes (x right, y up, z
backward); the reader converts it to our OpenCV axes (y down, z forward), the
writer converts back. nerfstudio's ``cx, cy`` are COLMAP's (the top-left pixel's
centre at (0.5, 0.5)): the reader subtracts 0.5, the writer adds it. Frames named in
``test_filenames`` (else ``val_filenames``) form the "test" split, the others
"train". An OPENCV camera's distortion is removed on read (:mod:`.undistort`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import c2w_opencv_to_opengl, c2w_opengl_to_opencv

from .fileio import (
    DatasetFormatError,
    RGBDFiles,
    depth_to_uint16,
    existing_dir,
    frames,
    require_file,
    single_camera,
    staged_dir,
    write_image,
)
from .sequence import Dataset, Sequence
from .undistort import Distortion, undistorted

TRANSFORMS = "transforms.json"
EXPECTS = (
    "transforms.json (fl_x, fl_y, cx, cy, w, h, frames with file_path, "
    "depth_file_path and transform_matrix)"
)
DEPTH_UNIT = 1e-3
"""nerfstudio's default ``depth_unit_scale_factor`` (stored millimetres)."""


def looks_like(path: Path) -> bool:
    """True when ``path`` holds a nerfstudio ``transforms.json``."""
    return (path / TRANSFORMS).is_file()


def _number(meta: Mapping, key: str, where: Path) -> float:
    v = meta.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise DatasetFormatError(f"{where}: {key} must be a number, got {v!r}")
    return float(v)


def read_nerfstudio(root: Path | str) -> Dataset:
    """Read a nerfstudio scene with depth (see the module docstring)."""
    root = existing_dir(root)
    path = require_file(root / TRANSFORMS, f"a nerfstudio scene holds {EXPECTS}")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetFormatError(f"{path} is not valid JSON: {e}") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("frames"), list):
        raise DatasetFormatError(f"{path} must hold an object with a frames list")
    if not meta["frames"]:
        raise DatasetFormatError(f"{path} lists no frames")
    per_frame = [k for k in ("fl_x", "w") if k in meta["frames"][0]]
    if per_frame:
        raise DatasetFormatError(
            f"{path}: per-frame intrinsics are not supported (one camera per scene)"
        )
    fx, fy, cx, cy = (_number(meta, k, path) for k in ("fl_x", "fl_y", "cx", "cy"))
    w, h = int(_number(meta, "w", path)), int(_number(meta, "h", path))
    model = meta.get("camera_model", "OPENCV")
    if model not in ("PINHOLE", "OPENCV", "SIMPLE_PINHOLE"):
        raise DatasetFormatError(
            f"{path}: camera_model {model!r} is not supported (PINHOLE or OPENCV)"
        )
    dist = Distortion(*(float(meta.get(k, 0.0)) for k in ("k1", "k2", "p1", "p2")))
    if any(float(meta.get(k, 0.0)) for k in ("k3", "k4")):
        raise DatasetFormatError(f"{path}: k3/k4 distortion is not supported")
    try:
        camera = Camera(fx, fy, cx - 0.5, cy - 0.5, w, h)
    except ValueError as e:
        raise DatasetFormatError(f"{path}: {e}") from None
    unit = (
        _number(meta, "depth_unit_scale_factor", path)
        if ("depth_unit_scale_factor" in meta)
        else DEPTH_UNIT
    )
    rgb, depth, T_wc, names = [], [], [], []
    for k, fr in enumerate(meta["frames"]):
        where = f"{path} frames[{k}]"
        if "depth_file_path" not in fr:
            raise DatasetFormatError(f"{where} has no depth_file_path; depth is needed")
        T = np.asarray(fr.get("transform_matrix"), dtype=np.float64)
        if T.shape != (4, 4):
            raise DatasetFormatError(f"{where}: transform_matrix must be 4x4")
        rgb.append(require_file(root / fr["file_path"], f"{where} names it"))
        depth.append(require_file(root / fr["depth_file_path"], f"{where} names it"))
        T_wc.append(c2w_opengl_to_opencv(T))
        names.append(Path(fr["file_path"]).stem)
    files = [Path(fr["file_path"]).as_posix() for fr in meta["frames"]]
    test_names = meta.get("test_filenames") or meta.get("val_filenames") or []
    test_set = {Path(n).as_posix() for n in test_names}
    is_test = np.array([f in test_set for f in files])
    loader = RGBDFiles(tuple(rgb), tuple(depth), 1.0 / unit)
    seq = Sequence(tuple(names), np.stack(T_wc), camera, loader, images=tuple(files))
    if not is_test.any():
        return Dataset(root, "nerfstudio", {"train": undistorted(seq, dist)})
    splits = {
        split: undistorted(seq.subset(np.flatnonzero(mask)), dist)
        for split, mask in (("train", ~is_test), ("test", is_test))
        if mask.any()
    }
    return Dataset(root, "nerfstudio", splits)


def write_nerfstudio(
    root: Path | str,
    splits: Mapping[str, Sequence] | Sequence,
    *,
    progress: bool = False,
) -> Path:
    """Write ``transforms.json`` + ``images/`` + ``depth/`` (16-bit mm PNG); the
    "test" split's frames are listed in ``test_filenames``. Frames without a pose
    are left out (nerfstudio has no such frame), as the TUM writer does."""
    if isinstance(splits, Sequence):
        splits = {"train": splits}
    bad = sorted(set(splits) - {"train", "test"})
    if bad:
        raise ValueError(f"nerfstudio stores splits train and test, not {bad}")
    camera = single_camera(splits, "nerfstudio")
    out_frames, tests = [], []
    with staged_dir(root, looks_like, "nerfstudio") as tmp:
        (tmp / "images").mkdir()
        (tmp / "depth").mkdir()
        for split, seq in splits.items():
            seq = seq.subset(np.flatnonzero(seq.valid))
            for i, f in frames(seq, progress, "nerfstudio"):
                name = f"{split}_{i:05d}"
                image = f"images/{name}.png"
                write_image(tmp / image, f.rgb)
                write_image(tmp / f"depth/{name}.png", depth_to_uint16(f.depth, 1000))
                out_frames.append(
                    {
                        "file_path": image,
                        "depth_file_path": f"depth/{name}.png",
                        "transform_matrix": c2w_opencv_to_opengl(f.T_wc).tolist(),
                    }
                )
                if split == "test":
                    tests.append(image)
        meta = {
            "camera_model": "PINHOLE",
            "fl_x": camera.fx,
            "fl_y": camera.fy,
            "cx": camera.cx + 0.5,
            "cy": camera.cy + 0.5,
            "w": camera.width,
            "h": camera.height,
            "depth_unit_scale_factor": DEPTH_UNIT,
            "frames": out_frames,
        }
        if tests:
            meta["test_filenames"] = tests
            meta["train_filenames"] = [
                f["file_path"] for f in out_frames if f["file_path"] not in tests
            ]
        (tmp / TRANSFORMS).write_text(json.dumps(meta, indent=1))
    return Path(root)
