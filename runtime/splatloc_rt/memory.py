"""Resident memory of this process, without psutil (the runtime keeps few deps)."""

from __future__ import annotations

import os
import resource


def _status_kb(field: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def resident_bytes() -> int:
    """Current resident set size in bytes (Linux /proc; peak RSS elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return peak_resident_bytes()


def peak_resident_bytes() -> int:
    """Peak resident set size of this process so far, in bytes.

    Linux: VmHWM of this process image. ``getrusage``'s ru_maxrss is the fallback
    only, because it survives exec: a child started by a large parent would report
    the parent's peak.
    """
    kb = _status_kb("VmHWM")
    if kb is None:
        kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(kb) * 1024


def _load_malloc_trim():
    """glibc's ``malloc_trim``, or None where the C library has none (musl, macOS,
    Windows): there freed heap pages stay with the process, as without this."""
    import ctypes

    try:
        trim = ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError, TypeError):
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


_MALLOC_TRIM = _load_malloc_trim()


def release_free_heap() -> bool:
    """Hand the heap's free pages back to the OS; True where that is possible.

    With onnxruntime's arena off, the extractor's activations are freed after each
    run, but glibc keeps the freed pages resident for the next allocation: the XFeat
    room map then held 155 MB between frames. Trimming after each frame holds 130 MB
    (``splatloc-bench``'s fresh-process sweep) for 3-5 ms plus the page faults of
    the next frame's activations.
    """
    if _MALLOC_TRIM is None:
        return False
    _MALLOC_TRIM(0)
    return True
