"""SplatLoc on-device runtime - never imports torch.

``from splatloc_rt import Localizer, LocalizerOptions, Camera``; the heavy modules
(onnxruntime, OpenCV) load on first use of these names, not on ``import splatloc_rt``.
"""

__version__ = "0.1.0"

_LAZY = {
    "Localizer": "localizer",
    "LocalizerOptions": "localizer",
    "LocalizeResult": "localizer",
    "Camera": "camera",
    "MapFile": "mapfile",
    "MapFormatError": "mapfile",
}
__all__ = [*_LAZY, "__version__"]


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'splatloc_rt' has no attribute {name!r}")
