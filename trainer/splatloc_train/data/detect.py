"""``open_dataset``: read any supported layout without naming it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from . import colmap, nerfstudio, niceslam, replica, scannet, scenes7, scenes12, tum
from .fileio import PARTIAL_SUFFIX, DatasetFormatError, existing_dir
from .sequence import Dataset


@dataclass(frozen=True)
class Format:
    """One supported on-disk layout."""

    looks_like: Callable[[Path], bool]
    """Cheap test on a folder's top-level entries."""
    read: Callable[[Path], Dataset]
    """Reader with default options."""
    expects: str
    """The files the layout needs, for error messages."""


FORMATS: dict[str, Format] = {
    "replica": Format(replica.looks_like, replica.read_replica, replica.EXPECTS),
    "niceslam": Format(niceslam.looks_like, niceslam.read_niceslam, niceslam.EXPECTS),
    "scenes12": Format(scenes12.looks_like, scenes12.read_scenes12, scenes12.EXPECTS),
    "scenes7": Format(scenes7.looks_like, scenes7.read_scenes7, scenes7.EXPECTS),
    "tum": Format(tum.looks_like, tum.read_tum, tum.EXPECTS),
    "scannet": Format(scannet.looks_like, scannet.read_scannet, scannet.EXPECTS),
    "nerfstudio": Format(
        nerfstudio.looks_like, nerfstudio.read_nerfstudio, nerfstudio.EXPECTS
    ),
    "colmap": Format(colmap.looks_like, colmap.read_colmap, colmap.EXPECTS),
}
"""Format name (the ``format`` argument and ``Dataset.format``) -> layout."""


def detect_formats(path: Path) -> list[str]:
    """Names of the formats whose layout ``path`` has (usually zero or one)."""
    return [name for name, f in FORMATS.items() if f.looks_like(path)]


def open_dataset(path: Path | str, format: str = "auto") -> Dataset:
    """Read the dataset at ``path``, detecting its layout when ``format="auto"``.

    ``path`` may also be a folder holding exactly one scene (e.g. the output folder
    of the scene generator). Readers with options (TUM's ``max_difference``) are
    called with their defaults; call them directly to change those.
    """
    if format != "auto":
        if format not in FORMATS:
            raise ValueError(
                f"format must be 'auto' or one of {sorted(FORMATS)}, got {format!r}"
            )
        return FORMATS[format].read(Path(path))
    path = Path(path)
    staged = path.with_name(path.name + PARTIAL_SUFFIX)
    if not path.exists() and staged.is_dir():
        raise DatasetFormatError(
            f"{path} does not exist but {staged.name} does: a write was interrupted; "
            "run the writer again"
        )
    existing_dir(path, "path")
    found = detect_formats(path)
    if len(found) == 1:
        return FORMATS[found[0]].read(path)
    if len(found) > 1:
        raise DatasetFormatError(
            f"{path} matches several layouts {found}; pass format= one of them"
        )
    scenes = [
        (child, formats)
        for child in sorted(p for p in path.iterdir() if p.is_dir())
        if not child.name.startswith(".") and not child.name.endswith(PARTIAL_SUFFIX)
        for formats in [detect_formats(child)]
        if formats
    ]
    if len(scenes) == 1 and len(scenes[0][1]) == 1:
        child, (name,) = scenes[0]
        return FORMATS[name].read(child)
    if scenes:
        listed = ", ".join(f"{c.name} ({'/'.join(f)})" for c, f in scenes)
        raise DatasetFormatError(
            f"{path} holds {len(scenes)} scenes: {listed}; open one of them"
        )
    raise DatasetFormatError(
        f"cannot tell the dataset format of {path}: it holds {_listing(path)}, and "
        "no sub-folder is a dataset either. Expected one of:\n"
        + "\n".join(f"  {name}: {f.expects}" for name, f in FORMATS.items())
    )


def _listing(path: Path, limit: int = 10) -> str:
    entries = sorted(p.name + ("/" if p.is_dir() else "") for p in path.iterdir())
    if not entries:
        return "nothing (empty folder)"
    more = f" and {len(entries) - limit} more" if len(entries) > limit else ""
    return ", ".join(entries[:limit]) + more
