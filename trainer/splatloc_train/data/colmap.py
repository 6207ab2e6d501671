"""A COLMAP model (text or binary) with a depth-map folder, as 3DGS training data
is usually laid out.

::

    images/<name>                       colour (any name, sub-folders allowed)
    sparse/0/cameras.txt|.bin           one camera: SIMPLE_PINHOLE, PINHOLE,
                                        SIMPLE_RADIAL, RADIAL or OPENCV
    sparse/0/images.txt|.bin            per image: QW QX QY QZ TX TY TZ (world-to-
                                        camera), CAMERA_ID, NAME
    sparse/0/points3D.txt|.bin          not read (the writer writes it empty)
    depth/<name without suffix>.png     16-bit depth in millimetres (``depths/``
                                        is accepted too)

``sparse/`` without the ``0`` level is accepted. COLMAP puts the centre of the top-left
pixel at (0.5, 0.5), we put it at (0, 0): the reader subtracts 0.5 from the principal
point and the writer adds it back. Radial/tangential distortion is removed on read
(:mod:`.undistort`). The images, ordered by name, form one "train" sequence.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import c2w_to_colmap_image, colmap_image_to_c2w

from .fileio import (
    DatasetFormatError,
    RGBDFiles,
    depth_to_uint16,
    existing_dir,
    frames,
    require_file,
    staged_dir,
    write_image,
)
from .sequence import Dataset, Sequence
from .undistort import Distortion, undistorted

EXPECTS = "images/, sparse/0/cameras.txt|.bin and images.txt|.bin, and depth/<name>.png"
MODELS = {
    0: ("SIMPLE_PINHOLE", 3),
    1: ("PINHOLE", 4),
    2: ("SIMPLE_RADIAL", 4),
    3: ("RADIAL", 5),
    4: ("OPENCV", 8),
}
"""COLMAP camera model id -> (name, number of parameters) of the models we read."""
_BY_NAME = {name: (i, n) for i, (name, n) in MODELS.items()}
DEPTH_SCALE = 1000.0


def _model_dir(path: Path) -> Path | None:
    for d in (path / "sparse" / "0", path / "sparse"):
        if any((d / f"cameras.{x}").is_file() for x in ("txt", "bin")):
            return d
    return None


def looks_like(path: Path) -> bool:
    """True when ``path`` holds ``images/`` and a COLMAP model."""
    return (path / "images").is_dir() and _model_dir(path) is not None


def _intrinsics(model: str, p: list[float], w: int, h: int, where: str):
    """(Camera in our pixel convention, Distortion) from COLMAP parameters."""
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        fx = fy = p[0]
        cx, cy = p[1], p[2]
        k = p[3:]
        dist = Distortion(k1=k[0] if k else 0.0, k2=k[1] if len(k) > 1 else 0.0)
    else:  # PINHOLE, OPENCV
        fx, fy, cx, cy = p[:4]
        dist = Distortion(*p[4:8]) if model == "OPENCV" else Distortion()
    try:
        return Camera(fx, fy, cx - 0.5, cy - 0.5, w, h), dist
    except ValueError as e:
        raise DatasetFormatError(f"{where}: {e}") from None


def _lines(path: Path) -> list[str]:
    return [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]


def _read_cameras_txt(path: Path) -> dict[int, tuple[str, int, int, list[float]]]:
    out = {}
    for ln in _lines(path):
        t = ln.split()
        try:
            out[int(t[0])] = (t[1], int(t[2]), int(t[3]), [float(x) for x in t[4:]])
        except (IndexError, ValueError):
            raise DatasetFormatError(f"{path}: bad camera line {ln!r}") from None
    return out


def _read_images_txt(path: Path) -> list[tuple[str, np.ndarray, np.ndarray, int]]:
    lines = _lines(path)
    out = []
    # two lines per image: the pose line, then its 2D points (may be empty, and
    # _lines dropped empty ones, so pose lines are those with 10 tokens whose
    # first is an integer id)
    for ln in lines:
        t = ln.split()
        if len(t) < 10:
            continue
        try:
            int(t[0])
            q = np.array([float(x) for x in t[1:5]])
            tv = np.array([float(x) for x in t[5:8]])
            cam = int(t[8])
        except ValueError:
            continue
        out.append((" ".join(t[9:]), q, tv, cam))
    return out


def _read(f, fmt: str):
    size = struct.calcsize(fmt)
    data = f.read(size)
    if len(data) != size:
        raise DatasetFormatError(f"{f.name}: truncated")
    return struct.unpack(fmt, data)


def _read_cameras_bin(path: Path):
    out = {}
    with open(path, "rb") as f:
        (n,) = _read(f, "<Q")
        for _ in range(n):
            cid, mid, w, h = _read(f, "<iiQQ")
            if mid not in MODELS:
                raise DatasetFormatError(
                    f"{path}: camera model id {mid} is not supported "
                    f"({sorted(n for n, _ in MODELS.values())})"
                )
            name, k = MODELS[mid]
            out[cid] = (name, w, h, list(_read(f, f"<{k}d")))
    return out


def _read_images_bin(path: Path):
    out = []
    with open(path, "rb") as f:
        (n,) = _read(f, "<Q")
        for _ in range(n):
            _, qw, qx, qy, qz, tx, ty, tz, cam = _read(f, "<i7di")
            name = bytearray()
            while (c := f.read(1)) not in (b"\0", b""):
                name += c
            (npts,) = _read(f, "<Q")
            f.seek(24 * npts, 1)
            out.append((name.decode(), np.array([qw, qx, qy, qz]),
                        np.array([tx, ty, tz]), cam))  # fmt: skip
    return out


def read_colmap(root: Path | str) -> Dataset:
    """Read a COLMAP scene with depth maps (see the module docstring)."""
    root = existing_dir(root)
    layout = f"a COLMAP scene holds {EXPECTS}"
    model = _model_dir(root)
    if model is None or not (root / "images").is_dir():
        raise DatasetFormatError(f"{root} is not a COLMAP scene; {layout}")
    binary = (model / "cameras.bin").is_file()
    if binary:
        cams = _read_cameras_bin(model / "cameras.bin")
        images = _read_images_bin(require_file(model / "images.bin", layout))
    else:
        cams = _read_cameras_txt(model / "cameras.txt")
        images = _read_images_txt(require_file(model / "images.txt", layout))
    if not images:
        raise DatasetFormatError(f"{model}: the model has no images")
    used = sorted({c for *_, c in images})
    if len(used) != 1 or used[0] not in cams:
        raise DatasetFormatError(
            f"{model}: the images use cameras {used}; one camera per scene is read "
            f"(defined: {sorted(cams)})"
        )
    name, w, h, params = cams[used[0]]
    if name not in _BY_NAME or len(params) != _BY_NAME[name][1]:
        raise DatasetFormatError(
            f"{model}: camera model {name} with {len(params)} parameters is not "
            f"supported ({', '.join(_BY_NAME)})"
        )
    camera, dist = _intrinsics(name, params, int(w), int(h), str(model))
    images.sort(key=lambda r: r[0])
    depth_dir = next(
        (root / d for d in ("depth", "depths") if (root / d).is_dir()), None
    )
    if depth_dir is None:
        raise DatasetFormatError(f"{root} has no depth/ folder; {layout}")
    rgb = [require_file(root / "images" / n, layout) for n, *_ in images]
    depth = [
        require_file(depth_dir / Path(n).with_suffix(".png"), layout)
        for n, *_ in images
    ]
    seq = Sequence(
        tuple(Path(n).with_suffix("").as_posix() for n, *_ in images),
        colmap_image_to_c2w(
            np.stack([q for _, q, _, _ in images]),
            np.stack([t for _, _, t, _ in images]),
        ),
        camera,
        RGBDFiles(tuple(rgb), tuple(depth), DEPTH_SCALE),
    )
    return Dataset(root, "colmap", {"train": undistorted(seq, dist)})


def write_colmap(
    root: Path | str, sequence: Sequence, *, binary: bool = False,
    progress: bool = False,
) -> Path:  # fmt: skip
    """Write ``images/``, ``depth/`` (16-bit mm) and a text (or binary) COLMAP
    model in ``sparse/0`` with one PINHOLE camera and no 3D points. Frames without
    a pose are left out (a COLMAP model registers posed images only)."""
    sequence = sequence.subset(np.flatnonzero(sequence.valid))
    c = sequence.camera
    params = [c.fx, c.fy, c.cx + 0.5, c.cy + 0.5]
    names = [f"{i:06d}.png" for i in range(len(sequence))]
    q, t = c2w_to_colmap_image(sequence.T_wc)
    with staged_dir(root, looks_like, "COLMAP") as tmp:
        for d in ("images", "depth", "sparse/0"):
            (tmp / d).mkdir(parents=True)
        for i, f in frames(sequence, progress, "colmap"):
            write_image(tmp / "images" / names[i], f.rgb)
            write_image(tmp / "depth" / names[i], depth_to_uint16(f.depth, DEPTH_SCALE))
        m = tmp / "sparse" / "0"
        if binary:
            with open(m / "cameras.bin", "wb") as fh:
                fh.write(struct.pack("<QiiQQ4d", 1, 1, 1, c.width, c.height, *params))
            with open(m / "images.bin", "wb") as fh:
                fh.write(struct.pack("<Q", len(names)))
                for i, n in enumerate(names):
                    fh.write(struct.pack("<i7di", i + 1, *q[i], *t[i], 1))
                    fh.write(n.encode() + b"\0" + struct.pack("<Q", 0))
            (m / "points3D.bin").write_bytes(struct.pack("<Q", 0))
        else:
            (m / "cameras.txt").write_text(
                "# Camera list with one line of data per camera:\n"
                "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
                f"1 PINHOLE {c.width} {c.height} "
                + " ".join(repr(float(p)) for p in params)
                + "\n"
            )
            lines = [
                "# Image list with two lines of data per image:",
                "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
                "#   POINTS2D[] as (X, Y, POINT3D_ID)",
            ]
            for i, n in enumerate(names):
                vals = " ".join(repr(float(x)) for x in (*q[i], *t[i]))
                lines += [f"{i + 1} {vals} 1 {n}", ""]
            (m / "images.txt").write_text("\n".join(lines) + "\n")
            (m / "points3D.txt").write_text(
                "# 3D point list with one line of data per point:\n"
            )
    return Path(root)
