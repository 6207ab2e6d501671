"""Queries from a rolled device (a phone in portrait, a tilted headset), with and
without its measured gravity: the evidence behind the upright turn
(``splatloc_rt.localizer.upright_turn_deg``).

Each chosen test frame is turned in-plane by each roll (``warp.warp_matrix``: the
image of a camera rolled about its axis, corners cropped to black; exact for a
principal point at the centre) and its ground truth rolled with it. Per roll and
per mode (gravity passed or not, interleaved on one localizer): recall at 5 cm /
5 deg, wrong accepted poses, median milliseconds in all and in extraction (each
warp tried is one more extraction).

    python benchmarks/bench_roll.py demo_out/maps/MAP.slmap demo_out/scene_room_0 \\
        --rolls 0,30,90 --frames 30
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from splatloc_eval.evaluate import WORLD_DOWN
from splatloc_eval.metrics import is_right
from splatloc_rt.geometry import invert_pose
from splatloc_rt.localizer import Localizer, LocalizerOptions
from splatloc_rt.warp import warp_matrix
from splatloc_train.data import open_dataset


def rolled(rgb: np.ndarray, T_wc: np.ndarray, roll_deg: float):
    """(the image turned by ``roll_deg``, the rolled camera's world-to-camera)."""
    h, w = rgb.shape[:2]
    M = warp_matrix(w, h, roll_deg)
    R = np.eye(4)
    R[:2, :2] = M[:, :2]
    return cv2.warpAffine(rgb, M, (w, h)), R @ invert_pose(T_wc)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("map")
    p.add_argument("data", help="dataset folder; its test split is rolled")
    p.add_argument("--rolls", default="0,30,90", help="comma-separated degrees")
    p.add_argument("--frames", type=int, default=30, help="frames over the split")
    a = p.parse_args()
    seq = open_dataset(a.data, "auto")["test"]
    idx = np.linspace(0, len(seq) - 1, min(a.frames, len(seq))).round().astype(int)
    print(f"{len(idx)} frames of {a.data}")
    print("| roll | gravity | 5cm/5° | wrong | median ms | median extraction ms |")
    print("|---|---|---|---|---|---|")
    with Localizer.from_file(a.map, LocalizerOptions()) as loc:
        loc.localize(seq[0].rgb, seq.camera)  # warm-up
        for roll in (float(r) for r in a.rolls.split(",")):
            rows: dict[bool, list] = {False: [], True: []}
            for i in idx:
                f = seq[int(i)]
                img, truth = rolled(f.rgb, f.T_wc, roll)
                for given in (False, True):  # interleaved: the same load on both
                    g = truth[:3, :3] @ WORLD_DOWN if given else None
                    res = loc.localize(img, seq.camera, gravity=g)
                    ok = is_right(res, truth)
                    ms = res.timings_ms
                    rows[given].append((ok, res.success and not ok, ms["total"], ms))
            for given, rs in rows.items():
                ok = sum(r[0] for r in rs)
                print(
                    f"| {roll:g}° | {'yes' if given else 'no'} | "
                    f"{100 * ok / len(rs):.1f} % | {sum(r[1] for r in rs)} | "
                    f"{np.median([r[2] for r in rs]):.0f} | "
                    f"{np.median([r[3].get('extract', 0.0) for r in rs]):.0f} |"
                )


if __name__ == "__main__":
    main()
