"""numpy's BLAS threads against frame latency: the evidence behind
``splatloc_rt.blas``. One localizer per setting, each in its own process, localizing
the test split's frames back to back (as an app does), three settings in turn:

- ``one thread``: as shipped (``blas.one_thread`` around each call);
- ``default threads``: the limit taken away, OpenBLAS on its default threads;
- ``default, timeout 4``: the same with ``OPENBLAS_THREAD_TIMEOUT=4`` set before
  numpy loads (its idle threads sleep almost at once).

Per setting: wall p50 / p90 / p99 / max ms per frame, CPU ms per frame (all
threads), the slowest frame's stages, and right poses at 5 cm / 5 deg.

    python benchmarks/bench_blas_threads.py demo_out/maps/MAP.slmap \\
        demo_out/scene_room_0 --option latency_budget_ms=100 \\
        --option memory_arena=false
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import time

import numpy as np

SETTINGS = {
    "one thread": ({}, True),
    "default threads": ({}, False),
    "default, timeout 4": ({"OPENBLAS_THREAD_TIMEOUT": "4"}, False),
}


def child(map_path: str, data: str, options: list[str], limit: bool) -> None:
    """Localize every test frame once after 3 warm-up frames; one JSON line each."""
    import splatloc_rt.localizer as localizer
    from splatloc_eval.evaluate import localizer_options
    from splatloc_eval.metrics import is_right
    from splatloc_rt.geometry import invert_pose
    from splatloc_train.data import open_dataset

    if not limit:
        localizer.one_thread = contextlib.nullcontext
    seq = open_dataset(data, "auto")["test"]
    frames = [seq[i] for i in range(len(seq))]
    loc = localizer.Localizer.from_file(
        map_path, localizer.LocalizerOptions(**localizer_options(options))
    )
    for f in frames[:3]:
        loc.localize(f.rgb, f.camera)
    for f in frames:
        w0, c0 = time.perf_counter(), time.process_time()
        res = loc.localize(f.rgb, f.camera)
        wall, cpu = 1e3 * (time.perf_counter() - w0), 1e3 * (time.process_time() - c0)
        ok = is_right(res, invert_pose(f.T_wc))
        stages = {k: round(v, 1) for k, v in res.timings_ms.items() if k != "total"}
        print(json.dumps({"wall": wall, "cpu": cpu, "ok": bool(ok), "stages": stages}))


def main() -> None:
    from splatloc_eval.evaluate import add_option_argument, localizer_options

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("map", help=".slmap file")
    p.add_argument("data", help="dataset folder; its test split is localized")
    add_option_argument(p, "a LocalizerOptions field (repeatable), as in splatloc-eval")
    p.add_argument("--child", choices=["limit", "nolimit"], help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.child:
        return child(a.map, a.data, a.option, a.child == "limit")
    options = localizer_options(a.option)
    opts = [f"--option={o}" for o in a.option]
    print(f"{a.map} on {a.data}'s test split, options {options or 'default'}")
    print(
        "| BLAS | wall p50 / p90 / p99 / max ms | CPU ms p50 | right | slowest frame |"
    )
    print("|---|---|---|---|---|")
    for name, (env, limit) in SETTINGS.items():
        cmd = [sys.executable, __file__, a.map, a.data, *opts, "--child"]
        cmd.append("limit" if limit else "nolimit")
        run = subprocess.run(
            cmd, env={**os.environ, **env}, capture_output=True, text=True
        )
        if run.returncode:
            sys.exit(f"{name}: the child failed:\n{run.stderr}")
        out = run.stdout
        rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
        wall = np.array([r["wall"] for r in rows])
        q = np.percentile(wall, [50, 90, 99])
        slow = rows[int(np.argmax(wall))]["stages"]
        big = {k: v for k, v in slow.items() if v >= 5}
        print(
            f"| {name} | {q[0]:.0f} / {q[1]:.0f} / {q[2]:.0f} / {wall.max():.0f} | "
            f"{np.median([r['cpu'] for r in rows]):.0f} | "
            f"{sum(r['ok'] for r in rows)} / {len(rows)} | {big} |"
        )


if __name__ == "__main__":
    main()
