"""pack -> read round trips of every field, zero-copy views, and the precise errors of
the packer (bad contents) and of the reader (bad files)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
from mapfile_synth import synthetic_contents

from splatloc_export.pack import (
    PackOptions,
    assemble,
    encode_sections,
    pack_map,
    write_map,
)
from splatloc_export.quantize import quantize_descriptors, quantize_positions
from splatloc_rt.geometry import is_rigid, make_pose, quat_wxyz_to_matrix
from splatloc_rt.inspect_cli import main as inspect_main
from splatloc_rt.mapfile import Keyframes, MapFile, MapFormatError, Scene
from splatloc_rt.schema import (
    FILE_IDENTIFIER,
    SCHEMA_VERSION,
    SECTION_ALIGNMENT,
    TRAILER,
    TRAILER_MAGIC,
    crc32,
)
from splatloc_rt.schema.sections import _rigid


@pytest.fixture(scope="module")
def contents():
    return synthetic_contents(0)  # 5000 landmarks, D=128, 40 keyframes


@pytest.fixture(scope="module")
def small():
    return synthetic_contents(5, n=200, d=16, k=6, clusters=2, model_bytes=512)


def _same_bytes(a, b) -> bool:
    return bytes(a) == bytes(b)


def _assert_same(m: MapFile, c, opts: PackOptions) -> None:
    """Every field read back equals what was packed (quantized fields: equal to the
    quantizer's output, and within the quantization error of the input)."""
    np.testing.assert_array_equal(m.scene.box_min, c.scene.box_min)
    np.testing.assert_array_equal(m.scene.box_max, c.scene.box_max)
    assert m.scene.frame_note == c.scene.frame_note

    qp = quantize_positions(c.landmark_xyz)
    lm = m.landmarks
    np.testing.assert_array_equal(lm.positions_q, qp.q)
    np.testing.assert_array_equal(lm.origin, qp.origin)
    np.testing.assert_array_equal(lm.step, qp.step)
    assert lm.max_error == qp.max_error
    np.testing.assert_allclose(
        lm.positions(), c.landmark_xyz, rtol=0, atol=lm.step.max()
    )
    np.testing.assert_array_equal(lm.saliency, c.landmark_saliency)
    if c.landmark_score is None:
        assert lm.score is None
    else:
        np.testing.assert_array_equal(lm.score, c.landmark_score)

    if c.descriptors is None:
        assert m.descriptors is None
    else:
        want = quantize_descriptors(c.descriptors, opts.descriptor_precision)
        assert m.descriptors.precision == opts.descriptor_precision
        np.testing.assert_array_equal(m.descriptors.values, want.values)
        if want.scales is None:
            assert m.descriptors.scales is None
        else:
            np.testing.assert_array_equal(m.descriptors.scales, want.scales)
        ids = np.array([0, 17, len(c.descriptors) - 1])
        np.testing.assert_array_equal(m.descriptors.decode(ids), want.decode(ids))

    for name in ("decoder", "extractor", "budgets", "provenance"):
        got, exp = getattr(m, name), getattr(c, name)
        if exp is None:
            assert got is None
            continue
        for f in dataclasses.fields(exp):
            a, b = getattr(got, f.name), getattr(exp, f.name)
            if f.name == "model":
                assert _same_bytes(a, b)
            else:
                assert a == b, (name, f.name)

    kf, ck = m.keyframes, c.keyframes
    assert kf.names == ck.names
    for f in ("camera_to_world", "intrinsics", "image_size", "visible_offsets"):
        np.testing.assert_array_equal(getattr(kf, f), getattr(ck, f))
    np.testing.assert_array_equal(kf.visible_indices, ck.visible_indices)
    if opts.global_precision == "fp16":
        assert kf.global_descriptors.dtype == np.float16
        np.testing.assert_array_equal(
            kf.global_descriptors, ck.global_descriptors.astype(np.float16)
        )
    else:
        np.testing.assert_array_equal(kf.global_descriptors, ck.global_descriptors)
    np.testing.assert_array_equal(m.retrieval.codebook, c.retrieval.codebook)
    assert m.retrieval.method == "vlad"
    assert m.schema_version == SCHEMA_VERSION


@pytest.mark.parametrize(
    "opts",
    [PackOptions("fp16", "fp16"), PackOptions("int8", "fp32"), PackOptions("fp32")],
    ids=["fp16", "int8", "fp32"],
)
def test_round_trip_every_field(tmp_path, contents, opts):
    path = tmp_path / "room.slmap"
    size = write_map(contents, path, opts)
    assert size == path.stat().st_size
    with MapFile.open(path) as m:
        _assert_same(m, contents, opts)
        k = m.keyframes
        assert k.camera(3).fx == contents.keyframes.intrinsics[3, 0]
        np.testing.assert_array_equal(k.visible(5), contents.keyframes.visible(5))
    assert not list(tmp_path.glob("*.tmp"))  # the atomic write left nothing behind
    _assert_same(MapFile.from_bytes(path.read_bytes()), contents, opts)


@pytest.mark.parametrize("which", ["baked", "decoder"])
def test_round_trip_with_one_descriptor_kind(small, which):
    c = dataclasses.replace(
        small,
        descriptors=small.descriptors if which == "baked" else None,
        decoder=small.decoder if which == "decoder" else None,
        landmark_score=None,
    )
    m = MapFile.from_bytes(pack_map(c))
    _assert_same(m, c, PackOptions())
    present = "descriptors" if which == "baked" else "decoder"
    absent = "decoder" if which == "baked" else "descriptors"
    assert present in m.section_sizes and absent not in m.section_sizes


def _with_views(c, ids):
    rng = np.random.default_rng(3)
    v = rng.standard_normal((len(ids), c.descriptors.shape[1])).astype(np.float32)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return dataclasses.replace(
        c, view_descriptors=v, view_landmark_ids=np.asarray(ids, np.uint32)
    )


@pytest.mark.parametrize("precision", ["fp16", "int8", "fp32"])
def test_view_descriptors_round_trip_at_the_baked_precision(small, precision):
    c = _with_views(small, [0, 0, 7, 199])  # landmark 0 has two
    m = MapFile.from_bytes(pack_map(c, PackOptions(precision)))
    v = m.view_descriptors
    want = quantize_descriptors(c.view_descriptors, precision)
    assert v.precision == precision
    assert v.values.shape == (4, small.descriptors.shape[1])
    np.testing.assert_array_equal(v.landmark_ids, [0, 0, 7, 199])
    np.testing.assert_array_equal(v.decode(), want.decode())
    assert m.descriptors.landmark_ids is None
    assert MapFile.from_bytes(pack_map(small)).view_descriptors is None  # optional


@pytest.mark.parametrize(
    ("ids", "views", "message"),
    [
        ([0, 200], None, "landmark id 200 but the map has 200"),
        ([7, 3], None, "landmark_ids must be ascending"),
        ([1, 2], np.ones((2, 8), np.float32), "view_descriptors have D=8"),
        ([1, 2, 3], None, r"landmark_ids must have shape \(2\), got \(3,\)"),
    ],
)
def test_bad_view_descriptors_are_refused_naming_them(small, ids, views, message):
    c = _with_views(small, [1, 2])
    c = dataclasses.replace(
        c,
        view_landmark_ids=np.asarray(ids, np.uint32),
        view_descriptors=c.view_descriptors if views is None else views,
    )
    with pytest.raises(ValueError, match=message):
        pack_map(c)
    with pytest.raises(ValueError, match="go together"):
        pack_map(dataclasses.replace(small, view_landmark_ids=np.array([1], np.uint32)))


def test_pack_is_deterministic_and_layout_is_documented(small):
    data = pack_map(small)
    assert data == pack_map(small)
    assert data[4:8] == FILE_IDENTIFIER
    length, crc, magic = TRAILER.unpack_from(data, len(data) - TRAILER.size)
    assert (length, crc, magic) == (
        len(data) - TRAILER.size,
        crc32(data[:length]),
        TRAILER_MAGIC,
    )
    sections = encode_sections(small)
    for blob in sections.values():  # each section sits 16-byte aligned in the file
        assert data.find(blob) % SECTION_ALIGNMENT == 0


def test_arrays_are_read_only_zero_copy_views(tmp_path, contents):
    path = tmp_path / "m.slmap"
    write_map(contents, path)
    m = MapFile.open(path)
    arrays = [
        m.landmarks.positions_q,
        m.landmarks.saliency,
        m.descriptors.values,
        m.keyframes.camera_to_world,
        m.keyframes.global_descriptors,
        m.keyframes.visible_indices,
        m.retrieval.codebook,
    ]
    for a in arrays:
        assert not a.flags.owndata and not a.flags.writeable and a.flags.aligned
    assert m.extractor.model.readonly
    m.close()

    buf = bytearray(path.read_bytes())  # writable input is copied once
    m2 = MapFile.from_bytes(buf)
    buf[:] = bytes(len(buf))
    np.testing.assert_array_equal(
        m2.keyframes.camera_to_world, contents.keyframes.camera_to_world
    )
    assert m.keyframes is None  # close() dropped the views


# ------------------------------------------------------------------ packer errors


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda c: {"landmark_xyz": np.full((5, 3), np.nan)}, "landmark_xyz"),
        (lambda c: {"landmark_xyz": c.landmark_xyz + 100}, "outside the scene box"),
        (lambda c: {"landmark_saliency": c.landmark_saliency[:-1]}, "saliency"),
        (lambda c: {"descriptors": c.descriptors[:, :8]}, "D=8"),
        (lambda c: {"descriptors": c.descriptors * np.inf}, "descriptors"),
        (lambda c: {"descriptors": None, "decoder": None}, "needs baked"),
        (lambda c: {"decoder": "model.onnx"}, "decoder must be a DecoderGraph"),
        (
            lambda c: {
                "keyframes": dataclasses.replace(
                    c.keyframes,
                    visible_indices=np.where(
                        np.arange(len(c.keyframes.visible_indices)) == 3,
                        len(c.landmark_xyz),
                        c.keyframes.visible_indices,
                    ),
                )
            },
            "visible_indices holds landmark id 200",
        ),
    ],
)
def test_pack_rejects_bad_contents(small, change, message):
    with pytest.raises(ValueError, match=message):
        pack_map(dataclasses.replace(small, **change(small)))


def test_section_types_reject_bad_fields(small):
    k = small.keyframes
    T = k.camera_to_world.copy()
    T[2, :3, :3] *= 2.0
    with pytest.raises(ValueError, match=r"camera_to_world\[2\].*not rigid"):
        dataclasses.replace(k, camera_to_world=T)
    off = k.visible_offsets.copy()
    off[1], off[2] = off[-1], 0
    with pytest.raises(ValueError, match="visible_offsets decreases at row 1"):
        dataclasses.replace(k, visible_offsets=off)
    with pytest.raises(ValueError, match="visible_indices holds -1"):
        dataclasses.replace(k, visible_indices=k.visible_indices.astype(int) - 1)
    with pytest.raises(ValueError, match="names must be unique"):
        dataclasses.replace(k, names=(k.names[0],) * k.count)
    with pytest.raises(ValueError, match="box_max"):
        Scene(np.ones(3), np.zeros(3))
    with pytest.raises(ValueError, match="descriptor_precision"):
        PackOptions("int4")
    with pytest.raises(ValueError, match="weights_sha256"):
        dataclasses.replace(small.extractor, weights_sha256="abc")
    with pytest.raises(ValueError, match="max_keypoints"):
        pack_map(
            dataclasses.replace(
                small, budgets=dataclasses.replace(small.budgets, max_keypoints=10**6)
            )
        )
    assert isinstance(k, Keyframes)


def test_batched_rigid_check_matches_geometry_is_rigid():
    rng = np.random.default_rng(9)
    q = rng.standard_normal((600, 4))
    T = make_pose(
        quat_wxyz_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True)),
        rng.normal(size=(600, 3)),
    )
    T[::3, :3, :3] += rng.normal(size=(200, 3, 3)) * 10 ** rng.uniform(
        -8, -4, (200, 1, 1)
    )
    T[1::7, 3, 2] += 10 ** rng.uniform(-8, -4, len(T[1::7]))
    expected = [is_rigid(t) for t in T]
    assert 100 < sum(expected) < 600
    np.testing.assert_array_equal(_rigid(T), expected)


# ------------------------------------------------------------------ reader errors


def _reseal(payload: bytes) -> bytes:
    return payload + TRAILER.pack(len(payload), crc32(payload), TRAILER_MAGIC)


def test_reader_errors_are_precise(small):
    data = pack_map(small)
    cases = {
        "not a .slmap map: bytes 4-8 are b'XXXX'": data[:4] + b"XXXX" + data[8:],
        "file identifier b'SLM2'": data[:4] + b"SLM2" + data[8:],
        "truncated: the file has 0 bytes": b"",
        "truncated: the file has 10 bytes": data[:10],
        "truncated or damaged": data[: len(data) // 2],
        "checksum mismatch": data[:100] + bytes([data[100] ^ 1]) + data[101:],
    }
    for message, bad in cases.items():
        with pytest.raises(MapFormatError, match=message.replace("(", r"\(")):
            MapFile.from_bytes(bad)


def test_reader_names_the_corrupted_section(small):
    sections = encode_sections(small)
    data = pack_map(small)
    at = data.find(sections["keyframes"]) + 40
    flipped = data[:at] + bytes([data[at] ^ 0x10]) + data[at + 1 :]
    with pytest.raises(MapFormatError, match="corrupted section.*keyframes"):
        MapFile.from_bytes(flipped)
    # a resealed file (trailer fixed) still fails on the section's own checksum
    with pytest.raises(MapFormatError, match="section 'keyframes': checksum mismatch"):
        MapFile.from_bytes(_reseal(flipped[: -TRAILER.size]))


def test_reader_refuses_a_map_for_a_newer_reader(small):
    data = assemble(encode_sections(small), min_reader_version="1.3.0")
    with pytest.raises(MapFormatError, match=r"needs reader version >= 1\.3\.0"):
        MapFile.from_bytes(data)
    newer_minor = assemble(encode_sections(small), schema_version="1.4.2")
    assert MapFile.from_bytes(newer_minor).schema_version == "1.4.2"


def test_visibility_ids_are_16_bit_when_they_fit(small):
    """Ids < 65536 are stored as uint16 (half the bytes, a 1.2.0 reader); larger
    maps keep uint32 and stay readable by 1.0 readers. Both read back exactly."""
    m = MapFile.from_bytes(pack_map(small))
    assert m.min_reader_version == "1.2.0"
    assert m.keyframes.visible_indices.dtype == np.uint16
    np.testing.assert_array_equal(
        m.keyframes.visible_indices, small.keyframes.visible_indices
    )
    big = synthetic_contents(3, n=70_000, d=8, k=3, clusters=2, model_bytes=512)
    assert big.keyframes.visible_indices.max() >= 2**16  # rng draws over 70k ids
    m = MapFile.from_bytes(pack_map(big, PackOptions("fp16")))
    assert m.min_reader_version == "1.0.0"
    assert m.keyframes.visible_indices.dtype == np.uint32
    np.testing.assert_array_equal(
        m.keyframes.visible_indices, big.keyframes.visible_indices
    )


@pytest.mark.parametrize("stored", ["both", "neither"])
def test_reader_needs_exactly_one_visibility_field(small, monkeypatch, stored):
    from splatloc_export import pack as packer

    fb = packer.fb
    short = fb.KeyframesAddVisibleIndicesU16

    def add(b, vec):  # the writer's u16 call, hostile: both fields or none
        if stored == "both":
            short(b, vec)
            fb.KeyframesAddVisibleIndices(b, vec)

    monkeypatch.setattr(fb, "KeyframesAddVisibleIndicesU16", add)
    data = pack_map(small)
    with pytest.raises(
        MapFormatError, match=f"exactly one of visible_indices.*{stored}"
    ):
        MapFile.from_bytes(data)


def test_reader_rejects_out_of_range_csr_index(small):
    """A hostile map with correct checksums whose visibility lists point past the
    landmarks: caught before any kernel could index with it."""
    sections = encode_sections(small)
    more = synthetic_contents(5, n=5000, d=16, k=6, clusters=2, model_bytes=512)
    sections["keyframes"] = encode_sections(more)["keyframes"]
    with pytest.raises(MapFormatError, match="inconsistent sections.*visible_indices"):
        MapFile.from_bytes(assemble(sections))


def test_reader_rejects_missing_required_section(small):
    sections = encode_sections(small)
    sections["scene"] = sections["budgets"]  # wrong table type in a section
    with pytest.raises(MapFormatError, match="section 'scene'"):
        MapFile.from_bytes(assemble(sections))


# ------------------------------------------------------------------ inspector, purity


def test_inspect_prints_breakdown_and_fails_with_code_2(tmp_path, small, capsys):
    path = tmp_path / "m.slmap"
    write_map(small, path)
    assert inspect_main([str(path)]) == 0
    out = capsys.readouterr().out
    for word in ("landmarks", "descriptors", "keyframes", "total", "100.0%", "sha256"):
        assert word in out
    assert f"{len(small.landmark_xyz)} landmarks" in out
    path.write_bytes(path.read_bytes()[:-1])
    assert inspect_main([str(path)]) == 2
    assert "truncated" in capsys.readouterr().err


def test_reader_imports_no_torch_onnx_or_trainer(tmp_path, small):
    path = tmp_path / "m.slmap"
    write_map(small, path)
    code = (
        "import sys\n"
        "from splatloc_rt.mapfile import MapFile\n"
        "from splatloc_rt.inspect_cli import report\n"
        f"m = MapFile.open({str(path)!r})\n"
        "report(m, 'm'); m.landmarks.positions(); m.descriptors.decode()\n"
        "bad = [k for k in ('torch', 'onnx', 'splatloc_train', 'splatloc_export')\n"
        "       if k in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
