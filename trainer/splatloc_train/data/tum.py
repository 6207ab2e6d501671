"""TUM RGB-D (Sturm et al. 2012), one sequence folder such as
``rgbd_dataset_freiburg1_desk``.

::

    rgb.txt, depth.txt     '#' comment lines, then "timestamp path" per image
    groundtruth.txt        '#' comment lines, then "timestamp tx ty tz qx qy qz qw"
    rgb/<ts>.png           640x480 8-bit colour
    depth/<ts>.png         640x480 uint16, metres = value / 5000, registered to colour

The three streams have their own clocks. Colour frames are paired with depth and
then with ground truth by TUM's ``associate.py`` rule: pairs closer than
``max_difference`` seconds, taken greedily by smallest difference, each timestamp
used once. Colour frames left without depth or pose are dropped, so the dataset is
one "train" sequence of fully valid frames (TUM has no test split of its own).

The camera is, in order: the ``camera`` argument, ``meta.json`` beside the files,
the freiburg1/2/3 calibration picked from the folder name, ROS's default
525/525/319.5/239.5. When the camera comes from the folder name, the frames are
undistorted on read with that sensor's published OpenCV coefficients (fr1 k1 = 0.26,
fr2 k1 = 0.23; fr3 images are already undistorted; :mod:`.undistort`), colour and
the registered depth alike; ``undistort=False`` reads the stored frames.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import (
    make_pose,
    matrix_to_quat_wxyz,
    quat_wxyz_to_matrix,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
)

from .fileio import (
    META_FILE,
    DatasetFormatError,
    RGBDFiles,
    depth_to_uint16,
    existing_dir,
    frames,
    meta_json,
    read_meta,
    require_file,
    staged_dir,
    write_image,
)
from .sequence import Dataset, Sequence
from .undistort import Distortion, undistorted

DEPTH_SCALE = 5000.0
ROS_DEFAULT = Camera(525.0, 525.0, 319.5, 239.5, 640, 480)
FREIBURG = {
    1: Camera(517.3, 516.5, 318.6, 255.3, 640, 480),
    2: Camera(520.9, 521.0, 325.1, 249.7, 640, 480),
    3: Camera(535.4, 539.2, 320.1, 247.6, 640, 480),
}
"""Calibrations from the TUM file-formats page, by freiburg sensor number."""
FREIBURG_DISTORTION = {
    1: Distortion(0.2624, -0.9531, -0.0054, 0.0026, 1.1633),
    2: Distortion(0.2312, -0.7849, -0.0033, -0.0001, 0.9172),
    3: Distortion(),
}
"""Their distortion (d0..d4 = k1, k2, p1, p2, k3), same page."""
EXPECTS = "rgb.txt, depth.txt and groundtruth.txt (with rgb/ and depth/ images)"
_HEADER = {
    "rgb.txt": "# color images\n# file: 'splatloc'\n# timestamp filename\n",
    "depth.txt": "# depth maps\n# file: 'splatloc'\n# timestamp filename\n",
    "groundtruth.txt": (
        "# ground truth trajectory\n# file: 'splatloc'\n"
        "# timestamp tx ty tz qx qy qz qw\n"
    ),
}


def looks_like(path: Path) -> bool:
    """True when ``path`` is a TUM RGB-D sequence folder."""
    return all(
        (path / f).is_file() for f in ("rgb.txt", "depth.txt", "groundtruth.txt")
    )


def freiburg_sensor(root: Path) -> int | None:
    """The freiburg sensor number (1-3) the folder name gives, if any."""
    m = re.search(r"(?:freiburg|fr)([123])", root.resolve().name.lower())
    return int(m.group(1)) if m else None


def default_camera(root: Path) -> Camera:
    """The freiburg calibration named by the folder, else ROS's default."""
    n = freiburg_sensor(root)
    return FREIBURG[n] if n else ROS_DEFAULT


def read_list(
    path: Path, columns: int
) -> tuple[np.ndarray, list[str], list[list[str]]]:
    """(timestamps, timestamp strings, other columns) of a TUM list file."""
    stamps, values = [], []
    text = require_file(path, f"a TUM sequence holds {EXPECTS}").read_text()
    for n, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) != columns + 1:
            raise DatasetFormatError(
                f"{path}:{n}: expected a timestamp and {columns} value(s), got {line!r}"
            )
        stamps.append(parts[0])
        values.append(parts[1:])
    try:
        t = np.array([float(s) for s in stamps], dtype=np.float64)
    except ValueError as e:
        raise DatasetFormatError(f"{path}: bad timestamp: {e}") from None
    return t, stamps, values


def associate(
    a: np.ndarray, b: np.ndarray, max_difference: float
) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (ia, ib) of timestamps closer than ``max_difference``.

    TUM's rule: candidate pairs are taken greedily by smallest difference, each
    timestamp at most once; the result is sorted by ``ia``. Candidates come from a
    sorted window per timestamp, so long sequences cost O(n log n).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    order = np.argsort(b, kind="stable")
    bs = b[order]
    lo = np.searchsorted(bs, a - max_difference, "left")
    hi = np.searchsorted(bs, a + max_difference, "right")
    count = hi - lo
    ia = np.repeat(np.arange(len(a)), count)
    offset = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    ib = order[np.repeat(lo, count) + offset]
    diff = np.abs(a[ia] - b[ib])
    keep = diff < max_difference
    ia, ib, diff = ia[keep], ib[keep], diff[keep]
    used_a = np.zeros(len(a), bool)
    used_b = np.zeros(len(b), bool)
    take = np.zeros(len(ia), bool)
    for k in np.argsort(diff, kind="stable"):  # a few candidates per frame
        if not used_a[ia[k]] and not used_b[ib[k]]:
            used_a[ia[k]] = used_b[ib[k]] = take[k] = True
    ia, ib = ia[take], ib[take]
    first = np.argsort(ia, kind="stable")
    return ia[first], ib[first]


def read_tum(
    root: Path | str,
    *,
    camera: Camera | None = None,
    max_difference: float = 0.02,
    undistort: bool = True,
) -> Dataset:
    """Read a TUM RGB-D sequence as one "train" sequence of associated frames."""
    root = existing_dir(root)
    if not max_difference > 0:
        raise ValueError(f"max_difference must be > 0 seconds, got {max_difference}")
    cam, scale = read_meta(root, default_camera(root), DEPTH_SCALE)
    t_rgb, names, rgb_files = read_list(root / "rgb.txt", 1)
    t_depth, _, depth_files = read_list(root / "depth.txt", 1)
    t_gt, _, gt = read_list(root / "groundtruth.txt", 7)
    i_rgb, i_depth = associate(t_rgb, t_depth, max_difference)
    k, i_gt = associate(t_rgb[i_rgb], t_gt, max_difference)
    i_rgb, i_depth = i_rgb[k], i_depth[k]
    if len(i_rgb) == 0:
        raise DatasetFormatError(
            f"{root}: no colour frame has both depth and ground truth within "
            f"{max_difference} s; raise max_difference or check the timestamps"
        )
    try:
        g = np.array([[float(x) for x in gt[i]] for i in i_gt], dtype=np.float64)
    except ValueError as e:
        raise DatasetFormatError(f"{root / 'groundtruth.txt'}: {e}") from None
    T_wc = make_pose(quat_wxyz_to_matrix(quat_xyzw_to_wxyz(g[:, 3:])), g[:, :3])
    loader = RGBDFiles(
        tuple(root / rgb_files[i][0] for i in i_rgb),
        tuple(root / depth_files[i][0] for i in i_depth),
        scale,
    )
    seq = Sequence(tuple(names[i] for i in i_rgb), T_wc, camera or cam, loader)
    sensor = freiburg_sensor(root)
    if undistort and camera is None and sensor and not (root / META_FILE).is_file():
        seq = undistorted(seq, FREIBURG_DISTORTION[sensor])
    return Dataset(root, "tum", {"train": seq})


def write_tum(
    root: Path | str,
    sequence: Sequence,
    *,
    fps: float = 30.0,
    start: float = 1305031102.0,
    jitter: float = 0.005,
    seed: int = 0,
    progress: bool = False,
) -> Path:
    """Write a TUM sequence whose three streams have jittered clocks.

    Frame i is at ``start + i / fps``; colour, depth and ground-truth stamps each get
    uniform noise of +-``jitter`` s, as real streams do. Frames with an invalid pose
    get no ground-truth line, so the reader drops them. meta.json records the
    camera. Depth saturates at 65535 / 5000 = 13.1 m.
    """
    if not fps > 0 or not 0 <= jitter < 0.25 / fps:
        raise ValueError(
            f"need fps > 0 and 0 <= jitter < 1/(4 fps) so streams stay associable, "
            f"got fps={fps}, jitter={jitter}"
        )
    rng = np.random.default_rng(seed)
    n = len(sequence)
    t = start + np.arange(n) / fps
    t_rgb, t_depth, t_gt = (t + rng.uniform(-jitter, jitter, n) for _ in range(3))
    with staged_dir(root, looks_like, "TUM RGB-D") as tmp:
        (tmp / "rgb").mkdir()
        (tmp / "depth").mkdir()
        lists = {"rgb.txt": [], "depth.txt": []}
        for i, f in frames(sequence, progress, "tum"):
            for key, stamp, image in (
                ("rgb.txt", t_rgb[i], f.rgb),
                ("depth.txt", t_depth[i], depth_to_uint16(f.depth, DEPTH_SCALE)),
            ):
                rel = f"{key[:-4]}/{stamp:.6f}.png"
                write_image(tmp / rel, image)
                lists[key].append(f"{stamp:.6f} {rel}\n")
        valid = np.flatnonzero(sequence.valid)
        T = sequence.T_wc[valid]
        q = quat_wxyz_to_xyzw(matrix_to_quat_wxyz(T[:, :3, :3]))
        lists["groundtruth.txt"] = [
            f"{t_gt[i]:.6f} "
            + " ".join(repr(float(x)) for x in (*T[k, :3, 3], *q[k]))
            + "\n"
            for k, i in enumerate(valid)
        ]
        for name, lines in lists.items():
            (tmp / name).write_text(_HEADER[name] + "".join(lines))
        (tmp / META_FILE).write_text(meta_json(sequence.camera, DEPTH_SCALE))
    return Path(root)
