"""numpy's BLAS on one thread while a frame is localized.

After each call OpenBLAS's idle worker thread waits busily for the next one
(``OPENBLAS_THREAD_TIMEOUT``, read when the library loads), taking a core that
onnxruntime's and OpenCV's threads need on a 2-core device: with its default 2
threads, about one frame in ten of the room's XFeat edge map took ~100 ms longer
in a stage that calls BLAS (match, PnP, retrieval). One localizer, 150 frames
back to back, p50 / p90 / p99 ms: XFeat edge 80 / 166 / 188 with 2 threads,
79 / 92 / 111 with one (and 95 ms of CPU a frame instead of 158); the default
ALIKED map 265 / 337 / 420 and 261 / 307 / 351. ``OPENBLAS_THREAD_TIMEOUT=4``
does as well, but only as an environment variable set before numpy loads. The
first match, the one large product, runs its chunks on the localizer's own
threads instead (:func:`splatloc_rt.match.match_descriptors`). The limit is
process-wide while a call runs (another thread's numpy then runs on one thread
too) and the previous setting comes back after it.
"""

from __future__ import annotations

import threading
from contextlib import AbstractContextManager

import numpy  # noqa: F401  the BLAS the controller must find is numpy's, loaded
from threadpoolctl import ThreadpoolController

_lock = threading.Lock()
_controller: ThreadpoolController | None = None


def one_thread() -> AbstractContextManager:
    """A context in which numpy's BLAS runs on one thread. The libraries are found
    at the first call (~1 ms; entering and leaving then costs ~10 us, against
    0.5 ms for a fresh search each frame): a BLAS loaded later, which the runtime
    never uses (scipy's, torch's), keeps its threads."""
    global _controller
    with _lock:
        if _controller is None:
            _controller = ThreadpoolController()
        return _controller.limit(limits=1, user_api="blas")
