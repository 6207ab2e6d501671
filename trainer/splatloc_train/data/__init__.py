"""Dataset readers and writers; every reader returns a :class:`Dataset` of Sequences.

``open_dataset(path)`` detects the layout; ``read_<format>`` / ``write_<format>``
handle one layout each (round trips are exact up to each format's quantization).
"""

from .colmap import read_colmap, write_colmap
from .detect import FORMATS, open_dataset
from .fileio import DatasetFormatError
from .nerfstudio import read_nerfstudio, write_nerfstudio
from .niceslam import read_niceslam, write_niceslam
from .replica import read_replica, write_replica
from .scannet import read_scannet, write_scannet
from .scenes7 import read_scenes7, write_scenes7
from .scenes12 import read_scenes12, write_scenes12
from .sequence import Dataset, Frame, Sequence
from .tum import read_tum, write_tum

__all__ = [
    "FORMATS",
    "Dataset",
    "DatasetFormatError",
    "Frame",
    "Sequence",
    "open_dataset",
    "read_colmap",
    "read_nerfstudio",
    "read_niceslam",
    "read_replica",
    "read_scannet",
    "read_scenes7",
    "read_scenes12",
    "read_tum",
    "write_colmap",
    "write_nerfstudio",
    "write_niceslam",
    "write_replica",
    "write_scannet",
    "write_scenes7",
    "write_scenes12",
    "write_tum",
]
