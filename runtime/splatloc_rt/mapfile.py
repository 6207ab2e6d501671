"""Reader and validator of ``.slmap`` map files: the runtime's trust boundary.

A map may be truncated, corrupted or hostile, the FlatBuffers Python runtime has no
verifier, and the stages downstream index arrays with the file's ids and offsets
without checking them again. So
:meth:`MapFile.open` checks everything before it returns: size and trailer, file
identifier, the whole-file and per-section CRC-32s, versions, enum values, every array
length against its count, every index range, finite floats, rigid poses and the
consistency between sections. Any failure is a :class:`MapFormatError` that names the
section and the problem. Big arrays are zero-copy, read-only numpy views into the
file's bytes; positions and descriptors are dequantized on demand.

The file is read into process memory once, not memory-mapped: a mapped file that is
truncated while a map is open kills the process with SIGBUS, and one rewritten in
place would change under the validated views. The copy costs one read of the file:
on a 7.2 MB map, open-and-validate takes 2-5 ms longer than mapped (9-14 ms against
6-12 ms, depending on the machine's load), and both add 9 MB resident (validation
touches every mapped page), but the copy is private memory the kernel cannot drop
under pressure (``benchmarks/bench_mapopen.py``).
Only regular files are opened, without blocking on a FIFO.

The section types (:mod:`splatloc_rt.schema.sections`, re-exported here) validate
themselves on construction; the exporter builds maps from the same types. Byte layout
and versioning rules: ``docs/slmap_format.md``.

Imports flatbuffers and numpy only (no torch, onnx or trainer/exporter code).
"""

from __future__ import annotations

import itertools
import os
import stat
import struct
from os import PathLike

import numpy as np

from .schema import (
    FILE_IDENTIFIER,
    OPTIONAL_SECTIONS,
    SCHEMA_VERSION,
    SECTIONS,
    TRAILER,
    TRAILER_MAGIC,
    camel,
    crc32,
    parse_version,
)
from .schema.generated import slmap_generated as fb
from .schema.sections import (
    FRAME_NOTE,
    QUANT_LEVELS,
    BakedDescriptors,
    Budgets,
    DecoderGraph,
    ExtractorGraph,
    Keyframes,
    Landmarks,
    Provenance,
    Retrieval,
    Scene,
    check_consistent,
    check_csr,
    dequantize_positions,
)

__all__ = [
    "FRAME_NOTE",
    "QUANT_LEVELS",
    "BakedDescriptors",
    "Budgets",
    "DecoderGraph",
    "ExtractorGraph",
    "Keyframes",
    "Landmarks",
    "MapFile",
    "MapFormatError",
    "Provenance",
    "Retrieval",
    "Scene",
    "check_consistent",
    "dequantize_positions",
]


class MapFormatError(ValueError):
    """The map file is truncated, corrupted, hostile or of an incompatible version."""


_MALFORMED = (UnicodeDecodeError, TypeError, IndexError, OverflowError, struct.error)
"""What the generated accessors raise on offsets that point nowhere sensible."""
_LOW_LEVEL = (ValueError, *_MALFORMED)
_PRECISION_STEMS = {
    fb.Precision.Float32: "_f32",
    fb.Precision.Float16: "_f16",
    fb.Precision.Int8: "_i8",
}
_PIXEL_TYPE = {fb.PixelType.UInt8: "uint8", fb.PixelType.Float32: "float32"}
_CHANNEL_ORDER = {
    fb.ChannelOrder.Gray: "gray",
    fb.ChannelOrder.RGB: "rgb",
    fb.ChannelOrder.BGR: "bgr",
}


def _vec(table, field: str, length: int | None = None, *, required: bool = True):
    """Zero-copy view of a vector field, or None when absent and optional."""
    stem = camel(field)
    if getattr(table, stem + "IsNone")():
        if required:
            raise ValueError(f"{field} is missing")
        return None
    a = getattr(table, stem + "AsNumpy")()
    if length is not None and len(a) != length:
        raise ValueError(f"{field} has {len(a)} values, expected {length}")
    return a


def _absent(table, *fields: str) -> None:
    for f in fields:
        if not getattr(table, camel(f) + "IsNone")():
            raise ValueError(
                f"{f} is present but not allowed with the stored precision"
            )


def _str(raw, field: str) -> str:
    if raw is None:
        raise ValueError(f"{field} is missing")
    return raw.decode("utf-8")


def _vec3(v, field: str) -> np.ndarray:
    if v is None:
        raise ValueError(f"{field} is missing")
    return np.array([v.X(), v.Y(), v.Z()], np.float64)


def _enum(value: int, mapping: dict, field: str):
    if value not in mapping:
        raise ValueError(f"{field} has unknown value {value} (from a newer writer?)")
    return mapping[value]


def _require(value: int, expected: int, field: str, meaning: str) -> None:
    if value != expected:
        raise ValueError(
            f"{field} is {value}; this reader supports {expected} ({meaning})"
        )


def _decode_scene(t: fb.Scene) -> Scene:
    _require(t.CameraAxes(), fb.CameraAxes.OpenCV, "camera_axes", "OpenCV")
    _require(
        t.PoseConvention(), fb.PoseConvention.CameraToWorld, "pose_convention", "T_wc"
    )
    note = t.FrameNote()
    return Scene(
        _vec3(t.BoxMin(), "box_min"),
        _vec3(t.BoxMax(), "box_max"),
        "" if note is None else note.decode("utf-8"),
    )


def _decode_landmarks(t: fb.Landmarks) -> Landmarks:
    n = t.Count()
    return Landmarks(
        positions_q=_vec(t, "positions_q", 3 * n).reshape(n, 3),
        origin=_vec3(t.Origin(), "origin"),
        step=_vec3(t.Step(), "step"),
        max_error=t.MaxError(),
        saliency=_vec(t, "saliency", n),
        score=_vec(t, "score", n, required=False),
    )


def _decode_descriptors(t: fb.Descriptors) -> BakedDescriptors:
    n, d = t.Count(), t.Dim()
    suffix = _enum(t.Precision(), _PRECISION_STEMS, "precision")
    _absent(t, *("values" + s for s in _PRECISION_STEMS.values() if s != suffix))
    values = _vec(t, "values" + suffix, n * d).reshape(n, d)
    if suffix == "_f16":
        values = values.view(np.float16)
    ids = _vec(t, "landmark_ids", n, required=False)
    if suffix == "_i8":
        return BakedDescriptors(values, _vec(t, "scales", n), ids)
    _absent(t, "scales")
    return BakedDescriptors(values, landmark_ids=ids)


def _decode_decoder(t: fb.Decoder) -> DecoderGraph:
    return DecoderGraph(
        model=memoryview(_vec(t, "model")),
        dim=t.Dim(),
        input_name=_str(t.InputName(), "input_name"),
        output_name=_str(t.OutputName(), "output_name"),
        opset=t.Opset(),
        max_batch=t.MaxBatch(),
    )


def _decode_extractor(t: fb.Extractor) -> ExtractorGraph:
    return ExtractorGraph(
        model=memoryview(_vec(t, "model")),
        model_name=_str(t.ModelName(), "model_name"),
        weights_sha256=_str(t.WeightsSha256(), "weights_sha256"),
        input_width=t.InputWidth(),
        input_height=t.InputHeight(),
        max_keypoints=t.MaxKeypoints(),
        descriptor_dim=t.DescriptorDim(),
        pixel_type=_enum(t.PixelType(), _PIXEL_TYPE, "pixel_type"),
        channel_order=_enum(t.ChannelOrder(), _CHANNEL_ORDER, "channel_order"),
        input_name=_str(t.InputName(), "input_name"),
        keypoints_output=_str(t.KeypointsOutput(), "keypoints_output"),
        scores_output=_str(t.ScoresOutput(), "scores_output"),
        descriptors_output=_str(t.DescriptorsOutput(), "descriptors_output"),
        opset=t.Opset(),
    )


def _decode_keyframes(t: fb.Keyframes) -> Keyframes:
    k, g = t.Count(), t.GlobalDim()
    name_off = _vec(t, "name_offsets", k + 1)
    blob = _vec(t, "names_utf8")
    check_csr(name_off, len(blob), "name_offsets")
    raw = blob.tobytes()  # names are small; decoding needs bytes anyway
    names = tuple(raw[a:b].decode("utf-8") for a, b in itertools.pairwise(name_off))
    p = t.GlobalPrecision()
    if p not in (fb.Precision.Float32, fb.Precision.Float16):
        raise ValueError(
            f"global_precision has unknown value {p} (Float32/Float16 only)"
        )
    suffix = _PRECISION_STEMS[p]
    _absent(t, "global_f16" if suffix == "_f32" else "global_f32")
    glob = _vec(t, "global" + suffix, k * g).reshape(k, g)
    nnz_off = _vec(t, "visible_offsets", k + 1)
    return Keyframes(
        names=names,
        camera_to_world=_vec(t, "camera_to_world", 16 * k).reshape(k, 4, 4),
        intrinsics=_vec(t, "intrinsics", 4 * k).reshape(k, 4),
        image_size=_vec(t, "image_size", 2 * k).reshape(k, 2),
        global_descriptors=glob.view(np.float16) if suffix == "_f16" else glob,
        visible_offsets=nnz_off,
        visible_indices=_visible_indices(t),
    )


def _visible_indices(t: fb.Keyframes) -> np.ndarray:
    """The visibility ids, from whichever of the 32- and 16-bit fields holds them
    (exactly one does)."""
    wide = _vec(t, "visible_indices", required=False)
    short = _vec(t, "visible_indices_u16", required=False)
    if (wide is None) == (short is None):
        raise ValueError(
            "keyframes need exactly one of visible_indices and visible_indices_u16, "
            f"found {'both' if wide is not None else 'neither'}"
        )
    return wide if short is None else short


def _decode_retrieval(t: fb.Retrieval) -> Retrieval:
    _require(t.Method(), fb.GlobalDescriptorMethod.VLAD, "method", "VLAD")
    c, d = t.NumClusters(), t.Dim()
    return Retrieval(_vec(t, "codebook", c * d).reshape(c, d))


def _decode_budgets(t: fb.Budgets) -> Budgets:
    return Budgets(
        max_keypoints=t.MaxKeypoints(),
        max_candidates=t.MaxCandidates(),
        retrieval_top_k=t.RetrievalTopK(),
        latency_ms=t.LatencyMs(),
        memory_mb=t.MemoryMb(),
    )


def _decode_provenance(t: fb.Provenance) -> Provenance:
    return Provenance(
        toolkit_version=_str(t.ToolkitVersion(), "toolkit_version"),
        source_workspace_hash=_str(t.SourceWorkspaceHash(), "source_workspace_hash"),
        extractor_name=_str(t.ExtractorName(), "extractor_name"),
        weights_sha256=_str(t.WeightsSha256(), "weights_sha256"),
        created_utc=_str(t.CreatedUtc(), "created_utc"),
    )


_DECODERS = {
    "scene": (fb.Scene, _decode_scene),
    "landmarks": (fb.Landmarks, _decode_landmarks),
    "descriptors": (fb.Descriptors, _decode_descriptors),
    "decoder": (fb.Decoder, _decode_decoder),
    "extractor": (fb.Extractor, _decode_extractor),
    "keyframes": (fb.Keyframes, _decode_keyframes),
    "retrieval": (fb.Retrieval, _decode_retrieval),
    "budgets": (fb.Budgets, _decode_budgets),
    "provenance": (fb.Provenance, _decode_provenance),
    "view_descriptors": (fb.Descriptors, _decode_descriptors),
}

_MIN_SIZE = 8 + TRAILER.size  # root offset + identifier + trailer


def _payload(view: memoryview) -> memoryview:
    """The FlatBuffer bytes, after the size, identifier, trailer and CRC checks."""
    n = len(view)
    if n < _MIN_SIZE:
        raise MapFormatError(
            f"truncated: the file has {n} bytes, a map has at least {_MIN_SIZE}"
        )
    ident = bytes(view[4:8])
    if ident != FILE_IDENTIFIER:
        if ident[:3] == FILE_IDENTIFIER[:3]:
            raise MapFormatError(
                f"file identifier {ident!r}: a map format this reader does not know "
                f"(it reads {FILE_IDENTIFIER!r}); use a newer splatloc"
            )
        raise MapFormatError(
            f"not a .slmap map: bytes 4-8 are {ident!r}, expected {FILE_IDENTIFIER!r}"
        )
    length, stored, magic = TRAILER.unpack_from(view, n - TRAILER.size)
    if magic != TRAILER_MAGIC or length != n - TRAILER.size:
        raise MapFormatError(
            f"truncated or damaged: the file ({n} bytes) does not end with a valid "
            f"{TRAILER.size}-byte trailer (magic {TRAILER_MAGIC!r}); re-export or "
            "re-copy the map"
        )
    payload = view[:length]
    actual = crc32(payload)
    if actual != stored:
        raise MapFormatError(
            f"checksum mismatch: file CRC-32 is {actual:#010x}, the trailer says "
            f"{stored:#010x}; {_damaged(payload)}"
        )
    return payload


def _damaged(payload: memoryview) -> str:
    """Best-effort name of the corrupted sections, for the error message."""
    try:
        root = fb.Map.GetRootAs(payload, 0)
        bad = [
            s
            for s in SECTIONS
            if not getattr(root, camel(s) + "IsNone")()
            and crc32(getattr(root, camel(s) + "AsNumpy")())
            != getattr(root, camel(s) + "Crc32")()
        ]
    except _LOW_LEVEL:
        return "the root table is damaged"
    if bad:
        return "corrupted section(s): " + ", ".join(bad)
    return "the damage is outside the sections (root table, padding or trailer)"


def _check_versions(root: fb.Map) -> tuple[str, str]:
    try:
        schema = _str(root.SchemaVersion(), "schema_version")
        minimum = _str(root.MinReaderVersion(), "min_reader_version")
        major = parse_version(schema)[0]
        needed = parse_version(minimum)
    except _LOW_LEVEL as e:
        raise MapFormatError(f"root table versions: {e}") from e
    if needed > parse_version(SCHEMA_VERSION):
        raise MapFormatError(
            f"the map needs reader version >= {minimum}; this reader is "
            f"{SCHEMA_VERSION}. Upgrade splatloc to read it"
        )
    if major != parse_version(SCHEMA_VERSION)[0]:
        raise MapFormatError(
            f"schema_version {schema} has a major version other than "
            f"{SCHEMA_VERSION.split('.')[0]}, but the identifier is {FILE_IDENTIFIER!r}"
        )
    return schema, minimum


def _parse(view: memoryview) -> dict:
    payload = _payload(view)
    try:
        root = fb.Map.GetRootAs(payload, 0)
    except _LOW_LEVEL as e:
        raise MapFormatError(f"root table: {e}") from e
    schema, minimum = _check_versions(root)
    out: dict = {"schema_version": schema, "min_reader_version": minimum}
    sizes: dict[str, int] = {}
    for name in SECTIONS:
        table_type, decode = _DECODERS[name]
        try:
            stem = camel(name)
            if getattr(root, stem + "IsNone")():
                if name not in OPTIONAL_SECTIONS:
                    raise MapFormatError(f"section {name!r} is missing")
                out[name] = None
                continue
            data = getattr(root, stem + "AsNumpy")()
            stored, actual = getattr(root, stem + "Crc32")(), crc32(data)
            if actual != stored:
                raise MapFormatError(
                    f"section {name!r}: checksum mismatch (stored {stored:#010x}, "
                    f"computed {actual:#010x})"
                )
            sizes[name] = len(data)
            out[name] = decode(table_type.GetRootAs(memoryview(data), 0))
        except MapFormatError:
            raise
        except _MALFORMED as e:
            raise MapFormatError(f"section {name!r}: malformed FlatBuffer: {e}") from e
        except ValueError as e:
            raise MapFormatError(f"section {name!r}: {e}") from e
    try:
        check_consistent(out["landmarks"].count, **{s: out[s] for s in SECTIONS[2:]})
    except ValueError as e:
        raise MapFormatError(f"inconsistent sections: {e}") from e
    out["section_sizes"] = sizes
    return out


class MapFile:
    """A validated ``.slmap``; construct with :meth:`open` or :meth:`from_bytes`.

    Attributes: ``size`` (bytes), ``schema_version``, ``min_reader_version``,
    ``section_sizes`` (bytes per present section) and one attribute per section
    (``scene``, ``landmarks``, ``descriptors`` or None, ``decoder`` or None,
    ``extractor``, ``keyframes``, ``retrieval``, ``budgets``, ``provenance``,
    ``view_descriptors`` or None). Arrays
    are read-only views into the file: keep the MapFile alive while using them.
    """

    def __init__(self, buffer) -> None:
        view = memoryview(buffer)
        self.size = len(view)
        fields = _parse(view)
        self.schema_version: str = fields["schema_version"]
        self.min_reader_version: str = fields["min_reader_version"]
        self.section_sizes: dict[str, int] = fields["section_sizes"]
        self.scene: Scene = fields["scene"]
        self.landmarks: Landmarks = fields["landmarks"]
        self.descriptors: BakedDescriptors | None = fields["descriptors"]
        self.decoder: DecoderGraph | None = fields["decoder"]
        self.extractor: ExtractorGraph = fields["extractor"]
        self.keyframes: Keyframes = fields["keyframes"]
        self.retrieval: Retrieval = fields["retrieval"]
        self.budgets: Budgets = fields["budgets"]
        self.provenance: Provenance = fields["provenance"]
        self.view_descriptors: BakedDescriptors | None = fields["view_descriptors"]

    @classmethod
    def open(cls, path: str | PathLike) -> MapFile:
        """Read the map at ``path`` into memory and validate it (MapFormatError; a
        missing or unreadable file raises OSError)."""
        # O_NONBLOCK: opening a FIFO must not wait for a writer.
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
        with os.fdopen(fd, "rb") as f:
            mode = os.fstat(fd).st_mode
            if not stat.S_ISREG(mode):
                raise MapFormatError(
                    f"{os.fspath(path)!r} is {_file_kind(mode)}, not a regular file; "
                    "copy the map to a file and open that"
                )
            return cls(f.read())

    @classmethod
    def from_bytes(cls, data) -> MapFile:
        """Validate a map held in memory. A writable buffer is copied once, so the
        validated bytes cannot change under the reader."""
        view = memoryview(data)
        if not view.c_contiguous:
            raise MapFormatError("from_bytes needs a contiguous bytes-like object")
        view = view.cast("B")
        return cls(view if view.readonly else bytes(view))

    def close(self) -> None:
        """Drop the section views (the bytes go with the last view the caller
        holds)."""
        for name in SECTIONS:
            setattr(self, name, None)

    def __enter__(self) -> MapFile:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _file_kind(mode: int) -> str:
    """What a non-regular file is, for the error message."""
    for test, kind in (
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return kind
    return "a special file"
