"""Seeded fuzzing of the map reader: truncations, bit flips and splices of real map
files must give MapFormatError, never another exception, a crash or a hang.

Plain mutations are caught by the checksums. "Resealed" mutations then play a hostile
writer who fixes every checksum after tampering with a section or the root table, so
the structural validation itself is exercised: those may also read successfully, but
only as a map that passes every invariant the runtime relies on.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from mapfile_synth import synthetic_contents

from splatloc_export.pack import PackOptions, assemble, encode_sections
from splatloc_rt.mapfile import MapFile, MapFormatError
from splatloc_rt.schema import TRAILER, TRAILER_MAGIC, crc32


def _small(seed: int, **kw) -> object:
    return synthetic_contents(
        seed, n=300, d=32, k=8, clusters=4, model_bytes=2048, **kw
    )


@pytest.fixture(scope="module")
def maps() -> list[tuple[dict[str, bytes], bytes]]:
    """(sections, file bytes) of three small maps with different options."""
    out = []
    for seed, opts, kw in [
        (1, PackOptions("fp16", "fp16"), {}),
        (2, PackOptions("int8", "fp32"), {"decoder": False}),
        (3, PackOptions("fp32", "fp16"), {"baked": False, "score": False}),
    ]:
        sections = encode_sections(_small(seed, **kw), opts)
        out.append((sections, assemble(sections)))
    return out


_EXTREMES = [
    struct.pack("<I", v) for v in (0, 1, 2, 3, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF)
] + [struct.pack("<f", v) for v in (np.nan, np.inf, -1.0, 1e38)]


def _mutate(rng: np.random.Generator, data: bytes, other: bytes) -> bytes:
    """One random truncation, bit flip, overwrite, insertion, deletion, splice, or an
    extreme 32-bit value written over an aligned word (counts, offsets, lengths)."""
    n = len(data)
    kind = rng.integers(8)
    a = int(rng.integers(n))
    b = min(n, a + int(rng.integers(1, 64)))
    if kind == 0:  # truncate
        return data[: int(rng.integers(n))]
    if kind == 1:  # flip 1-8 bits
        buf = bytearray(data)
        for i in rng.integers(n, size=int(rng.integers(1, 9))):
            buf[i] ^= 1 << int(rng.integers(8))
        return bytes(buf)
    if kind == 2:  # overwrite with random bytes
        return data[:a] + rng.bytes(b - a) + data[b:]
    if kind == 3:  # insert random bytes
        return data[:a] + rng.bytes(int(rng.integers(1, 32))) + data[a:]
    if kind == 4:  # delete a range
        return data[:a] + data[b:]
    if kind == 7:
        at = 4 * int(rng.integers(max(1, n // 4)))
        word = _EXTREMES[int(rng.integers(len(_EXTREMES)))]
        return data[:at] + word + data[at + 4 :]
    c = int(rng.integers(len(other)))
    piece = other[c : c + (b - a)]
    if kind == 5:  # splice a range of another map over this one
        return data[:a] + piece + data[a + len(piece) :]
    return data[:a] + other[a:]  # head of this map, tail of another


def _reseal(payload: bytes) -> bytes:
    return payload + TRAILER.pack(len(payload), crc32(payload), TRAILER_MAGIC)


def _check_invariants(m: MapFile) -> None:
    """What a successful read promises the runtime's numba kernels."""
    n = m.landmarks.count
    assert m.landmarks.positions_q.shape == (n, 3)
    assert np.all(np.isfinite(m.landmarks.positions()))
    kf = m.keyframes
    off, idx = kf.visible_offsets.astype(np.int64), kf.visible_indices
    assert off[0] == 0 and off[-1] == len(idx) and np.all(np.diff(off) >= 0)
    assert idx.size == 0 or int(idx.max()) < n
    assert len(kf.names) == len(off) - 1 == len(kf.camera_to_world)
    if m.descriptors is not None:
        assert m.descriptors.values.shape[0] == n
        assert np.all(np.isfinite(m.descriptors.decode()))
    assert kf.global_descriptors.shape[1] == m.retrieval.codebook.size


def test_plain_mutations_always_fail(maps):
    rng = np.random.default_rng(20261213)
    for i in range(3000):
        _, data = maps[i % len(maps)]
        mutated = _mutate(rng, data, maps[(i + 1) % len(maps)][1])
        if mutated == data:
            continue
        with pytest.raises(MapFormatError):
            MapFile.from_bytes(mutated)


def test_resealed_section_mutations_fail_or_validate(maps):
    rng = np.random.default_rng(7)
    outcomes = {"error": 0, "ok": 0}
    for i in range(2000):
        sections, _ = maps[i % len(maps)]
        name = list(sections)[int(rng.integers(len(sections)))]
        other = maps[(i + 1) % len(maps)][0].get(name, b"")
        tampered = dict(sections)
        tampered[name] = _mutate(rng, sections[name], other or sections[name])
        try:
            m = MapFile.from_bytes(assemble(tampered))
        except MapFormatError:
            outcomes["error"] += 1
            continue
        _check_invariants(m)
        outcomes["ok"] += 1
    assert outcomes["error"] > 1000  # most tampering is caught structurally


def test_resealed_root_mutations_fail_or_validate(maps):
    rng = np.random.default_rng(11)
    for i in range(1500):
        _, data = maps[i % len(maps)]
        payload = data[: -TRAILER.size]
        other = maps[(i + 1) % len(maps)][1][: -TRAILER.size]
        try:
            m = MapFile.from_bytes(_reseal(_mutate(rng, payload, other)))
        except MapFormatError:
            continue
        _check_invariants(m)
