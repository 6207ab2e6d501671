"""12-Scenes (Stanford, Valentin et al. 2016), one scene folder (``apt1/kitchen``).

::

    info.txt                       "key = value" lines (trailing spaces, "-0" values)
    split.txt                      "sequence0 [frames=357]  [start=0 ; end=356]" ...
    data/frame-%06d.color.jpg      1296x968 JPEG (iPad colour camera)
    data/frame-%06d.depth.png      640x480 uint16 mm (Structure sensor), 0 = invalid
    data/frame-%06d.pose.txt       4x4 T_wc; "INF" entries mark untracked frames

``info.txt`` is parsed by key, never by line position. The first line of ``split.txt``
is the test sequence, the other lines the training sequences (frame ranges inclusive).

Colour and depth share one optical centre (identity extrinsics) and differ only in
resolution, so like SplatLoc we resize colour to the depth resolution (area
averaging) and use the **depth** intrinsics (``m_calibrationDepthIntrinsic``:
572/572/320/240) for both. SplatLoc's own resize ends up bilinear (its
``cv2.INTER_AREA`` lands in the ``dst`` argument); the difference is a slight blur.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from splatloc_rt.camera import Camera

from .fileio import (
    DatasetFormatError,
    RGBDFiles,
    check_splits,
    depth_to_uint16,
    existing_dir,
    frames,
    intrinsics4,
    matrix_rows,
    parse_matrix,
    read_matrix_file,
    require_file,
    resize_rgb,
    single_camera,
    staged_dir,
    write_image,
)
from .sequence import Dataset, Sequence

COLOR_SIZE = (1296, 968)
"""(width, height) of the iPad colour images the writer produces."""
EXPECTS = "info.txt, split.txt and data/frame-%06d.{color.jpg,depth.png,pose.txt}"
LAYOUT = f"a 12-Scenes scene holds {EXPECTS}"
_SPLIT_LINE = re.compile(
    r"sequence(\d+)\s*\[frames=(\d+)\]\s*\[start=(\d+)\s*;\s*end=(\d+)\]"
)


def looks_like(path: Path) -> bool:
    """True when ``path`` is a 12-Scenes scene folder."""
    return (
        all((path / f).is_file() for f in ("info.txt", "split.txt"))
        and (path / "data").is_dir()
    )


def parse_info(path: Path) -> dict[str, str]:
    """``info.txt`` as a dict of stripped ``key = value`` strings."""
    info = {}
    for n, line in enumerate(require_file(path, LAYOUT).read_text().splitlines(), 1):
        if not line.strip():
            continue
        key, sep, value = line.partition("=")
        if not sep:
            raise DatasetFormatError(
                f"{path}:{n}: expected 'key = value', got {line!r}"
            )
        info[key.strip()] = value.strip()
    return info


def _depth_camera(info: dict[str, str], path: Path) -> tuple[Camera, float]:
    try:
        K = parse_matrix(info["m_calibrationDepthIntrinsic"], str(path))
        w, h = int(info["m_depthWidth"]), int(info["m_depthHeight"])
        shift = float(info.get("m_depthShift", "1000"))
    except KeyError as e:
        raise DatasetFormatError(
            f"{path} lacks {e.args[0]}; it needs m_depthWidth, m_depthHeight and "
            "m_calibrationDepthIntrinsic"
        ) from None
    except ValueError as e:
        raise DatasetFormatError(f"{path}: {e}") from None
    return Camera.from_K(K[:3, :3], w, h), shift


def parse_split(path: Path) -> list[range]:
    """Frame ranges of ``split.txt`` lines, the test sequence first."""
    ranges = []
    text = require_file(path, LAYOUT).read_text()
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        m = _SPLIT_LINE.fullmatch(line.strip())
        if not m:
            raise DatasetFormatError(
                f"{path}:{n}: expected 'sequenceN [frames=F]  [start=S ; end=E]', "
                f"got {line!r}"
            )
        ranges.append(range(int(m.group(3)), int(m.group(4)) + 1))
    if not ranges:
        raise DatasetFormatError(f"{path} is empty; its first line is the test range")
    return ranges


def read_scenes12(root: Path | str) -> Dataset:
    """Read a 12-Scenes scene: "test" is split.txt's first line, "train" the rest."""
    root = existing_dir(root)
    camera, shift = _depth_camera(parse_info(root / "info.txt"), root / "info.txt")
    ranges = parse_split(root / "split.txt")
    data = root / "data"
    splits = {}
    for split, parts in (("test", ranges[:1]), ("train", ranges[1:])):
        index = [i for r in parts for i in r]
        if not index:
            continue
        stems = [data / f"frame-{i:06d}" for i in index]
        T_wc = np.stack(
            [
                read_matrix_file(require_file(s.with_suffix(".pose.txt"), LAYOUT))
                for s in stems
            ]
        )
        loader = RGBDFiles(
            tuple(require_file(s.with_suffix(".color.jpg"), LAYOUT) for s in stems),
            tuple(require_file(s.with_suffix(".depth.png"), LAYOUT) for s in stems),
            shift,
            size=camera.size,
        )
        splits[split] = Sequence(tuple(s.name for s in stems), T_wc, camera, loader)
    return Dataset(root, "scenes12", splits)


def _numbers(values: np.ndarray) -> str:
    """Space-separated numbers with a trailing space, integers without a dot."""
    return "".join(
        f"{int(v)} " if float(v).is_integer() else f"{float(v)!r} " for v in values
    )


def write_scenes12(
    root: Path | str, splits: Mapping[str, Sequence], *, progress: bool = False
) -> Path:
    """Write "test" (sequence0) then "train" (sequence1) into one ``data/`` folder.

    Colour is upscaled to 1296x968 (bilinear) and stored as JPEG, with the colour
    intrinsics in info.txt scaled to match; depth stays at the sequence resolution
    in mm. Invalid poses are written as INF, as in the release.
    """
    check_splits(splits, ("test", "train"), "12-Scenes")
    if set(splits) != {"test", "train"}:
        raise ValueError(
            "12-Scenes needs both 'train' and 'test' splits (split.txt's first line "
            "is the test sequence)"
        )
    camera = single_camera(splits, "12-Scenes")
    color = camera.scaled(*COLOR_SIZE)
    identity = "1 0 0 -0 0 1 0 -0 0 0 1 -0 0 0 0 1 "
    counts = {s: len(splits[s]) for s in ("test", "train")}
    with staged_dir(root, looks_like, "12-Scenes") as tmp:
        data = tmp / "data"
        data.mkdir()
        start = 0
        split_lines = []
        for n, split in enumerate(("test", "train")):
            seq = splits[split]
            for i, f in frames(seq, progress, f"12-scenes {split}"):
                stem = data / f"frame-{start + i:06d}"
                write_image(
                    stem.with_suffix(".color.jpg"), resize_rgb(f.rgb, *COLOR_SIZE)
                )
                write_image(
                    stem.with_suffix(".depth.png"), depth_to_uint16(f.depth, 1000.0)
                )
                stem.with_suffix(".pose.txt").write_text(matrix_rows(f.T_wc, "INF"))
            end = start + counts[split] - 1
            split_lines.append(
                f"sequence{n} [frames={counts[split]}]  [start={start} ; end={end}]\n"
            )
            start = end + 1
        info = {
            "m_versionNumber": "2 ",
            "m_sensorName": "StructureSensor ",
            "m_colorWidth": f"{COLOR_SIZE[0]} ",
            "m_colorHeight": f"{COLOR_SIZE[1]} ",
            "m_depthWidth": f"{camera.width} ",
            "m_depthHeight": f"{camera.height} ",
            "m_depthShift": "1000 ",
            "m_calibrationColorIntrinsic": _numbers(intrinsics4(color).ravel()),
            "m_calibrationColorExtrinsic": identity,
            "m_calibrationDepthIntrinsic": _numbers(intrinsics4(camera).ravel()),
            "m_calibrationDepthExtrinsic": identity,
            "m_frames.size": f"{start} ",
        }
        (tmp / "info.txt").write_text("".join(f"{k} = {v}\n" for k, v in info.items()))
        (tmp / "split.txt").write_text("".join(split_lines))
    return Path(root)
