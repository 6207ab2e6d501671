"""The one in-memory form every dataset reader returns.

A :class:`Sequence` holds names, poses and the camera eagerly (small) and loads images
lazily, frame by frame, through a reader-supplied function. A :class:`Dataset` is a set
of named splits ("train", "test") of one scene.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from splatloc_rt.camera import Camera

# A loader returns frame i as (rgb uint8 HxWx3, depth float32 metres HxW, 0 = invalid).
FrameLoader = Callable[[int], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Frame:
    """One RGB-D frame with its pose."""

    name: str
    """Frame name, unique within its sequence (e.g. ``rgb_12``)."""
    rgb: np.ndarray
    """uint8 (H, W, 3)."""
    depth: np.ndarray
    """float32 (H, W), metric planar z in metres, 0 = invalid."""
    camera: Camera
    """Intrinsics and size; ``K`` is ``camera.K``."""
    T_wc: np.ndarray
    """float64 (4, 4) camera-to-world, OpenCV axes. NaN when ``valid`` is False."""
    valid: bool
    """False when the dataset has no usable pose for this frame."""

    @property
    def K(self) -> np.ndarray:
        return self.camera.K


@dataclass(frozen=True)
class Sequence:
    """An ordered list of frames of one camera; images load on access."""

    names: tuple[str, ...]
    T_wc: np.ndarray
    """(N, 4, 4) camera-to-world; rows of invalid frames are NaN."""
    camera: Camera
    loader: FrameLoader = field(repr=False)
    valid: np.ndarray = None  # type: ignore[assignment]
    """(N,) bool; defaults to "pose is finite"."""
    images: tuple[str, ...] | None = None
    """Each frame's colour image as a POSIX path relative to the dataset root
    (``Sequence_2/rgb/rgb_12.png``, ``seq-03/frame-000000.color.png``): the name
    hloc's pose files and COLMAP give a query image. None when the frames are not
    files (rendered on demand); :class:`Dataset` fills it from a file loader."""

    def __post_init__(self) -> None:
        T = np.asarray(self.T_wc, dtype=np.float64)
        if T.ndim != 3 or T.shape[1:] != (4, 4) or T.shape[0] != len(self.names):
            raise ValueError(
                f"T_wc must have shape ({len(self.names)}, 4, 4), got {T.shape}"
            )
        finite = np.all(np.isfinite(T.reshape(len(T), -1)), axis=1)
        valid = finite if self.valid is None else np.asarray(self.valid, bool) & finite
        T = T.copy()
        T[~valid] = np.nan
        object.__setattr__(self, "T_wc", T)
        object.__setattr__(self, "valid", valid)
        object.__setattr__(self, "names", tuple(self.names))
        if self.images is not None:
            images = tuple(str(x) for x in self.images)
            if len(images) != len(self.names):
                raise ValueError(
                    f"images has {len(images)} entries for {len(self.names)} frames"
                )
            object.__setattr__(self, "images", images)

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, i: int) -> Frame:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range for a sequence of {n} frames")
        i %= n
        rgb, depth = (np.asarray(a) for a in self.loader(i))
        hw = (self.camera.height, self.camera.width)
        if rgb.shape != (*hw, 3) or depth.shape != hw:
            raise ValueError(
                f"frame {self.names[i]}: rgb {rgb.shape} / depth {depth.shape} do not "
                f"match the camera size {self.camera.width}x{self.camera.height}"
            )
        if rgb.dtype != np.uint8:
            raise ValueError(f"frame {self.names[i]}: rgb is {rgb.dtype}, not uint8")
        return Frame(
            self.names[i],
            rgb,
            depth.astype(np.float32, copy=False),
            self.camera,
            self.T_wc[i],
            bool(self.valid[i]),
        )

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def image_name(self, i: int) -> str:
        """Frame ``i``'s name in hloc pose files: its image path relative to the
        dataset root, or its frame name when it has no file."""
        return self.images[i] if self.images is not None else self.names[i]

    def subset(self, indices: np.ndarray | list[int] | range) -> Sequence:
        """A view on some frames (e.g. every 5th for training), loading lazily too."""
        idx = np.arange(len(self))[np.asarray(indices, dtype=np.int64)]
        parent = self.loader
        return Sequence(
            tuple(self.names[i] for i in idx),
            self.T_wc[idx],
            self.camera,
            lambda j: parent(int(idx[j])),
            self.valid[idx],
            None if self.images is None else tuple(self.images[i] for i in idx),
        )


@dataclass(frozen=True)
class Dataset:
    """One scene: named splits of frames read from one folder in one format."""

    root: Path
    format: str
    """Reader name, e.g. ``replica``, ``scenes12``, ``tum``."""
    splits: Mapping[str, Sequence]
    """Usually ``train`` and ``test``; single-sequence formats have just ``train``."""

    def __post_init__(self) -> None:
        # image names for hloc: the colour files of a file loader, relative to root
        splits = {}
        for name, seq in self.splits.items():
            files = getattr(seq.loader, "rgb", None)
            if seq.images is None and files is not None and len(files) == len(seq):
                try:
                    images = tuple(
                        Path(f)
                        .resolve()
                        .relative_to(Path(self.root).resolve())
                        .as_posix()
                        for f in files
                    )
                except ValueError:  # a file outside the root: keep frame names
                    images = None
                seq = dataclasses.replace(seq, images=images)
            splits[name] = seq
        object.__setattr__(self, "splits", splits)

    def __getitem__(self, split: str) -> Sequence:
        if split not in self.splits:
            raise KeyError(
                f"{self.format} dataset at {self.root} has splits "
                f"{sorted(self.splits)}, not {split!r}"
            )
        return self.splits[split]

    @property
    def train(self) -> Sequence:
        return self["train"]

    @property
    def test(self) -> Sequence:
        return self["test"]
