"""numpy's BLAS on one thread while a frame is localized.

After each call OpenBLAS's idle worker thread waits busily for the next one,
taking a core that onnxruntime's and OpenCV's threads need on a 2-core device:
with its default 2 threads, about one frame in ten took ~100 ms longer in a stage
that calls BLAS (match, PnP, retrieval) or in the extraction after it. The first
match, the one large product, runs its chunks on the localizer's own threads
instead (:func:`splatloc_rt.match.match_descriptors`); with BLAS threads of its
own as well, each chunk would start more threads than there are cores.
``python benchmarks/bench_blas_threads.py MAP DATA`` (one localizer per process,
the room's 150 test frames back to back), wall p50 / p90 / p99 ms and CPU ms a
frame, this limit against OpenBLAS's default threads: XFeat edge map (its two
options) 89 / 100 / 112, 120 against 101 / 191 / 213, 195; the default ALIKED map
248 / 316 / 391, 412 against 269 / 327 / 390, 493. ``OPENBLAS_THREAD_TIMEOUT=4``
(only an environment variable, read when the library loads) helped before the
pooled match (XFeat edge 79 / 91 / 104 ms) and does not with it (134 / 171 / 193).
The limit is process-wide while a call runs (another thread's numpy then runs on
one thread too) and the previous setting comes back after it.
"""

from __future__ import annotations

import functools
from contextlib import AbstractContextManager

import numpy  # noqa: F401  the BLAS the controller must find is numpy's, loaded
from threadpoolctl import ThreadpoolController


@functools.cache
def _controller() -> ThreadpoolController:
    return ThreadpoolController()


def one_thread() -> AbstractContextManager:
    """A context in which numpy's BLAS runs on one thread. The libraries are found
    at the first call (~1 ms; entering and leaving then costs ~10 us, against
    0.5 ms for a fresh search each frame): a BLAS loaded later, which the runtime
    never uses (scipy's, torch's), keeps its threads."""
    return _controller().limit(limits=1, user_api="blas")
