"""Dataset readers and writers; every reader returns a :class:`Dataset` of Sequences."""

from .fileio import DatasetFormatError
from .replica import read_replica, write_replica
from .sequence import Dataset, Frame, Sequence

__all__ = [
    "Dataset",
    "DatasetFormatError",
    "Frame",
    "Sequence",
    "read_replica",
    "write_replica",
]
