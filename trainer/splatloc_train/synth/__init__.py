"""Offline scene generator (numba ray caster over textured quads)."""
