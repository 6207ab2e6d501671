"""Offline scene generator: a numba ray caster over textured quads and boxes.

``generate(out, "room", seed=0)`` (or ``splatloc-synth out``) writes a furnished room
or apartment, seen by a training and a disjoint test camera path, in the
Semantic-NeRF Replica layout plus meta.json; ``build`` gives the same scene as lazily
rendered Sequences without writing anything.
"""

from .generate import GENERATOR_VERSION, SynthScene, build, generate
from .presets import PRESETS, Preset, get_preset

__all__ = [
    "GENERATOR_VERSION",
    "PRESETS",
    "Preset",
    "SynthScene",
    "build",
    "generate",
    "get_preset",
]
