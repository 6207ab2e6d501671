"""Offline scene generator: a numba ray caster over textured quads and boxes.

``generate(out, "room", seed=0)`` (or ``splatloc-synth out``) writes a furnished room
or apartment, seen by a training and a disjoint test camera path, in the
Semantic-NeRF Replica layout plus meta.json; ``build`` gives the same scene as lazily
rendered Sequences without writing anything.
"""

# Lazy (PEP 562): the evaluation reads the bin constants of ``coverage`` and
# ``viewpoint`` without numba or scipy, which only the generator needs.
_EXPORTS = {
    "GENERATOR_VERSION": "generate",
    "SynthScene": "generate",
    "build": "generate",
    "generate": "generate",
    "PRESETS": "presets",
    "Preset": "presets",
    "get_preset": "presets",
}


def __getattr__(name: str):
    if name in _EXPORTS:
        from importlib import import_module

        value = getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value  # over the submodule the import bound to "generate"
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "GENERATOR_VERSION",
    "PRESETS",
    "Preset",
    "SynthScene",
    "build",
    "generate",
    "get_preset",
]
