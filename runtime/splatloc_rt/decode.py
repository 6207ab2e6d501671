"""Landmark descriptors at run time: baked in the map, or decoded by the map's ONNX
descriptor field behind a least-recently-used cache.

The cache matters in video mode, where consecutive frames see mostly the same
landmarks: each landmark is decoded once and then read from memory. The decoder graph
is validated (:mod:`splatloc_rt.graph_check`) before its session exists, and its
output is checked on every call. A lock makes each call atomic: the cache's eviction
and fill are several steps, and two threads interleaving them returned other
landmarks' rows.
"""

from __future__ import annotations

import threading

import numpy as np

from .mapfile import MapFile, MapFormatError
from .memory import resident_bytes


def view_layers(landmark_ids: np.ndarray, n: int) -> np.ndarray:
    """(S, n) int64: the row of ``view_descriptors`` holding landmark j's s-th view
    descriptor, -1 where it has fewer (``landmark_ids`` ascending, one per row)."""
    ids = np.asarray(landmark_ids, np.int64)
    if len(ids) == 0:
        return np.zeros((0, n), np.int64)
    layer = np.arange(len(ids)) - np.searchsorted(ids, ids, side="left")
    out = np.full((int(layer.max()) + 1, n), -1, np.int64)
    out[layer, ids] = np.arange(len(ids))
    return out


class DescriptorSource:
    """``source(ids) -> (len(ids), D) float32`` unit descriptors, and
    ``source.views(ids)``: the map's view descriptors of the same landmarks."""

    def __init__(
        self,
        map_file: MapFile,
        xyz: np.ndarray,
        threads: int,
        cache_size: int,
        mode: str = "auto",
    ) -> None:
        """``xyz``: the map's dequantized landmark positions (N, 3) float32, which
        the caller already holds."""
        if mode not in ("auto", "baked", "decoder"):
            raise ValueError(
                f"descriptor mode must be auto, baked or decoder: {mode!r}"
            )
        if mode == "baked" and map_file.descriptors is None:
            raise ValueError(
                "the map has no baked descriptors; export with "
                "--descriptors baked (or both), or use the decoder"
            )
        if mode == "decoder" and map_file.decoder is None:
            raise ValueError(
                "the map has no decoder; export with --descriptors "
                "decoder (or both), or use the baked descriptors"
            )
        self._baked = None if mode == "decoder" else map_file.descriptors
        self._xyz = xyz
        self._views = map_file.view_descriptors
        self._view_rows = (
            np.zeros((0, len(xyz)), np.int64)
            if self._views is None
            else view_layers(self._views.landmark_ids, len(xyz))
        )
        self.session_bytes = 0
        self._session = None
        self._lock = threading.Lock()
        if self._baked is None:
            import onnxruntime as ort

            from .graph_check import check_decoder

            dec = map_file.decoder
            check_decoder(dec)
            self._dim = dec.dim
            so = ort.SessionOptions()
            so.intra_op_num_threads = threads
            so.inter_op_num_threads = 1
            so.add_session_config_entry("session.intra_op.allow_spinning", "0")
            rss = resident_bytes()
            try:
                self._session = ort.InferenceSession(
                    bytes(dec.model), so, providers=["CPUExecutionProvider"]
                )
            except Exception as e:  # ORT raises several private exception types
                raise MapFormatError(f"section 'decoder': not loadable: {e}") from e
            self.session_bytes = max(0, resident_bytes() - rss)
            self._io = (dec.input_name, dec.output_name)
            n = len(self._xyz)
            self._slots = min(cache_size, n)
            self._cache = np.zeros((self._slots, dec.dim), np.float32)
            self._slot_of = np.full(n, -1, np.int64)  # landmark -> slot
            self._owner = np.full(self._slots, -1, np.int64)  # slot -> landmark
            self._used = np.zeros(self._slots, np.int64)  # last use tick
            self._tick = 0

    @property
    def cache_bytes(self) -> int:
        if self._session is None:
            return 0
        return self._cache.nbytes + self._slot_of.nbytes + self._owner.nbytes

    def __call__(self, ids: np.ndarray) -> np.ndarray:
        ids = np.asarray(ids, np.int64)
        if self._baked is not None:
            return self._baked.decode(ids)
        if len(ids) > self._slots:  # more than the cache holds: decode directly
            return self._run(ids)
        with self._lock:
            return self._cached(ids)

    def views(self, ids: np.ndarray) -> list[np.ndarray]:
        """One (len(ids), D) float32 array per view layer: each landmark's next
        view descriptor, a zero row where it has no more (similarity 0, below any
        match floor). [] for a map without view descriptors."""
        ids = np.asarray(ids, np.int64)
        out = []
        for rows in self._view_rows[:, ids]:
            has = rows >= 0
            layer = np.zeros((len(ids), self._views.dim), np.float32)
            layer[has] = self._views.decode(rows[has])
            out.append(layer)
        return out

    def _cached(self, ids: np.ndarray) -> np.ndarray:
        self._tick += 1
        miss = ids[self._slot_of[ids] < 0]
        if len(miss):
            # evict the least recently used slots that this query does not need
            busy = np.zeros(self._slots, bool)
            busy[self._slot_of[ids][self._slot_of[ids] >= 0]] = True
            free = np.flatnonzero(~busy)
            take = free[np.argsort(self._used[free], kind="stable")[: len(miss)]]
            old = self._owner[take]
            self._slot_of[old[old >= 0]] = -1
            self._cache[take] = self._run(miss)
            self._owner[take] = miss
            self._slot_of[miss] = take
        slots = self._slot_of[ids]
        self._used[slots] = self._tick
        return self._cache[slots]

    def _run(self, ids: np.ndarray) -> np.ndarray:
        name_in, name_out = self._io
        try:
            out = self._session.run([name_out], {name_in: self._xyz[ids]})[0]
        except Exception as e:  # ORT raises several private exception types
            raise MapFormatError(f"the decoder graph failed: {e}") from e
        want = (len(ids), self._dim)
        if not (
            isinstance(out, np.ndarray)
            and out.dtype == np.float32
            and out.shape == want
            and np.isfinite(out).all()
        ):
            raise MapFormatError(
                f"the decoder graph broke its contract: returned "
                f"{getattr(out, 'dtype', type(out).__name__)} "
                f"{getattr(out, 'shape', '')} for {want} finite float32"
            )
        return out
