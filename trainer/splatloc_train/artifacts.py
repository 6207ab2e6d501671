"""The workspace's array files as typed, self-validating artifacts.

One frozen dataclass per ``<name>.npz`` (README, "Workspace layout"): the trainer
builds and saves them, later stages and the exporter load them, so a file is checked
by the same rules when it is written and when it is read (as a map's sections are,
:mod:`splatloc_rt.schema.sections`). Construction raises :class:`WorkspaceError`
naming the file, the field and the problem. Arrays are kept as given: their dtypes
are the file's. The loaders of what is not an array file (the field's weights, the
alpha features with their Gaussians) are here too, so nothing reads a workspace
through the trainer's pipeline module.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from .workspace import Workspace, WorkspaceError

if TYPE_CHECKING:
    from .field import DescriptorField


def _array(kinds: str, *shape: int | str, finite: bool = True) -> dict[str, Any]:
    """Field metadata: an array whose dtype kind is one of ``kinds`` (numpy's
    letters) and whose shape is ``shape``: a number is that length, a letter the same
    length wherever it appears in the artifact; float arrays must be finite unless
    ``finite`` is False."""
    return {"kinds": kinds, "shape": shape, "finite": finite}


def _check_array(
    name: str, a: Any, f: dataclasses.Field, dims: dict[str, tuple[int, str]]
) -> None:
    """``a`` is what field ``f``'s metadata says (:func:`_array`); ``dims`` holds the
    length each letter had in the fields checked before."""
    kinds, shape = f.metadata["kinds"], f.metadata["shape"]
    if not isinstance(a, np.ndarray) or a.dtype.kind not in kinds:
        got = a.dtype if isinstance(a, np.ndarray) else type(a).__name__
        raise WorkspaceError(f"{name} must be a {kinds!r}-kind array, got {got}")
    if a.ndim != len(shape):
        raise WorkspaceError(f"{name} must have {len(shape)} axes, got {a.shape}")
    for axis, (want, n) in enumerate(zip(shape, a.shape, strict=True)):
        if isinstance(want, int) and n != want:
            raise WorkspaceError(f"{name} axis {axis} must be {want}, got {n}")
        if isinstance(want, str):
            first = dims.setdefault(want, (n, f.name))
            if first[0] != n:
                raise WorkspaceError(
                    f"{name} has {n} along {want}, {first[1]} has {first[0]}"
                )
    if f.metadata["finite"] and a.dtype.kind == "f" and not np.isfinite(a).all():
        raise WorkspaceError(f"{name} holds NaN or Inf values")


class _Artifact:
    """Validation, save and load shared by the artifacts below."""

    FILE: ClassVar[str]
    """The file's name without ``.npz``."""

    def __post_init__(self) -> None:
        dims: dict[str, tuple[int, str]] = {}
        for f in dataclasses.fields(self):
            _check_array(f"{self.FILE}.npz {f.name}", getattr(self, f.name), f, dims)
        self._check()

    def _check(self) -> None:
        """Rules across fields (none unless an artifact says so)."""

    def _csr(self, offsets: str, values: str, rows: int) -> None:
        """``offsets`` are the row starts of ``values``: ``rows + 1`` of them from 0,
        never decreasing, ending at ``len(values)``."""
        o = getattr(self, offsets)
        n = len(getattr(self, values))
        if len(o) != rows + 1 or (len(o) and (o[0] != 0 or o[-1] != n)):
            raise WorkspaceError(
                f"{self.FILE}.npz {offsets} must be {rows + 1} row starts from 0 to "
                f"{n}, got {len(o)} ending at {o[-1] if len(o) else None}"
            )
        if np.any(np.diff(o.astype(np.int64)) < 0):
            raise WorkspaceError(f"{self.FILE}.npz {offsets} must never decrease")

    def save(self, ws: Workspace) -> str:
        """Write the file atomically; returns its name (for the stage record)."""
        arrays = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return ws.save_arrays(self.FILE, **arrays)

    @classmethod
    def load(cls, ws: Workspace):
        """Read and validate the file (WorkspaceError names what is wrong)."""
        arrays = ws.load_arrays(cls.FILE)
        want = [f.name for f in dataclasses.fields(cls)]
        if sorted(arrays) != sorted(want):
            raise WorkspaceError(
                f"workspace {ws.root}: {cls.FILE}.npz holds {sorted(arrays)}, not "
                f"{sorted(want)}; re-run `splatloc-train` into a new folder"
            )
        try:
            return cls(**arrays)
        except WorkspaceError as e:
            raise WorkspaceError(
                f"workspace {ws.root}: {e}; re-run `splatloc-train` into a new folder"
            ) from None


@dataclass(frozen=True)
class Keypoints(_Artifact):
    """Every point the keyframes spawned (stage ``observe``)."""

    FILE: ClassVar[str] = "keypoints"
    xyz: np.ndarray = field(metadata=_array("f", "P", 3))
    """World position in metres."""
    score: np.ndarray = field(metadata=_array("f", "P"))
    """Extractor score at the spawning pixel."""
    is_key: np.ndarray = field(metadata=_array("b", "P"))
    """True for key points (score above ``key_score_threshold``)."""
    uv: np.ndarray = field(metadata=_array("f", "P", 2))
    """Spawning pixel."""
    keyframe: np.ndarray = field(metadata=_array("iu", "P"))
    """Index of the spawning keyframe (into ``Observations.keyframe_index``)."""


@dataclass(frozen=True)
class Surface(_Artifact):
    """The fused surface mesh and its descriptors (stage ``observe``)."""

    FILE: ClassVar[str] = "surface"
    vertices: np.ndarray = field(metadata=_array("f", "V", 3))
    faces: np.ndarray = field(metadata=_array("iu", "F", 3))
    normals: np.ndarray = field(metadata=_array("f", "V", 3, finite=False))
    """As marching cubes gave them (no stage reads them, none checks them)."""
    descriptors: np.ndarray = field(metadata=_array("f", "V", "D"))
    colors: np.ndarray = field(metadata=_array("u", "V", 3))
    valid: np.ndarray = field(metadata=_array("b", "V"))
    """False where a vertex got no descriptor."""

    def box(self, margin: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box around the surface, grown by ``margin`` metres: the
        field's domain and the map's scene box."""
        p = self.vertices.astype(np.float64)
        return p.min(0) - margin, p.max(0) + margin

    def _check(self) -> None:
        if self.faces.size and not 0 <= self.faces.min() <= self.faces.max() < len(
            self.vertices
        ):
            raise WorkspaceError("surface.npz faces index past its vertices")


@dataclass(frozen=True)
class Samples(_Artifact):
    """Surface samples the field is distilled on (stage ``observe``)."""

    FILE: ClassVar[str] = "samples"
    points: np.ndarray = field(metadata=_array("f", "S", 3))
    descriptors: np.ndarray = field(metadata=_array("f", "S", "D"))
    """Fused descriptor at each point."""


@dataclass(frozen=True)
class Observations(_Artifact):
    """The keyframes and their sparse keypoint descriptors (stage ``observe``)."""

    FILE: ClassVar[str] = "observations"
    keyframe_index: np.ndarray = field(metadata=_array("iu", "K"))
    """Training-frame index of each keyframe."""
    local_descriptors: np.ndarray = field(metadata=_array("f", "L", "D"))
    """Sparse keypoint descriptors of every keyframe, keyframe after keyframe."""
    local_offsets: np.ndarray = field(metadata=_array("iu", "K1"))
    """Row starts of each keyframe's descriptors (K + 1)."""

    def _check(self) -> None:
        self._csr("local_offsets", "local_descriptors", len(self.keyframe_index))


@dataclass(frozen=True)
class Landmarks(_Artifact):
    """The selected landmarks (stage ``landmarks``)."""

    FILE: ClassVar[str] = "landmarks"
    point_index: np.ndarray = field(metadata=_array("iu", "N"))
    """Row of each landmark in ``Keypoints``."""
    xyz: np.ndarray = field(metadata=_array("f", "N", 3))
    descriptors: np.ndarray = field(metadata=_array("f", "N", "D"))
    """Fused descriptor (mean of the nearest surface samples)."""
    saliency: np.ndarray = field(metadata=_array("f", "N"))
    score: np.ndarray = field(metadata=_array("f", "N"))
    """Extractor score at the spawning pixel."""
    n_views: np.ndarray = field(metadata=_array("iu", "N"))
    """Keyframes that see the landmark."""


@dataclass(frozen=True)
class Keyframes(_Artifact):
    """The keyframe database (stage ``keyframes``)."""

    FILE: ClassVar[str] = "keyframes"
    names: np.ndarray = field(metadata=_array("U", "K"))
    T_wc: np.ndarray = field(metadata=_array("f", "K", 4, 4))
    intrinsics: np.ndarray = field(metadata=_array("f", 4))
    """fx, fy, cx, cy of every keyframe."""
    size: np.ndarray = field(metadata=_array("iu", 2))
    """Width, height of every keyframe."""
    global_descriptors: np.ndarray = field(metadata=_array("f", "K", "G"))
    codebook: np.ndarray = field(metadata=_array("f", "C", "D"))
    visible_offsets: np.ndarray = field(metadata=_array("iu", "K1"))
    """Row starts of each keyframe's visible landmarks (K + 1)."""
    visible_indices: np.ndarray = field(metadata=_array("iu", "E"))

    def _check(self) -> None:
        self._csr("visible_offsets", "visible_indices", len(self.names))


@dataclass(frozen=True)
class LandmarkViews(_Artifact):
    """Landmark descriptors merged with their orbits' and the close-ups' own
    (stage ``novel_views``)."""

    FILE: ClassVar[str] = "landmark_views"
    descriptors: np.ndarray = field(metadata=_array("f", "N", "D"))
    counts: np.ndarray = field(metadata=_array("iu", "Y", "N"))
    """Renders that gave each landmark a descriptor, per orbit (yaw)."""
    close_ups: np.ndarray = field(metadata=_array("f", "C", "N", "D"))
    """Each landmark's descriptor per close-up (unit; zero where none saw it)."""
    close_up_counts: np.ndarray = field(metadata=_array("iu", "C", "N"))
    """Renders that gave each landmark a close-up descriptor."""


@dataclass(frozen=True)
class GaussianFeatures(_Artifact):
    """Alpha-blended latents of the Gaussians (stage ``gaussian_features``)."""

    FILE: ClassVar[str] = "gaussian_features"
    latent: np.ndarray = field(metadata=_array("f", "G", "k"))
    mean: np.ndarray = field(metadata=_array("f", "D"))
    basis: np.ndarray = field(metadata=_array("f", "k", "D"))


def load_field(ws: Workspace) -> DescriptorField:
    """The distilled descriptor field of a workspace, ready for evaluation.

    ``field.pt`` is read with ``weights_only=True``: plain tensors, lists and
    numbers only, so a crafted file cannot run code when a workspace is exported.
    """
    import pickle

    import torch

    from .field import DescriptorField, FieldConfig

    ws.stage_record("field")
    path = ws.path("field.pt")
    try:
        blob = torch.load(path, weights_only=True)
    except pickle.UnpicklingError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(
            f"{path} is not a plain-tensor field checkpoint (it holds pickled "
            f"objects: {first[:160]}); re-run the field stage (splatloc-train)"
        ) from None
    net = DescriptorField(
        np.asarray(blob["box_min"], np.float64),
        np.asarray(blob["box_max"], np.float64),
        blob["descriptor_dim"],
        FieldConfig(**blob["config"]),
    )
    net.load_state_dict(blob["state_dict"])
    return net.eval()


def load_alpha_features(ws: Workspace) -> tuple[Any, Any]:
    """(Gaussian model, alpha features) of a workspace whose Gaussians were
    trained."""
    from .gaussians.features import AlphaFeatures
    from .gaussians.ply import read_gaussians_ply

    rec = ws.stage_record("gaussian_features")
    if rec.get("skipped"):
        raise ValueError(
            "the workspace has no Gaussians: train it with a gaussians preset "
            "(splatloc-train --gaussians fast) for alpha-blended features"
        )
    a = GaussianFeatures.load(ws)
    feats = AlphaFeatures(
        latent=a.latent.astype(np.float32),
        mean=a.mean,
        basis=a.basis,
        explained_variance=rec["explained_variance"],
        render_cosine=rec["render_cosine"],
        downscale=rec["config"]["alpha_features"]["downscale"],
    )
    return read_gaussians_ply(ws.path("gaussians.ply")), feats


def _landmark_views(ws: Workspace) -> LandmarkViews | None:
    """Stage ``novel_views``'s output, None when the stage is absent or skipped;
    WorkspaceError when it ran on older landmarks."""
    if not ws.has_stage("novel_views"):
        return None
    rec = ws.stage_record("novel_views")
    upstream = {k: v for k, v in rec["config"].items() if k != "novel_views"}
    if upstream != ws.stage_record("keyframes")["config"]:
        raise WorkspaceError(
            f"workspace {ws.root}: the novel_views stage predates its landmarks; "
            "re-run `splatloc-train` to finish it"
        )
    return None if rec.get("skipped") else LandmarkViews.load(ws)


def landmark_descriptors(ws: Workspace) -> np.ndarray:
    """The landmarks' fused descriptors (float32, unit), merged with their novel
    views' when the workspace has them (stage ``novel_views``)."""
    views = _landmark_views(ws)
    if views is not None:
        return views.descriptors.astype(np.float32)
    return Landmarks.load(ws).descriptors.astype(np.float32)


def close_up_descriptors(ws: Workspace) -> tuple[np.ndarray, np.ndarray] | None:
    """(descriptors (M, D) float32, ascending landmark ids (M,)) of the landmarks'
    close-ups (stage ``novel_views``), one row per close-up that saw a landmark;
    None without them."""
    v = _landmark_views(ws)
    if v is None:
        return None
    layer, ids = np.nonzero(v.close_up_counts > 0)
    if len(ids) == 0:
        return None
    order = np.lexsort((layer, ids))
    layer, ids = layer[order], ids[order]
    return v.close_ups[layer, ids].astype(np.float32), ids.astype(np.uint32)
