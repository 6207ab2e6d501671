"""numpy's BLAS on one thread while a frame is localized.

The stages after extraction multiply small matrices (1536 x 1800 x 64 for the
match); a second BLAS thread does not make them faster, and on 2 cores it fights
onnxruntime's and OpenCV's threads: with OpenBLAS's default 2 threads, 1 frame in
10 of the room's XFeat edge map took ~100 ms longer in whichever stage ran BLAS
next (match, PnP, retrieval), p50 / p90 / p99 82 / 142 / 197 ms against
78 / 93 / 109 with one thread, and half the CPU time (164 -> 96 ms a frame;
README, "Latency"). The limit holds for the call only: the caller's own numpy
keeps its threads.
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
