"""Pack map contents into one ``.slmap`` FlatBuffer: validated, quantized, checksummed.

``pack_map`` is a pure function (same contents, same bytes). It encodes each section
as its own FlatBuffer (:func:`encode_sections`) and :func:`assemble` nests them in the
root table with their CRC-32s and appends the whole-file trailer. The layout is
described in ``docs/slmap_format.md``; the reader is :mod:`splatloc_rt.mapfile`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import flatbuffers
import numpy as np

from splatloc_rt.mapfile import (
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
)
from splatloc_rt.schema import (
    FILE_IDENTIFIER,
    MIN_READER_VERSION,
    OPTIONAL_SECTIONS,
    SCHEMA_VERSION,
    SECTION_ALIGNMENT,
    SECTIONS,
    TRAILER,
    TRAILER_MAGIC,
    U16_READER_VERSION,
    camel,
    crc32,
    parse_version,
)
from splatloc_rt.schema.generated import slmap_generated as fb
from splatloc_train.workspace import write_bytes

from .quantize import (
    PRECISIONS,
    Precision,
    quantize_descriptors,
    quantize_positions,
    to_fp16,
)

_MAX_BYTES = flatbuffers.Builder.MAX_BUFFER_SIZE - (1 << 20)
_PIXEL_TYPE = {"uint8": fb.PixelType.UInt8, "float32": fb.PixelType.Float32}
_CHANNEL_ORDER = {
    "gray": fb.ChannelOrder.Gray,
    "rgb": fb.ChannelOrder.RGB,
    "bgr": fb.ChannelOrder.BGR,
}


@dataclass(frozen=True, eq=False)
class MapContents:
    """Everything a map holds, in physical units, before quantization.

    The section types come from :mod:`splatloc_rt.mapfile` and validate themselves;
    the landmark arrays are checked by :func:`pack_map`.
    """

    scene: Scene
    """Scene box (world frame, metres)."""
    landmark_xyz: np.ndarray
    """(N, 3) world positions in metres, inside the scene box."""
    landmark_saliency: np.ndarray
    """(N,) saliency H of each landmark."""
    extractor: ExtractorGraph
    """Query extractor graph and its input contract."""
    keyframes: Keyframes
    """Keyframe database (global descriptors as float32 or float16)."""
    retrieval: Retrieval
    """VLAD codebook the global descriptors were computed with."""
    provenance: Provenance
    """Where the map came from."""
    budgets: Budgets = field(default_factory=Budgets)
    """Default runtime budgets."""
    landmark_score: np.ndarray | None = None
    """(N,) landmark (detector) score, or None."""
    descriptors: np.ndarray | None = None
    """(N, D) float descriptors to bake into the map, or None (decoder only)."""
    decoder: DecoderGraph | None = None
    """Descriptor-field decoder graph, or None (baked descriptors only)."""
    view_descriptors: np.ndarray | None = None
    """(M, D) more descriptors of some landmarks (from virtual close-ups), stored at
    the baked descriptors' precision, or None."""
    view_landmark_ids: np.ndarray | None = None
    """(M,) ascending landmark id of each ``view_descriptors`` row."""

    def __post_init__(self) -> None:
        for name, cls in [
            ("scene", Scene),
            ("extractor", ExtractorGraph),
            ("keyframes", Keyframes),
            ("retrieval", Retrieval),
            ("provenance", Provenance),
            ("budgets", Budgets),
            ("decoder", DecoderGraph),
        ]:
            value = getattr(self, name)
            if not (isinstance(value, cls) or (name == "decoder" and value is None)):
                raise ValueError(
                    f"MapContents.{name} must be a {cls.__name__}, got {type(value)}"
                )


@dataclass(frozen=True)
class PackOptions:
    """How to store the contents."""

    descriptor_precision: Precision = "int8"
    """Baked descriptors as "fp32", "fp16" or "int8" (per-vector scale)."""
    global_precision: Literal["fp32", "fp16"] = "fp16"
    """Keyframe global descriptors as "fp32" or "fp16"."""

    def __post_init__(self) -> None:
        if self.descriptor_precision not in PRECISIONS:
            raise ValueError(
                f"PackOptions.descriptor_precision must be one of {PRECISIONS}, "
                f"got {self.descriptor_precision!r}"
            )
        if self.global_precision not in ("fp32", "fp16"):
            raise ValueError(
                "PackOptions.global_precision must be 'fp32' or 'fp16', "
                f"got {self.global_precision!r}"
            )


def _landmarks(c: MapContents) -> Landmarks:
    """Quantize positions over their bounding box after checking them."""
    try:
        qp = quantize_positions(c.landmark_xyz)
    except ValueError as e:
        raise ValueError(f"MapContents.landmark_xyz: {e}") from e
    xyz = np.asarray(c.landmark_xyz, dtype=np.float64)
    lo, hi = xyz.min(0), xyz.max(0)
    if np.any(lo < c.scene.box_min) or np.any(hi > c.scene.box_max):
        raise ValueError(
            f"MapContents.landmark_xyz spans {lo}..{hi}, outside the scene box "
            f"{c.scene.box_min}..{c.scene.box_max}; grow the box"
        )
    return Landmarks(
        qp.q, qp.origin, qp.step, qp.max_error, c.landmark_saliency, c.landmark_score
    )


def _finish(b: flatbuffers.Builder, root: int) -> bytes:
    b.Finish(root)
    return bytes(b.Output())


def _vec(b: flatbuffers.Builder, a: np.ndarray) -> int:
    return b.CreateNumpyVector(np.ascontiguousarray(a).reshape(-1))


def _scene(s: Scene) -> bytes:
    b = flatbuffers.Builder(256)
    note = b.CreateString(s.frame_note)
    fb.SceneStart(b)
    fb.SceneAddBoxMin(b, fb.CreateVec3d(b, *s.box_min))
    fb.SceneAddBoxMax(b, fb.CreateVec3d(b, *s.box_max))
    fb.SceneAddCameraAxes(b, fb.CameraAxes.OpenCV)
    fb.SceneAddPoseConvention(b, fb.PoseConvention.CameraToWorld)
    fb.SceneAddFrameNote(b, note)
    return _finish(b, fb.SceneEnd(b))


def _landmarks_section(lm: Landmarks) -> bytes:
    b = flatbuffers.Builder(lm.count * 12 + 256)
    q = _vec(b, lm.positions_q)
    sal = _vec(b, lm.saliency)
    score = None if lm.score is None else _vec(b, lm.score)
    fb.LandmarksStart(b)
    fb.LandmarksAddCount(b, lm.count)
    fb.LandmarksAddPositionsQ(b, q)
    fb.LandmarksAddOrigin(b, fb.CreateVec3d(b, *lm.origin))
    fb.LandmarksAddStep(b, fb.CreateVec3d(b, *lm.step))
    fb.LandmarksAddMaxError(b, lm.max_error)
    fb.LandmarksAddSaliency(b, sal)
    if score is not None:
        fb.LandmarksAddScore(b, score)
    return _finish(b, fb.LandmarksEnd(b))


def _descriptors(d: BakedDescriptors) -> bytes:
    b = flatbuffers.Builder(d.values.nbytes + 4 * len(d.values) + 256)
    precision, add = {
        "fp32": (fb.Precision.Float32, fb.DescriptorsAddValuesF32),
        "fp16": (fb.Precision.Float16, fb.DescriptorsAddValuesF16),
        "int8": (fb.Precision.Int8, fb.DescriptorsAddValuesI8),
    }[d.precision]
    values = _vec(b, d.values.view(np.uint16) if d.precision == "fp16" else d.values)
    scales = None if d.scales is None else _vec(b, d.scales)
    ids = None if d.landmark_ids is None else _vec(b, d.landmark_ids)
    fb.DescriptorsStart(b)
    fb.DescriptorsAddCount(b, d.values.shape[0])
    fb.DescriptorsAddDim(b, d.dim)
    fb.DescriptorsAddPrecision(b, precision)
    add(b, values)
    if scales is not None:
        fb.DescriptorsAddScales(b, scales)
    if ids is not None:
        fb.DescriptorsAddLandmarkIds(b, ids)
    return _finish(b, fb.DescriptorsEnd(b))


def _decoder(g: DecoderGraph) -> bytes:
    b = flatbuffers.Builder(len(g.model) + 256)
    model = b.CreateByteVector(bytes(g.model))
    inp, out = b.CreateString(g.input_name), b.CreateString(g.output_name)
    fb.DecoderStart(b)
    fb.DecoderAddModel(b, model)
    fb.DecoderAddDim(b, g.dim)
    fb.DecoderAddInputName(b, inp)
    fb.DecoderAddOutputName(b, out)
    fb.DecoderAddOpset(b, g.opset)
    fb.DecoderAddMaxBatch(b, g.max_batch)
    return _finish(b, fb.DecoderEnd(b))


def _extractor(e: ExtractorGraph) -> bytes:
    b = flatbuffers.Builder(len(e.model) + 512)
    model = b.CreateByteVector(bytes(e.model))
    name, sha = b.CreateString(e.model_name), b.CreateString(e.weights_sha256)
    inp = b.CreateString(e.input_name)
    kp, sc = b.CreateString(e.keypoints_output), b.CreateString(e.scores_output)
    de = b.CreateString(e.descriptors_output)
    fb.ExtractorStart(b)
    fb.ExtractorAddModel(b, model)
    fb.ExtractorAddModelName(b, name)
    fb.ExtractorAddWeightsSha256(b, sha)
    fb.ExtractorAddInputName(b, inp)
    fb.ExtractorAddInputWidth(b, e.input_width)
    fb.ExtractorAddInputHeight(b, e.input_height)
    fb.ExtractorAddPixelType(b, _PIXEL_TYPE[e.pixel_type])
    fb.ExtractorAddChannelOrder(b, _CHANNEL_ORDER[e.channel_order])
    fb.ExtractorAddMaxKeypoints(b, e.max_keypoints)
    fb.ExtractorAddDescriptorDim(b, e.descriptor_dim)
    fb.ExtractorAddKeypointsOutput(b, kp)
    fb.ExtractorAddScoresOutput(b, sc)
    fb.ExtractorAddDescriptorsOutput(b, de)
    fb.ExtractorAddOpset(b, e.opset)
    return _finish(b, fb.ExtractorEnd(b))


def _keyframes(k: Keyframes, global_precision: str) -> bytes:
    names = [n.encode("utf-8") for n in k.names]
    name_off = np.concatenate([[0], np.cumsum([len(n) for n in names])])
    if name_off[-1] >= 2**32 or len(k.visible_indices) >= 2**32:
        raise ValueError(
            "MapContents.keyframes: names or visibility lists exceed 2**32"
        )
    g = k.global_descriptors
    if global_precision == "fp16":
        g = to_fp16(g, "MapContents.keyframes.global_descriptors").view(np.uint16)
    else:
        g = g.astype(np.float32)
    b = flatbuffers.Builder(
        k.camera_to_world.nbytes + g.nbytes + 4 * len(k.visible_indices) + 4096
    )
    offs = _vec(b, name_off.astype(np.uint32))
    blob = b.CreateByteVector(b"".join(names))
    T = _vec(b, k.camera_to_world)
    K = _vec(b, k.intrinsics)
    size = _vec(b, k.image_size)
    glob = _vec(b, g)
    voff = _vec(b, k.visible_offsets)
    short = _short_ids(k)
    vidx = _vec(b, k.visible_indices.astype(np.uint16) if short else k.visible_indices)
    fb.KeyframesStart(b)
    fb.KeyframesAddCount(b, k.count)
    fb.KeyframesAddNameOffsets(b, offs)
    fb.KeyframesAddNamesUtf8(b, blob)
    fb.KeyframesAddCameraToWorld(b, T)
    fb.KeyframesAddIntrinsics(b, K)
    fb.KeyframesAddImageSize(b, size)
    fb.KeyframesAddGlobalDim(b, g.shape[1])
    if global_precision == "fp16":
        fb.KeyframesAddGlobalPrecision(b, fb.Precision.Float16)
        fb.KeyframesAddGlobalF16(b, glob)
    else:
        fb.KeyframesAddGlobalPrecision(b, fb.Precision.Float32)
        fb.KeyframesAddGlobalF32(b, glob)
    fb.KeyframesAddVisibleOffsets(b, voff)
    if short:
        fb.KeyframesAddVisibleIndicesU16(b, vidx)
    else:
        fb.KeyframesAddVisibleIndices(b, vidx)
    return _finish(b, fb.KeyframesEnd(b))


def _short_ids(k: Keyframes) -> bool:
    """Whether the visibility ids fit 16 bits: half the bytes of the keyframes'
    largest array (room demo map: 456 -> 228 KB), for a reader >= 1.2.0."""
    idx = k.visible_indices
    return len(idx) == 0 or int(idx.max()) < 2**16


def _retrieval(r: Retrieval) -> bytes:
    b = flatbuffers.Builder(r.codebook.nbytes + 256)
    cb = _vec(b, r.codebook)
    fb.RetrievalStart(b)
    fb.RetrievalAddMethod(b, fb.GlobalDescriptorMethod.VLAD)
    fb.RetrievalAddNumClusters(b, r.codebook.shape[0])
    fb.RetrievalAddDim(b, r.codebook.shape[1])
    fb.RetrievalAddCodebook(b, cb)
    return _finish(b, fb.RetrievalEnd(b))


def _budgets(x: Budgets) -> bytes:
    b = flatbuffers.Builder(128)
    fb.BudgetsStart(b)
    fb.BudgetsAddMaxKeypoints(b, x.max_keypoints)
    fb.BudgetsAddMaxCandidates(b, x.max_candidates)
    fb.BudgetsAddRetrievalTopK(b, x.retrieval_top_k)
    fb.BudgetsAddLatencyMs(b, x.latency_ms)
    fb.BudgetsAddMemoryMb(b, x.memory_mb)
    return _finish(b, fb.BudgetsEnd(b))


def _provenance(p: Provenance) -> bytes:
    b = flatbuffers.Builder(512)
    s = [
        b.CreateString(v)
        for v in (
            p.toolkit_version,
            p.source_workspace_hash,
            p.extractor_name,
            p.weights_sha256,
            p.created_utc,
        )
    ]
    fb.ProvenanceStart(b)
    fb.ProvenanceAddToolkitVersion(b, s[0])
    fb.ProvenanceAddSourceWorkspaceHash(b, s[1])
    fb.ProvenanceAddExtractorName(b, s[2])
    fb.ProvenanceAddWeightsSha256(b, s[3])
    fb.ProvenanceAddCreatedUtc(b, s[4])
    return _finish(b, fb.ProvenanceEnd(b))


def encode_sections(
    contents: MapContents, options: PackOptions | None = None
) -> dict[str, bytes]:
    """Validate and quantize the contents; one FlatBuffer per present section."""
    options = PackOptions() if options is None else options
    if not isinstance(contents, MapContents):
        raise ValueError(f"contents must be a MapContents, got {type(contents)}")
    c = contents
    lm = _landmarks(c)
    baked = None
    if c.descriptors is not None:
        try:
            baked = quantize_descriptors(c.descriptors, options.descriptor_precision)
        except ValueError as e:
            raise ValueError(f"MapContents.descriptors: {e}") from e
    views = None
    if (c.view_descriptors is None) != (c.view_landmark_ids is None):
        raise ValueError(
            "MapContents.view_descriptors and view_landmark_ids go together"
        )
    if c.view_descriptors is not None:
        try:
            views = quantize_descriptors(
                c.view_descriptors, options.descriptor_precision, c.view_landmark_ids
            )
        except ValueError as e:
            raise ValueError(f"MapContents.view_descriptors: {e}") from e
    try:
        check_consistent(
            lm.count,
            baked,
            c.decoder,
            c.extractor,
            c.keyframes,
            c.retrieval,
            c.budgets,
            c.provenance,
            views,
        )
    except ValueError as e:
        raise ValueError(f"MapContents: {e}") from e
    sections = {
        "scene": _scene(c.scene),
        "landmarks": _landmarks_section(lm),
        "descriptors": None if baked is None else _descriptors(baked),
        "decoder": None if c.decoder is None else _decoder(c.decoder),
        "extractor": _extractor(c.extractor),
        "keyframes": _keyframes(c.keyframes, options.global_precision),
        "retrieval": _retrieval(c.retrieval),
        "budgets": _budgets(c.budgets),
        "provenance": _provenance(c.provenance),
        "view_descriptors": None if views is None else _descriptors(views),
    }
    return {k: v for k, v in sections.items() if v is not None}


def assemble(
    sections: Mapping[str, bytes],
    *,
    schema_version: str = SCHEMA_VERSION,
    min_reader_version: str = MIN_READER_VERSION,
) -> bytes:
    """Root table + section bytes (16-byte aligned) + CRC-32s + trailer.

    Does not look inside the sections: tests use it to build hostile maps whose
    checksums are right.
    """
    unknown = set(sections) - set(SECTIONS)
    missing = set(SECTIONS) - OPTIONAL_SECTIONS - set(sections)
    if unknown or missing:
        raise ValueError(
            f"sections: unknown {sorted(unknown)}, missing {sorted(missing)}"
        )
    parse_version(schema_version)
    parse_version(min_reader_version)
    total = sum(len(s) + SECTION_ALIGNMENT + 8 for s in sections.values()) + 1024
    if total > _MAX_BYTES:
        raise ValueError(f"map would be {total} bytes; FlatBuffers allows < 2 GiB")
    b = flatbuffers.Builder(total)
    vectors = {}
    for name in SECTIONS:
        if name in sections:
            data = bytes(sections[name])
            b.Prep(SECTION_ALIGNMENT, len(data))  # so the data starts aligned
            vectors[name] = (b.CreateByteVector(data), crc32(data))
    sv, mv = b.CreateString(schema_version), b.CreateString(min_reader_version)
    fb.MapStart(b)
    fb.MapAddSchemaVersion(b, sv)
    fb.MapAddMinReaderVersion(b, mv)
    for name, (vec, crc) in vectors.items():
        getattr(fb, f"MapAdd{camel(name)}")(b, vec)
        getattr(fb, f"MapAdd{camel(name)}Crc32")(b, crc)
    b.Finish(fb.MapEnd(b), file_identifier=FILE_IDENTIFIER)
    payload = bytes(b.Output())
    return payload + TRAILER.pack(len(payload), crc32(payload), TRAILER_MAGIC)


def pack_map(contents: MapContents, options: PackOptions | None = None) -> bytes:
    """The ``.slmap`` bytes of ``contents``; ValueError naming the bad field."""
    sections = encode_sections(contents, options)
    short = _short_ids(contents.keyframes)
    return assemble(
        sections, min_reader_version=U16_READER_VERSION if short else MIN_READER_VERSION
    )


def write_map(
    contents: MapContents, path: str | os.PathLike, options: PackOptions | None = None
) -> int:
    """Pack and write atomically (temp file in the same folder, then rename).

    Returns the file size in bytes.
    """
    data = pack_map(contents, options)
    write_bytes(path, data)
    return len(data)
