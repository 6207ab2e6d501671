"""Dataset readers and writers; every reader returns a :class:`Dataset` of Sequences."""

from .sequence import Dataset, Frame, Sequence

__all__ = ["Dataset", "Frame", "Sequence"]
