"""Several maps on the same frames, interleaved frame by frame in one process, so
that load and thermal state fall on every map alike: right / wrong at 5 cm / 5 deg,
median, p90 and p99 of the whole frame and of extraction and matching.

    python benchmarks/bench_interleaved.py demo_out/scene_room_0 A.slmap B.slmap \\
        --option latency_budget_ms=100 --option memory_arena=false

With the arena off, localizers sharing a process fault in pages each other's
release handed back, so absolute times run higher than one map per process
(``splatloc-bench``); compare the rows, not the milliseconds.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from splatloc_eval.evaluate import add_option_argument, localizer_options
from splatloc_eval.metrics import is_right
from splatloc_rt.geometry import invert_pose
from splatloc_rt.localizer import Localizer, LocalizerOptions
from splatloc_train.data import open_dataset


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("data", help="dataset folder; its test split is localized")
    p.add_argument("maps", nargs="+", help=".slmap files")
    add_option_argument(p, "a LocalizerOptions field (repeatable)")
    a = p.parse_args()
    seq = open_dataset(a.data, "auto")["test"]
    options = localizer_options(a.option)
    opts = LocalizerOptions(**options)
    locs = [Localizer.from_file(m, opts) for m in a.maps]
    for loc in locs:  # warm-up
        for i in range(min(3, len(seq))):
            loc.localize(seq[i].rgb, seq.camera)
    rows: list[list[tuple]] = [[] for _ in locs]
    for i in range(len(seq)):
        f = seq[i]
        for loc, out in zip(locs, rows, strict=True):
            res = loc.localize(f.rgb, f.camera)
            ok = is_right(res, invert_pose(f.T_wc))
            ms = res.timings_ms
            out.append((ok, res.success and not ok, ms["total"], ms.get("extract", 0),
                        ms.get("match", 0)))  # fmt: skip
    print(f"{len(seq)} frames of {a.data}, options {options or 'default'}")
    print("| map | right | wrong | ms p50 / p90 / p99 | extract p50 | match p50 |")
    print("|---|---|---|---|---|---|")
    for m, out in zip(a.maps, rows, strict=True):
        v = np.array(out, float)
        tot = np.percentile(v[:, 2], [50, 90, 99])
        print(
            f"| {Path(m).name} | {int(v[:, 0].sum())} | {int(v[:, 1].sum())} | "
            f"{tot[0]:.0f} / {tot[1]:.0f} / {tot[2]:.0f} | {np.median(v[:, 3]):.0f} | "
            f"{np.median(v[:, 4]):.1f} |"
        )
    for loc in locs:
        loc.close()


if __name__ == "__main__":
    main()
