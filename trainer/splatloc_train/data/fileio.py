"""File plumbing shared by the dataset readers and writers.

Images go through OpenCV (BGR on disk, RGB at our API), depth through 16-bit PNGs with
a per-format scale, poses through text matrices written with ``repr`` (full float64
precision, single spaces). Writers build a whole dataset in ``<root>.partial`` and
rename it into place, so an interrupted write never leaves a folder that a reader
takes for a complete dataset.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from splatloc_rt.camera import Camera
from splatloc_rt.cli_support import progress as progress_bar

from .sequence import Frame, Sequence

PARTIAL_SUFFIX = ".partial"
"""Suffix of the staging folder a writer fills before renaming it into place."""

META_FILE = "meta.json"
"""Sidecar with camera fields and depth_scale, for formats without intrinsics files."""

CAMERA_FIELDS = ("fx", "fy", "cx", "cy", "width", "height")


class DatasetFormatError(ValueError):
    """A dataset folder or file does not have the layout its reader expects."""


# ---------------------------------------------------------------- folders and names


def existing_dir(path: Path | str, what: str = "root") -> Path:
    """``path`` as a Path, or a clear error when it is not a folder."""
    p = Path(path)
    if not p.is_dir():
        state = "is a file" if p.exists() else "does not exist"
        raise DatasetFormatError(f"{what} {p} {state}; pass a dataset folder")
    return p


def require_file(path: Path, layout: str) -> Path:
    """``path`` if it is a file, else an error naming it and the expected layout."""
    if not path.is_file():
        raise DatasetFormatError(f"missing {path}; {layout}")
    return path


def indexed_files(
    folder: Path, prefix: str, suffix: str, layout: str
) -> dict[int, Path]:
    """Files ``<prefix><int><suffix>`` in ``folder`` keyed by their integer.

    Callers sort the keys, which gives numeric order (rgb_2 before rgb_10) whether or
    not the numbers are zero-padded.
    """
    if not folder.is_dir():
        raise DatasetFormatError(f"missing folder {folder}; {layout}")
    pattern = re.compile(re.escape(prefix) + r"(\d+)" + re.escape(suffix) + r"\Z")
    found = {}
    with os.scandir(folder) as entries:
        for e in entries:
            m = pattern.match(e.name)
            if m:
                found[int(m.group(1))] = Path(e.path)
    if not found:
        raise DatasetFormatError(f"no {prefix}<i>{suffix} files in {folder}; {layout}")
    return found


def paired_index(
    rgb: dict[int, Path], depth: dict[int, Path], n_poses: int, where: Path, traj: Path
) -> list[int]:
    """Sorted frame numbers present as both colour and depth, one pose per frame."""
    index = sorted(rgb)
    if sorted(depth) != index:
        odd = sorted(set(rgb) ^ set(depth))[:5]
        raise DatasetFormatError(
            f"{where}: colour and depth files have different frame numbers "
            f"(e.g. {odd}); every frame needs both"
        )
    if n_poses != len(index):
        raise DatasetFormatError(
            f"{traj} has {n_poses} poses but there are {len(index)} frames; "
            "one line per frame is required"
        )
    return index


# ------------------------------------------------------------------------ poses


def parse_number(token: str) -> float:
    """A float, also in the spellings datasets use for invalid values.

    12-Scenes writes ``INF`` (and MSVC-era files ``-1.#INF``/``1.#IND``); ScanNet
    writes ``-inf``. All of these become non-finite, which marks the frame invalid.
    """
    try:
        return float(token)
    except ValueError:
        t = token.upper()
        if "INF" in t:
            return float("-inf") if t.startswith("-") else float("inf")
        if "IND" in t or "NAN" in t:
            return float("nan")
        raise


def parse_matrix(text: str, where: str) -> np.ndarray:
    """A 4x4 matrix from 16 whitespace-separated numbers (row-major)."""
    tokens = text.split()
    if len(tokens) != 16:
        raise DatasetFormatError(
            f"{where}: expected 16 numbers (a row-major 4x4 matrix), got {len(tokens)}"
        )
    try:
        values = [parse_number(t) for t in tokens]
    except ValueError as e:
        raise DatasetFormatError(f"{where}: cannot parse a number: {e}") from None
    return np.array(values, dtype=np.float64).reshape(4, 4)


def read_matrix_file(path: Path) -> np.ndarray:
    """One 4x4 matrix stored in a text file (any line layout)."""
    return parse_matrix(path.read_text(), str(path))


def read_trajectory(path: Path, layout: str) -> np.ndarray:
    """(N, 4, 4) from a file of one row-major 4x4 matrix per non-empty line."""
    require_file(path, layout)
    poses = [
        parse_matrix(line, f"{path}:{n}")
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if line.strip()
    ]
    return np.stack(poses) if poses else np.zeros((0, 4, 4))


def matrix_line(T: np.ndarray, sep: str = " ") -> str:
    """16 numbers of a 4x4 matrix on one line, full precision (non-finite -> nan)."""
    return sep.join(repr(float(x)) for x in np.asarray(T, dtype=np.float64).ravel())


def matrix_rows(T: np.ndarray, invalid: str = "nan") -> str:
    """A 4x4 matrix as four text lines; a non-finite one is written as ``invalid``."""
    T = np.asarray(T, dtype=np.float64)
    if not np.all(np.isfinite(T)):
        return "\n".join(" ".join([invalid] * 4) for _ in range(4)) + "\n"
    return "\n".join(" ".join(repr(float(x)) for x in row) for row in T) + "\n"


def intrinsics4(camera: Camera) -> np.ndarray:
    """The 4x4 intrinsic matrix 12-Scenes and ScanNet store (K padded with I)."""
    K4 = np.eye(4)
    K4[:3, :3] = camera.K
    return K4


# ------------------------------------------------------------------- images, depth


def read_rgb(path: Path) -> np.ndarray:
    """uint8 RGB (H, W, 3) from any image file OpenCV reads."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DatasetFormatError(f"cannot read image {path} (missing or corrupt)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def read_depth_raw(path: Path) -> np.ndarray:
    """uint16 (H, W) depth PNG exactly as stored."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DatasetFormatError(f"cannot read depth image {path} (missing or corrupt)")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DatasetFormatError(
            f"depth image {path} must be a single-channel 16-bit PNG, got "
            f"{raw.dtype} with shape {raw.shape}"
        )
    return raw


def depth_to_uint16(
    depth: np.ndarray, scale: float, max_value: int = 65535
) -> np.ndarray:
    """Metres -> stored integers ``round(z * scale)`` clipped to [0, max_value].

    0 stays 0 (invalid). Depth beyond ``max_value / scale`` saturates.
    """
    q = np.rint(np.asarray(depth, dtype=np.float64) * scale)
    return np.clip(q, 0, max_value).astype(np.uint16)


def uint16_to_depth(
    raw: np.ndarray, scale: float, invalid: int | None = None
) -> np.ndarray:
    """Stored integers -> float32 metres; 0 and ``invalid`` (e.g. 65535) become 0."""
    depth = (raw.astype(np.float64) / scale).astype(np.float32)
    if invalid is not None:
        depth[raw == invalid] = 0.0
    return depth


def write_image(path: Path, image: np.ndarray, jpeg_quality: int = 95) -> None:
    """Write an RGB uint8 (or uint16 single-channel) image; format from the suffix."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if path.suffix == ".jpg" else []
    ok, buf = cv2.imencode(path.suffix, image, params)
    if not ok:
        raise OSError(f"OpenCV could not encode {path}")
    path.write_bytes(buf.tobytes())


def resize_rgb(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    """Resize colour to (width, height): area averaging down, bilinear up."""
    if rgb.shape[1] == width and rgb.shape[0] == height:
        return rgb
    down = width < rgb.shape[1]
    interp = cv2.INTER_AREA if down else cv2.INTER_LINEAR
    return cv2.resize(rgb, (width, height), interpolation=interp)


@dataclass(frozen=True)
class RGBDFiles:
    """A picklable :data:`FrameLoader` over per-frame colour and depth files."""

    rgb: tuple[Path, ...]
    """Colour file of each frame (PNG or JPEG)."""
    depth: tuple[Path, ...]
    """16-bit depth PNG of each frame."""
    depth_scale: float
    """Stored value per metre (1000 for mm, 5000 TUM, 6553.5 NICE-SLAM)."""
    invalid_depth: int | None = None
    """A stored value meaning "no depth" besides 0 (7-Scenes: 65535)."""
    size: tuple[int, int] | None = None
    """(width, height) to resize colour to, for formats whose colour and depth
    cameras differ in resolution (12-Scenes, ScanNet); None keeps it."""

    def __call__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        rgb = read_rgb(self.rgb[i])
        if self.size is not None:
            rgb = resize_rgb(rgb, *self.size)
        raw = read_depth_raw(self.depth[i])
        return rgb, uint16_to_depth(raw, self.depth_scale, self.invalid_depth)


# ---------------------------------------------------------------- meta.json sidecar


def read_meta(root: Path, camera: Camera, depth_scale: float) -> tuple[Camera, float]:
    """Override a format's default camera and depth scale with ``root/meta.json``.

    Any of fx, fy, cx, cy, width, height, depth_scale may be present; other keys are
    ignored (the generator stores seeds and statistics there).
    """
    path = root / META_FILE
    if not path.is_file():
        return camera, depth_scale
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetFormatError(f"{path} is not valid JSON: {e}") from None
    if not isinstance(meta, dict):
        raise DatasetFormatError(f"{path} must hold a JSON object")
    fields = {k: getattr(camera, k) for k in CAMERA_FIELDS}
    for key in (*CAMERA_FIELDS, "depth_scale"):
        if key in meta and (
            isinstance(meta[key], bool) or not isinstance(meta[key], (int, float))
        ):
            raise DatasetFormatError(
                f"{path}: {key} must be a number, got {meta[key]!r}"
            )
    fields.update({k: meta[k] for k in CAMERA_FIELDS if k in meta})
    try:
        camera = Camera(**fields)
    except ValueError as e:
        raise DatasetFormatError(f"{path}: {e}") from None
    scale = float(meta.get("depth_scale", depth_scale))
    if not scale > 0:
        raise DatasetFormatError(f"{path}: depth_scale must be > 0, got {scale}")
    return camera, scale


def meta_json(
    camera: Camera, depth_scale: float, extra: Mapping[str, object] | None = None
) -> str:
    """meta.json text: camera fields and depth_scale first, then ``extra``.

    ``extra`` may repeat a camera field only with the same value; numpy scalars and
    arrays in it are written as numbers and lists.
    """
    fields: dict[str, object] = {k: getattr(camera, k) for k in CAMERA_FIELDS}
    fields["depth_scale"] = float(depth_scale)
    for key, value in (extra or {}).items():
        if key in fields and float(value) != fields[key]:  # type: ignore[arg-type]
            raise ValueError(
                f"meta[{key!r}] = {value!r} contradicts the value written "
                f"({fields[key]!r}); drop it from meta or change the sequence camera"
            )
    merged = {**fields, **{k: v for k, v in (extra or {}).items() if k not in fields}}
    return json.dumps(merged, indent=2, default=_json_default) + "\n"


def _json_default(obj: object) -> object:
    if isinstance(obj, (np.generic, np.ndarray)):
        return obj.tolist()
    if isinstance(obj, Path):
        return obj.as_posix()
    raise TypeError(f"meta value of type {type(obj).__name__} is not JSON-serializable")


# ----------------------------------------------------------------------- writing


def single_camera(splits: Mapping[str, Sequence], fmt: str) -> Camera:
    """The camera every split shares (formats with one intrinsics file need it)."""
    if not splits:
        raise ValueError("splits is empty; pass at least one Sequence")
    cameras = {s.camera for s in splits.values()}
    if len(cameras) != 1:
        raise ValueError(
            f"{fmt} stores one camera per scene but the splits have {len(cameras)} "
            "different cameras; resample them to one camera or write them separately"
        )
    return cameras.pop()


def check_splits(
    splits: Mapping[str, Sequence], allowed: tuple[str, ...], fmt: str
) -> None:
    """Error unless every split name is one the format can store."""
    bad = sorted(set(splits) - set(allowed))
    if bad:
        raise ValueError(
            f"{fmt} stores splits {list(allowed)}, not {bad}; rename the splits"
        )
    if not splits:
        raise ValueError("splits is empty; pass at least one Sequence")


def frames(seq: Sequence, progress: bool, desc: str) -> Iterator[tuple[int, Frame]]:
    """Frames of ``seq`` one at a time (it may render on demand), validated."""
    it = range(len(seq))
    for i in progress_bar(it, desc=desc, unit="frame") if progress else it:
        f = seq[i]
        seq.camera.check_image(f.rgb, f"rgb of frame {f.name!r}")
        seq.camera.check_depth(f.depth, f"depth of frame {f.name!r}")
        yield i, f


@contextmanager
def staged_dir(root: Path | str, looks_like: Callable[[Path], bool], fmt: str):
    """Yield ``<root>.partial`` to fill; on success it replaces ``root``.

    An existing ``root`` is replaced only when it is empty or already a dataset of
    this format, never an unrelated folder. On an exception the staging folder is
    removed; after a hard kill it stays behind under a name no reader accepts.
    """
    root = Path(root)
    if root.exists() and not (
        root.is_dir() and (not any(root.iterdir()) or looks_like(root))
    ):
        raise FileExistsError(
            f"{root} exists and is not an empty folder or a {fmt} dataset; remove it "
            "or choose another output path"
        )
    tmp = root.with_name(root.name + PARTIAL_SUFFIX)
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if root.exists():
        old = root.with_name(root.name + ".old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(root, old)
        os.replace(tmp, root)
        shutil.rmtree(old)
    else:
        os.replace(tmp, root)
