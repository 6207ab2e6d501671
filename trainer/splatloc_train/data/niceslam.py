"""Replica as released by NICE-SLAM / iMAP (``Replica.zip``), also read by MonoGS.

::

    Replica/cam_params.json   {"camera": {"w", "h", "fx", "fy", "cx", "cy", "scale"}}
    Replica/<scene>/results/frame%06d.jpg   colour JPEG
    Replica/<scene>/results/depth%06d.png   uint16, metres = value / scale (6553.5)
    Replica/<scene>/traj.txt                one row-major 4x4 T_wc per line, OpenCV axes

``cam_params.json`` is read beside the scene first, then one level up (where the
release keeps it); without either the release's camera is used (1200x680,
fx = fy = 600, cx = 599.5, cy = 339.5). The layout is one SLAM sequence with no test
split, so the dataset has only "train".
"""

from __future__ import annotations

import json
from pathlib import Path

from splatloc_rt.camera import Camera

from .fileio import (
    DatasetFormatError,
    RGBDFiles,
    depth_to_uint16,
    existing_dir,
    frames,
    indexed_files,
    matrix_line,
    paired_index,
    read_trajectory,
    staged_dir,
    write_image,
)
from .sequence import Dataset, Sequence

DEFAULT_CAMERA = Camera(600.0, 600.0, 599.5, 339.5, 1200, 680)
DEPTH_SCALE = 6553.5
CAM_PARAMS = "cam_params.json"
EXPECTS = (
    "results/frame%06d.jpg, results/depth%06d.png and traj.txt "
    "(cam_params.json beside or one level up)"
)


def looks_like(path: Path) -> bool:
    """True when ``path`` is a NICE-SLAM Replica scene folder."""
    return (path / "traj.txt").is_file() and (path / "results").is_dir()


def _read_cam_params(root: Path) -> tuple[Camera, float]:
    for path in (root / CAM_PARAMS, root.parent / CAM_PARAMS):
        if path.is_file():
            break
    else:
        return DEFAULT_CAMERA, DEPTH_SCALE
    try:
        cam = json.loads(path.read_text())["camera"]
        camera = Camera(cam["fx"], cam["fy"], cam["cx"], cam["cy"], cam["w"], cam["h"])
        scale = float(cam["scale"])
    except json.JSONDecodeError as e:
        raise DatasetFormatError(f"{path} is not valid JSON: {e}") from None
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetFormatError(
            f'{path} must hold {{"camera": {{"w", "h", "fx", "fy", "cx", "cy", '
            f'"scale"}}}} with numbers: {type(e).__name__} {e}'
        ) from None
    return camera, scale


def read_niceslam(root: Path | str) -> Dataset:
    """Read one NICE-SLAM Replica scene as a single "train" sequence."""
    root = existing_dir(root)
    camera, scale = _read_cam_params(root)
    layout = f"a NICE-SLAM Replica scene holds {EXPECTS}"
    rgb = indexed_files(root / "results", "frame", ".jpg", layout)
    depth = indexed_files(root / "results", "depth", ".png", layout)
    T_wc = read_trajectory(root / "traj.txt", layout)
    index = paired_index(rgb, depth, len(T_wc), root / "results", root / "traj.txt")
    loader = RGBDFiles(
        tuple(rgb[i] for i in index), tuple(depth[i] for i in index), scale
    )
    seq = Sequence(tuple(f"frame{i:06d}" for i in index), T_wc, camera, loader)
    return Dataset(root, "niceslam", {"train": seq})


def write_niceslam(
    root: Path | str, sequence: Sequence, *, progress: bool = False
) -> Path:
    """Write one sequence in the NICE-SLAM layout with ``cam_params.json`` beside it.

    Colour is JPEG (quality 95), so it round-trips only approximately; depth is
    quantized to 1/6553.5 m (saturating at 10 m). Invalid poses are written as nan.
    """
    camera = sequence.camera
    params = {
        "camera": {
            "w": camera.width,
            "h": camera.height,
            "fx": camera.fx,
            "fy": camera.fy,
            "cx": camera.cx,
            "cy": camera.cy,
            "scale": DEPTH_SCALE,
        }
    }
    with staged_dir(root, looks_like, "NICE-SLAM Replica") as tmp:
        (tmp / "results").mkdir()
        for i, f in frames(sequence, progress, "niceslam"):
            write_image(tmp / "results" / f"frame{i:06d}.jpg", f.rgb)
            write_image(
                tmp / "results" / f"depth{i:06d}.png",
                depth_to_uint16(f.depth, DEPTH_SCALE),
            )
        (tmp / CAM_PARAMS).write_text(json.dumps(params, indent=2) + "\n")
        (tmp / "traj.txt").write_text(
            "".join(matrix_line(T) + "\n" for T in sequence.T_wc)
        )
    return Path(root)
