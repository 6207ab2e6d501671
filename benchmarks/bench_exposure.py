"""How well over-exposed frames localize, with the exposure gate off: the evidence
behind ``AcceptConfig.max_clipped_fraction``.

Each chosen test frame is brightened by each gain (x gain, clipped at 255, as
``splatloc_eval.rejection`` makes its over-exposed must-reject frames) and localized
with ``max_clipped_fraction=1`` (the gate off). Per gain: the share of clipped
pixels (as the gate counts them), accepted poses, their median error and how many
are more than 5 cm / 5 deg off (wrong), and the share the gate would reject.

    python benchmarks/bench_exposure.py demo_out/maps/MAP.slmap \\
        demo_out/scene_tiny_0 --gains 1,2,3,4,6 --frames 20
"""

from __future__ import annotations

import argparse

import numpy as np

from splatloc_rt.accept import AcceptConfig, clipped_fractions, exposure_reason
from splatloc_rt.geometry import invert_pose, pose_error
from splatloc_rt.localizer import Localizer, LocalizerOptions
from splatloc_train.data import open_dataset


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("map")
    p.add_argument("data", help="dataset folder; its test split is brightened")
    p.add_argument("--gains", default="1,2,3,4,6", help="comma-separated gains")
    p.add_argument("--frames", type=int, default=20, help="frames over the split")
    a = p.parse_args()
    seq = open_dataset(a.data, "auto")["test"]
    idx = np.linspace(0, len(seq) - 1, min(a.frames, len(seq))).round().astype(int)
    gate = AcceptConfig.max_clipped_fraction
    print(f"{len(idx)} frames of {a.data}; the gate rejects above {gate:.0%} clipped")
    print("| gain | clipped (median, max) | accepted | median error | wrong | gated |")
    print("|---|---|---|---|---|---|")
    with Localizer.from_file(a.map, LocalizerOptions(max_clipped_fraction=1.0)) as loc:
        for gain in (float(g) for g in a.gains.split(",")):
            clipped, errs, gated = [], [], 0
            for i in idx:
                f = seq[int(i)]
                img = np.clip(f.rgb.astype(np.float32) * gain, 0, 255).astype(np.uint8)
                clipped.append(sum(clipped_fractions(img)))
                gated += bool(exposure_reason(img, gate))
                res = loc.localize(img, seq.camera)
                if res.success:
                    t, r = pose_error(res.cam_from_world, invert_pose(f.T_wc))
                    errs.append((float(t), float(r)))
            e = np.array(errs).reshape(-1, 2)
            wrong = int(np.sum((e[:, 0] > 0.05) | (e[:, 1] > 5.0)))
            med = f"{100 * np.median(e[:, 0]):.2f} cm" if len(e) else "-"
            print(
                f"| x{gain:g} | {np.median(clipped):.0%}, {np.max(clipped):.0%} | "
                f"{len(e)} | {med} | {wrong} | {gated} |"
            )


if __name__ == "__main__":
    main()
