"""Evaluate the classical SIFT baseline like ``splatloc-eval`` evaluates a map:
``python -m splatloc_eval.baselines.evaluate_sift DATA --out DIR``.

The SIFT map is built from the dataset's training split (the same keyframes the
trainer uses) in this process, then every test frame is localized; the summary adds
the map's size on a device and this process's peak memory.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from splatloc_rt.memory import peak_resident_bytes
from splatloc_train.data import open_dataset

from ..evaluate import (
    evaluate_sequence,
    format_view_bins,
    score_viewpoints,
    write_results,
)
from ..metrics import format_summary
from ..rejection import (
    evaluate_must_reject,
    format_rejection,
    must_reject_items,
    rejection_summary,
    write_rejection,
)
from .classical_sift import SiftLocalizer, SiftMap


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("data", type=Path)
    p.add_argument("--out", type=Path, default=Path("eval_sift"))
    p.add_argument("--split", default="test")
    p.add_argument(
        "--train-data",
        type=Path,
        default=None,
        help="dataset whose training split builds the SIFT map (default: DATA; a "
        "test-only scene of splatloc-synth --test-only needs its full scene here)",
    )
    p.add_argument(
        "--must-reject",
        action="append",
        default=[],
        metavar="DATA",
        help="another place whose test split must be rejected (as splatloc-eval)",
    )
    p.add_argument(
        "--reject-synthetic",
        type=int,
        default=0,
        metavar="N",
        help="N must-reject frames per synthetic kind (as splatloc-eval)",
    )
    a = p.parse_args(argv)
    ds = open_dataset(a.data)
    train = open_dataset(a.train_data).train if a.train_data else ds.train
    sift_map = SiftMap.build(train, progress=False)
    t0 = time.perf_counter()
    with SiftLocalizer(sift_map) as loc:
        records, summary = evaluate_sequence(loc, ds[a.split])
        summary["wall_s"] = time.perf_counter() - t0
        rejects = []
        if a.must_reject or a.reject_synthetic:
            others = [(d, open_dataset(d)["test"]) for d in a.must_reject]
            items = must_reject_items(ds[a.split], others, a.reject_synthetic)
            rejects = evaluate_must_reject(loc, items)
    summary["rejection"] = rejection_summary(records, rejects, loc.config)
    write_rejection(a.out, rejects, summary["rejection"])
    summary["peak_rss_mb"] = peak_resident_bytes() / 2**20
    summary["map_bytes"] = sift_map.size_bytes
    bins = score_viewpoints(records, summary, a.data, a.split)
    write_results(a.out, records, summary)
    print(f"classical SIFT: {format_summary(summary)}")
    if bins:
        print(format_view_bins(bins))
    print(format_rejection(summary["rejection"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
