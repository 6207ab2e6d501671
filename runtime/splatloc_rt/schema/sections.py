"""The sections of a map as typed, self-validating dataclasses.

One definition serves both sides of the file: the exporter builds its input from them
(:class:`splatloc_export.pack.MapContents`) and the reader returns them
(:class:`splatloc_rt.mapfile.MapFile`), so a map is checked by the same rules when it
is written and when it is read. Construction raises ValueError naming the field; the
reader turns that into a MapFormatError naming the section.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..camera import Camera

FRAME_NOTE = (
    "World frame in metres; OpenCV camera axes (x right, y down, z forward); "
    "keyframe poses are camera-to-world (T_wc); pixel centres at integer coordinates."
)
"""Default human-readable note stored with the scene box."""

QUANT_LEVELS = 65535
"""Largest quantized position value per axis (uint16)."""

MAX_DESCRIPTOR_DIM = 1024
"""Largest descriptor dimension D (ALIKED's is 128): bounds the decoder's cache."""
MAX_KEYPOINTS = 16384
"""Largest keypoint count an extractor graph may return."""
MAX_INPUT_PIXELS = 4096 * 4096
"""Largest extractor input (width * height): every frame is resized to it."""
MAX_COORDINATE = 1e6
"""Largest absolute world coordinate in metres: positions stay finite and precise
as the float32 the runtime computes in (a 1000 km scene still has ~6 cm float32
spacing)."""

_SHA256 = re.compile(r"[0-9a-f]{64}")
_MAX_SCALE = float(np.finfo(np.float32).max) / 127


def _shape(a: np.ndarray, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    ok = a.ndim == len(shape) and all(
        s is None or s == n for s, n in zip(shape, a.shape, strict=False)
    )
    if not ok:
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    return a


def _floats(value, name: str, shape: tuple, dtypes=(np.float32,)) -> np.ndarray:
    """``value`` as a finite float array of ``shape``; kept as is when its dtype is one
    of ``dtypes``, otherwise converted to the first."""
    a = np.asarray(value)
    if a.dtype not in dtypes:
        if a.dtype.kind not in "fiu":
            raise ValueError(f"{name} must be a float array, got dtype {a.dtype}")
        a = a.astype(dtypes[0])
    _shape(a, name, shape)
    bad = ~np.isfinite(a)
    if bad.any():
        first = np.unravel_index(int(np.argmax(bad)), a.shape)
        raise ValueError(
            f"{name} has {int(bad.sum())} NaN/Inf values (first at index "
            f"{tuple(int(i) for i in first)}); remove or fix them before export"
        )
    return a


def _ints(value, name: str, shape: tuple) -> np.ndarray:
    """``value`` as a uint32 array of ``shape``, refusing values it cannot hold."""
    a = np.asarray(value)
    if a.dtype.kind not in "iu":
        raise ValueError(f"{name} must be an integer array, got dtype {a.dtype}")
    _shape(a, name, shape)
    limit = 2**32
    if a.size:
        lo, hi = int(a.min()), int(a.max())
        if lo < 0 or hi >= limit:
            bad = lo if lo < 0 else hi
            raise ValueError(
                f"{name} holds {bad}, outside the valid range [0, {limit})"
            )
    return a.astype(np.uint32, copy=False)


def _uint(value, name: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if not minimum <= int(value) < 2**32:
        raise ValueError(f"{name} must be in [{minimum}, 2**32), got {value}")
    return int(value)


def _positive_float(value, name: str) -> float:
    if not isinstance(value, (int, float, np.integer, np.floating)) or not (
        math.isfinite(float(value)) and float(value) > 0
    ):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def _text(value, name: str, *, nonempty: bool = True) -> str:
    if not isinstance(value, str) or (nonempty and not value):
        raise ValueError(f"{name} must be a{' non-empty' if nonempty else ''} string")
    return value


def _sha256(value, name: str) -> str:
    if not isinstance(value, str) or not _SHA256.fullmatch(value):
        raise ValueError(f"{name} must be 64 lowercase hex digits, got {value!r}")
    return value


def _coordinates(xyz: np.ndarray, name: str) -> None:
    if np.any(np.abs(xyz) > MAX_COORDINATE):
        raise ValueError(
            f"{name} reaches {float(np.max(np.abs(xyz))):.3g} m, beyond the "
            f"{MAX_COORDINATE:g} m any coordinate may have; re-centre the world frame"
        )


def _bounded(value: int, name: str, limit: int) -> None:
    if value > limit:
        raise ValueError(f"{name} is {value}, more than the {limit} allowed")


def _model(value, name: str) -> bytes | memoryview:
    if not isinstance(value, (bytes, memoryview)) or len(value) == 0:
        raise ValueError(f"{name} must be the non-empty ONNX model as bytes")
    return value


def check_csr(offsets: np.ndarray, total: int, name: str) -> None:
    """Row starts of a CSR list: start at 0, never decrease, end at ``total``."""
    if len(offsets) == 0 or int(offsets[0]) != 0:
        raise ValueError(f"{name} must start at 0")
    if np.any(offsets[1:] < offsets[:-1]):
        row = int(np.argmax(offsets[1:] < offsets[:-1]))
        raise ValueError(f"{name} decreases at row {row}; rows must be consecutive")
    if int(offsets[-1]) != total:
        raise ValueError(
            f"{name} ends at {int(offsets[-1])}, but the list holds {total} entries"
        )


def _rigid(T: np.ndarray, atol: float = 1e-6) -> np.ndarray:
    """Batched form of :func:`splatloc_rt.geometry.is_rigid` (same rule and
    tolerance) for (K, 4, 4) poses: one pose at a time costs 0.2 ms, which dominated
    opening a map of hundreds of keyframes."""
    R = T[:, :3, :3]
    with np.errstate(over="ignore", invalid="ignore"):  # huge finite values -> False
        ortho = np.isclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=atol).all((1, 2))
        det = np.abs(np.linalg.det(R) - 1.0) < atol
    bottom = np.isclose(T[:, 3], [0.0, 0.0, 0.0, 1.0], atol=atol).all(1)
    return ortho & det & bottom


def _set(obj, name: str, value) -> None:
    object.__setattr__(obj, name, value)


def dequantize_positions(q: np.ndarray, origin: np.ndarray, step: np.ndarray):
    """World positions (n, 3) float64 from uint16 grid coordinates."""
    return origin + q.astype(np.float64) * step


@dataclass(frozen=True, eq=False)
class Scene:
    """Axis-aligned scene box in the world frame."""

    box_min: np.ndarray
    """(3,) float64, metres."""
    box_max: np.ndarray
    """(3,) float64, metres, >= box_min."""
    frame_note: str = FRAME_NOTE
    """Free text for humans; the axes and pose conventions are fixed by the format."""

    def __post_init__(self) -> None:
        lo = _floats(self.box_min, "Scene.box_min", (3,), (np.float64,))
        hi = _floats(self.box_max, "Scene.box_max", (3,), (np.float64,))
        if np.any(hi < lo):
            raise ValueError(f"Scene.box_max {hi} must be >= box_min {lo} per axis")
        _coordinates(np.r_[lo, hi], "Scene box")
        _set(self, "box_min", lo)
        _set(self, "box_max", hi)
        _text(self.frame_note, "Scene.frame_note", nonempty=False)


@dataclass(frozen=True, eq=False)
class Landmarks:
    """N landmarks with positions quantized to a uint16 grid per axis."""

    positions_q: np.ndarray
    """(N, 3) uint16 grid coordinates; xyz = origin + q * step."""
    origin: np.ndarray
    """(3,) float64 metres, the world position of q = 0."""
    step: np.ndarray
    """(3,) float64 metres per grid unit, > 0."""
    max_error: float
    """Largest distance between a landmark and its dequantized position (metres)."""
    saliency: np.ndarray
    """(N,) float32 selection saliency H."""
    score: np.ndarray | None = None
    """(N,) float32 landmark (detector) score, or None."""

    def __post_init__(self) -> None:
        q = np.asarray(self.positions_q)
        if q.dtype != np.uint16:
            raise ValueError(f"Landmarks.positions_q must be uint16, got {q.dtype}")
        n = len(_shape(q, "Landmarks.positions_q", (None, 3)))
        if n < 1:
            raise ValueError("Landmarks.positions_q holds no landmarks; need >= 1")
        origin = _floats(self.origin, "Landmarks.origin", (3,), (np.float64,))
        step = _floats(self.step, "Landmarks.step", (3,), (np.float64,))
        with np.errstate(over="ignore"):  # a huge step makes the grid end infinite
            end = origin + QUANT_LEVELS * step
            bound = 0.5 * float(np.linalg.norm(step)) * (1 + 1e-9)
        if np.any(step <= 0) or not np.all(np.isfinite(end)):
            raise ValueError(f"Landmarks.step {step} must be > 0 with a finite grid")
        _coordinates(np.r_[origin, end], "Landmarks grid (origin + 65535 * step)")
        err = float(self.max_error)
        if not 0 <= err <= bound:
            raise ValueError(
                f"Landmarks.max_error {err!r} must be in [0, {bound:.3g}] "
                "(half a grid step)"
            )
        _set(self, "positions_q", q)
        _set(self, "origin", origin)
        _set(self, "step", step)
        _set(self, "max_error", err)
        _set(self, "saliency", _floats(self.saliency, "Landmarks.saliency", (n,)))
        if self.score is not None:
            _set(self, "score", _floats(self.score, "Landmarks.score", (n,)))

    @property
    def count(self) -> int:
        return len(self.positions_q)

    def positions(self, ids: np.ndarray | None = None) -> np.ndarray:
        """World positions (n, 3) float64 of all landmarks or of ``ids``."""
        q = self.positions_q if ids is None else self.positions_q[ids]
        return dequantize_positions(q, self.origin, self.step)


@dataclass(frozen=True, eq=False)
class BakedDescriptors:
    """Local descriptors pre-decoded at the landmarks (section ``descriptors``: row
    i is landmark i), or more descriptors of some of them (``view_descriptors``)."""

    values: np.ndarray
    """(N, D) float32, float16, or int8 (then value = int8 * scale)."""
    scales: np.ndarray | None = None
    """(N,) float32 >= 0 per-vector scales, for int8 values only."""
    landmark_ids: np.ndarray | None = None
    """(N,) uint32 ascending ids of the landmarks the rows describe
    (``view_descriptors`` only; None: row i is landmark i)."""

    def __post_init__(self) -> None:
        v = np.asarray(self.values)
        if v.dtype == np.int8:
            _shape(v, "BakedDescriptors.values", (None, None))
            if v.size and int(v.min()) < -127:
                raise ValueError("BakedDescriptors.values int8 must be in [-127, 127]")
            if self.scales is None:
                raise ValueError("BakedDescriptors.scales are required for int8 values")
            s = _floats(self.scales, "BakedDescriptors.scales", (len(v),))
            if np.any(s < 0) or np.any(s > _MAX_SCALE):
                raise ValueError(
                    f"BakedDescriptors.scales must be in [0, {_MAX_SCALE:.3g}] so that "
                    "127 * scale stays a finite float32"
                )
            _set(self, "scales", s)
        else:
            v = _floats(
                v, "BakedDescriptors.values", (None, None), (np.float32, np.float16)
            )
            if self.scales is not None:
                raise ValueError("BakedDescriptors.scales must be None unless int8")
        if v.shape[0] < 1 or v.shape[1] < 1:
            raise ValueError(
                f"BakedDescriptors.values must be (N>=1, D>=1), got {v.shape}"
            )
        _set(self, "values", v)
        if self.landmark_ids is not None:
            ids = _shape(
                np.asarray(self.landmark_ids), "BakedDescriptors.landmark_ids",
                (len(v),),
            )  # fmt: skip
            if ids.dtype.kind not in "iu" or (ids.size and int(ids.min()) < 0):
                raise ValueError("BakedDescriptors.landmark_ids must be integers >= 0")
            if np.any(np.diff(ids.astype(np.int64)) < 0):
                raise ValueError("BakedDescriptors.landmark_ids must be ascending")
            _set(self, "landmark_ids", ids.astype(np.uint32, copy=False))

    @property
    def precision(self) -> Literal["fp32", "fp16", "int8"]:
        return {"float32": "fp32", "float16": "fp16", "int8": "int8"}[
            self.values.dtype.name
        ]

    @property
    def dim(self) -> int:
        return self.values.shape[1]

    def decode(self, ids: np.ndarray | None = None) -> np.ndarray:
        """Descriptors (n, D) float32 of all landmarks or of ``ids``."""
        v = self.values if ids is None else self.values[ids]
        out = v.astype(np.float32)
        if self.scales is not None:
            out *= (self.scales if ids is None else self.scales[ids])[:, None]
        return out


@dataclass(frozen=True, eq=False)
class DecoderGraph:
    """Descriptor field as ONNX: xyz [B, 3] float32 world metres -> [B, D] float32."""

    model: bytes | memoryview
    """ONNX ModelProto bytes (single file, no external data)."""
    dim: int
    """Descriptor dimension D."""
    input_name: str = "xyz"
    """Name of the graph input."""
    output_name: str = "descriptors"
    """Name of the graph output."""
    opset: int = 18
    """ONNX default-domain opset of the graph."""
    max_batch: int = 0
    """Fixed batch size B of the graph; 0 = dynamic."""

    def __post_init__(self) -> None:
        _model(self.model, "DecoderGraph.model")
        _bounded(
            _uint(self.dim, "DecoderGraph.dim"), "DecoderGraph.dim", MAX_DESCRIPTOR_DIM
        )
        _text(self.input_name, "DecoderGraph.input_name")
        _text(self.output_name, "DecoderGraph.output_name")
        _uint(self.opset, "DecoderGraph.opset")
        _uint(self.max_batch, "DecoderGraph.max_batch", minimum=0)


@dataclass(frozen=True, eq=False)
class ExtractorGraph:
    """Query feature extractor as ONNX, and the input contract the runtime honours:
    image [H, W, C] -> keypoints [K, 2] (x, y px), scores [K], descriptors [K, D]."""

    model: bytes | memoryview
    """ONNX ModelProto bytes (single file, no external data)."""
    model_name: str
    """Extractor name, e.g. ``"aliked-n16"``."""
    weights_sha256: str
    """SHA-256 (64 lowercase hex digits) of the weights baked into the graph."""
    input_width: int
    """Input width in pixels; 0 = any size."""
    input_height: int
    """Input height in pixels; 0 = any size."""
    max_keypoints: int
    """Keypoints the graph returns at most (its top-K)."""
    descriptor_dim: int
    """Descriptor dimension D."""
    pixel_type: Literal["uint8", "float32"] = "float32"
    """Input dtype: uint8 0..255, or float32 pixel / 255."""
    channel_order: Literal["gray", "rgb", "bgr"] = "rgb"
    """Input channels: 1 (gray) or 3 in this order."""
    input_name: str = "image"
    """Name of the graph input."""
    keypoints_output: str = "keypoints"
    """Name of the keypoints output."""
    scores_output: str = "scores"
    """Name of the scores output."""
    descriptors_output: str = "descriptors"
    """Name of the descriptors output."""
    opset: int = 18
    """ONNX default-domain opset of the graph."""

    def __post_init__(self) -> None:
        _model(self.model, "ExtractorGraph.model")
        _text(self.model_name, "ExtractorGraph.model_name")
        _sha256(self.weights_sha256, "ExtractorGraph.weights_sha256")
        w = _uint(self.input_width, "ExtractorGraph.input_width", minimum=0)
        h = _uint(self.input_height, "ExtractorGraph.input_height", minimum=0)
        if (w == 0) != (h == 0):
            raise ValueError(
                "ExtractorGraph input_width and input_height: both 0 or both > 0"
            )
        _bounded(w * h, "ExtractorGraph input_width * input_height", MAX_INPUT_PIXELS)
        k = _uint(self.max_keypoints, "ExtractorGraph.max_keypoints")
        _bounded(k, "ExtractorGraph.max_keypoints", MAX_KEYPOINTS)
        d = _uint(self.descriptor_dim, "ExtractorGraph.descriptor_dim")
        _bounded(d, "ExtractorGraph.descriptor_dim", MAX_DESCRIPTOR_DIM)
        if self.pixel_type not in PIXEL_TYPES:
            raise ValueError(f"ExtractorGraph.pixel_type must be one of {PIXEL_TYPES}")
        if self.channel_order not in CHANNEL_ORDERS:
            raise ValueError(
                f"ExtractorGraph.channel_order must be one of {CHANNEL_ORDERS}"
            )
        names = [self.input_name, self.keypoints_output, self.scores_output]
        names.append(self.descriptors_output)
        for n in names:
            _text(n, "ExtractorGraph input/output names")
        if len(set(names)) != len(names):
            raise ValueError(f"ExtractorGraph input/output names must differ: {names}")
        _uint(self.opset, "ExtractorGraph.opset")


PIXEL_TYPES = ("uint8", "float32")
CHANNEL_ORDERS = ("gray", "rgb", "bgr")


@dataclass(frozen=True, eq=False)
class Keyframes:
    """K mapping keyframes, column-wise."""

    names: tuple[str, ...]
    """(K,) unique frame names."""
    camera_to_world: np.ndarray
    """(K, 4, 4) float64 rigid T_wc."""
    intrinsics: np.ndarray
    """(K, 4) float64 fx, fy, cx, cy in pixels (fx, fy > 0)."""
    image_size: np.ndarray
    """(K, 2) uint32 width, height in pixels (>= 1)."""
    global_descriptors: np.ndarray
    """(K, G) float32 or float16 retrieval descriptors."""
    visible_offsets: np.ndarray
    """(K + 1,) uint32 CSR row starts into ``visible_indices``."""
    visible_indices: np.ndarray
    """(nnz,) uint32 ids of the landmarks each keyframe sees (uint16, as stored,
    in a map whose ids all fit 16 bits)."""

    def __post_init__(self) -> None:
        names = tuple(self.names)
        k = len(names)
        if k < 1 or not all(isinstance(n, str) and n for n in names):
            raise ValueError("Keyframes.names must be >= 1 non-empty strings")
        if len(set(names)) != k:
            raise ValueError("Keyframes.names must be unique")
        T = _floats(
            self.camera_to_world, "Keyframes.camera_to_world", (k, 4, 4), (np.float64,)
        )
        rigid = _rigid(T)
        if not rigid.all():
            i = int(np.argmin(rigid))
            raise ValueError(
                f"Keyframes.camera_to_world[{i}] ({names[i]!r}) is not rigid "
                "(orthonormal rotation with det +1, last row 0 0 0 1)"
            )
        K = _floats(self.intrinsics, "Keyframes.intrinsics", (k, 4), (np.float64,))
        if np.any(K[:, :2] <= 0):
            raise ValueError("Keyframes.intrinsics fx, fy must be > 0")
        size = _ints(self.image_size, "Keyframes.image_size", (k, 2))
        if np.any(size == 0):
            raise ValueError("Keyframes.image_size must be >= 1 pixel")
        g = _floats(
            self.global_descriptors,
            "Keyframes.global_descriptors",
            (k, None),
            (np.float32, np.float16),
        )
        if g.shape[1] < 1:
            raise ValueError("Keyframes.global_descriptors must have G >= 1 columns")
        off = _ints(self.visible_offsets, "Keyframes.visible_offsets", (k + 1,))
        idx = np.asarray(self.visible_indices)
        if not (idx.dtype == np.uint16 and idx.ndim == 1):  # uint16: kept, no copy
            idx = _ints(idx, "Keyframes.visible_indices", (None,))
        check_csr(off, len(idx), "Keyframes.visible_offsets")
        for name, value in [
            ("names", names),
            ("camera_to_world", T),
            ("intrinsics", K),
            ("image_size", size),
            ("global_descriptors", g),
            ("visible_offsets", off),
            ("visible_indices", idx),
        ]:
            _set(self, name, value)

    @property
    def count(self) -> int:
        return len(self.names)

    def camera(self, k: int) -> Camera:
        """Intrinsics and image size of keyframe ``k``."""
        fx, fy, cx, cy = (float(x) for x in self.intrinsics[k])
        w, h = (int(x) for x in self.image_size[k])
        return Camera(fx, fy, cx, cy, w, h)

    def visible(self, k: int) -> np.ndarray:
        """Ids of the landmarks keyframe ``k`` sees."""
        return self.visible_indices[
            self.visible_offsets[k] : self.visible_offsets[k + 1]
        ]


@dataclass(frozen=True, eq=False)
class Retrieval:
    """How global descriptors are computed (``splatloc_rt.retrieval.vlad``)."""

    codebook: np.ndarray
    """(C, D) float32 VLAD centroids; global descriptors have G = C * D."""
    method: Literal["vlad"] = "vlad"
    """Aggregation method; only VLAD exists in schema 1.0."""

    def __post_init__(self) -> None:
        c = _floats(self.codebook, "Retrieval.codebook", (None, None))
        if c.shape[0] < 1 or c.shape[1] < 1:
            raise ValueError(f"Retrieval.codebook must be (C>=1, D>=1), got {c.shape}")
        if self.method != "vlad":
            raise ValueError(f"Retrieval.method must be 'vlad', got {self.method!r}")
        _set(self, "codebook", c)


@dataclass(frozen=True)
class Budgets:
    """Default per-frame budgets the runtime starts from (options may override)."""

    max_keypoints: int = 1024
    """Query keypoints to match (<= the extractor's max_keypoints)."""
    max_candidates: int = 5000
    """Candidate landmarks matched per query."""
    retrieval_top_k: int = 6
    """Keyframes retrieved per query. 6, not 3: views far from the mapping path
    retrieve the keyframes that share them less reliably (room test split 93.3 ->
    96.0 % at 5cm/5deg, viewpoint split 55.3 -> 58.7 %; 10 adds nothing there)."""
    latency_ms: float = 100.0
    """Per-frame latency target in milliseconds."""
    memory_mb: float = 256.0
    """Resident memory target in MiB."""

    def __post_init__(self) -> None:
        _uint(self.max_keypoints, "Budgets.max_keypoints")
        _uint(self.max_candidates, "Budgets.max_candidates")
        _uint(self.retrieval_top_k, "Budgets.retrieval_top_k")
        _set(self, "latency_ms", _positive_float(self.latency_ms, "Budgets.latency_ms"))
        _set(self, "memory_mb", _positive_float(self.memory_mb, "Budgets.memory_mb"))


@dataclass(frozen=True)
class Provenance:
    """Where a map came from."""

    toolkit_version: str
    """Version of the toolkit that wrote the map."""
    source_workspace_hash: str
    """Hex digest identifying the mapping workspace the map was exported from."""
    extractor_name: str
    """Extractor name; equals ExtractorGraph.model_name."""
    weights_sha256: str
    """Extractor weights SHA-256; equals ExtractorGraph.weights_sha256."""
    created_utc: str
    """Creation time, ISO 8601 UTC (e.g. ``2026-01-31T12:00:00Z``)."""

    def __post_init__(self) -> None:
        _text(self.toolkit_version, "Provenance.toolkit_version")
        _text(self.source_workspace_hash, "Provenance.source_workspace_hash")
        _text(self.extractor_name, "Provenance.extractor_name")
        _sha256(self.weights_sha256, "Provenance.weights_sha256")
        _text(self.created_utc, "Provenance.created_utc")


def check_consistent(
    num_landmarks: int,
    descriptors: BakedDescriptors | None,
    decoder: DecoderGraph | None,
    extractor: ExtractorGraph,
    keyframes: Keyframes,
    retrieval: Retrieval,
    budgets: Budgets,
    provenance: Provenance,
    view_descriptors: BakedDescriptors | None = None,
) -> None:
    """Cross-section rules; ValueError naming both sides of the first one broken."""
    d = extractor.descriptor_dim
    if descriptors is None and decoder is None:
        raise ValueError("a map needs baked descriptors, a decoder graph, or both")
    if descriptors is not None:
        if descriptors.values.shape[0] != num_landmarks:
            raise ValueError(
                f"descriptors have {descriptors.values.shape[0]} rows for "
                f"{num_landmarks} landmarks"
            )
        if descriptors.dim != d:
            raise ValueError(f"descriptors have D={descriptors.dim}, extractor D={d}")
        if descriptors.landmark_ids is not None:
            raise ValueError(
                "descriptors carry landmark_ids (only view_descriptors may: the "
                "descriptors section has one row per landmark, in order)"
            )
    if view_descriptors is not None:
        ids = view_descriptors.landmark_ids
        if ids is None:
            raise ValueError("view_descriptors need landmark_ids (whose rows they are)")
        if ids.size and int(ids[-1]) >= num_landmarks:
            raise ValueError(
                f"view_descriptors describe landmark id {int(ids[-1])} but the map "
                f"has {num_landmarks} landmarks"
            )
        if view_descriptors.dim != d:
            raise ValueError(
                f"view_descriptors have D={view_descriptors.dim}, extractor D={d}"
            )
    if decoder is not None and decoder.dim != d:
        raise ValueError(f"decoder has D={decoder.dim}, extractor D={d}")
    if retrieval.codebook.shape[1] != d:
        raise ValueError(
            f"retrieval codebook has D={retrieval.codebook.shape[1]}, extractor D={d}"
        )
    g, kg = retrieval.codebook.size, keyframes.global_descriptors.shape[1]
    if kg != g:
        raise ValueError(f"keyframe global descriptors have G={kg}, codebook C*D={g}")
    idx = keyframes.visible_indices
    if idx.size and int(idx.max()) >= num_landmarks:
        raise ValueError(
            f"keyframes.visible_indices holds landmark id {int(idx.max())} but the map "
            f"has {num_landmarks} landmarks"
        )
    if budgets.max_keypoints > extractor.max_keypoints:
        raise ValueError(
            f"budgets.max_keypoints {budgets.max_keypoints} exceeds the extractor's "
            f"max_keypoints {extractor.max_keypoints}"
        )
    if (provenance.extractor_name, provenance.weights_sha256) != (
        extractor.model_name,
        extractor.weights_sha256,
    ):
        raise ValueError(
            "provenance extractor name/weights differ from the extractor's"
        )
