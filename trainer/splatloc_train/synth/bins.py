"""The viewpoint-bin constants the generator and the evaluation share.

numpy-free and numba-free, so ``splatloc-eval`` scores viewpoint bins on the light
``[eval]`` install; :mod:`.coverage` and :mod:`.viewpoint` re-export them.
"""

FEASIBLE_FRACTION = 0.3
"""A test frame is feasible for local features when one training view resolves at
least this share of its pixels."""
SCALE_BINS: tuple[float, ...] = (1.0, 1.5, 2.0, 3.0, 4.0)
"""Edges of the symmetric scale-ratio bins the sampler and the evaluation use."""
ANGLE_BINS: tuple[float, ...] = (0.0, 15.0, 30.0, 45.0)
"""Edges of the viewing-angle bins, degrees."""
