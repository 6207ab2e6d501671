"""Latency and memory of the runtime: ``splatloc-bench MAP DATA``
(``python -m splatloc_eval.bench_localize``).

Start-up (map open + validation, session creation, first frame) is reported apart
from steady state. Steady state: warm-up frames, then every test frame once per
setting, round-robin over the settings of the keypoint sweep so that machine load
hits all settings alike; median / p90 / p99 per stage and end to end; peak resident
memory of this process, which never imports torch (checked). Writes ``frames.jsonl``,
``summary.json``, ``report.md`` and ``latency_accuracy.png`` under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from splatloc_rt.cli_support import (
    HelpFormatter,
    add_common_arguments,
    check_map_path,
    fail,
    setup_logging,
)
from splatloc_rt.geometry import invert_pose, pose_error
from splatloc_rt.localizer import Localizer, LocalizerOptions
from splatloc_rt.mapfile import MapFile, MapFormatError
from splatloc_rt.memory import peak_resident_bytes, resident_bytes
from splatloc_train.data import open_dataset
from splatloc_train.workspace import write_json

from .metrics import summarize

STAGES = ("extract", "retrieve", "cull", "decode", "match", "pnp", "guided", "total")


def percentiles(values: list[float]) -> dict[str, float]:
    v = np.asarray(values, np.float64)
    return {
        "median": float(np.median(v)),
        "p90": float(np.percentile(v, 90)),
        "p99": float(np.percentile(v, 99)),
        "n": len(v),
    }


def startup(map_path: Path, options: LocalizerOptions, frame) -> tuple[dict, Localizer]:
    """Seconds to open+validate the map, to build the localizer, and of frame 1."""
    t0 = time.perf_counter()
    MapFile.open(map_path).close()
    t1 = time.perf_counter()
    loc = Localizer.from_file(map_path, options)
    t2 = time.perf_counter()
    loc.localize(frame.rgb, frame.camera)
    t3 = time.perf_counter()
    return {
        "map_open_ms": 1e3 * (t1 - t0),
        "localizer_create_ms": 1e3 * (t2 - t1),
        "first_frame_ms": 1e3 * (t3 - t2),
    }, loc


def run(
    map_path: Path,
    data: Path,
    out: Path,
    *,
    split: str = "test",
    frames: int = 0,
    warmup: int = 3,
    keypoints: tuple[int, ...] = (256, 512, 1024),
    threads: int = 2,
) -> dict:
    seq = open_dataset(data)[split]
    idx = (
        np.arange(len(seq))
        if frames <= 0
        else np.linspace(0, len(seq) - 1, min(frames, len(seq))).astype(int)
    )
    rss0 = resident_bytes()
    start, base = startup(map_path, LocalizerOptions(threads=threads), seq[int(idx[0])])
    base.close()
    locs = {
        k: Localizer.from_file(
            map_path, LocalizerOptions(threads=threads, max_keypoints=k)
        )
        for k in keypoints
    }
    for _ in range(warmup):
        for loc in locs.values():
            f = seq[int(idx[0])]
            loc.localize(f.rgb, f.camera)
    records = []
    for i in idx:
        f = seq[int(i)]
        gt = invert_pose(f.T_wc) if f.valid else None
        for k, loc in locs.items():  # round-robin over the settings
            res = loc.localize(f.rgb, f.camera)
            dt, dr = (float("inf"),) * 2
            if res.success and gt is not None:
                dt, dr = (float(x) for x in pose_error(res.cam_from_world, gt))
            records.append(
                {
                    "frame": f.name,
                    "max_keypoints": k,
                    "success": res.success,
                    "t_err_m": dt,
                    "r_err_deg": dr,
                    "num_inliers": res.num_inliers,
                    "timings_ms": res.timings_ms,
                }
            )
    mem = {name: loc.memory_report() for name, loc in locs.items()}
    for loc in locs.values():
        loc.close()
    arena = memory_sweep(map_path, data, split, min(len(idx), 10))
    assert "torch" not in sys.modules, "the runtime benchmark must not load torch"
    summary: dict = {
        "map": str(map_path),
        "map_bytes": map_path.stat().st_size,
        "frames": len(idx),
        "split": split,
        "split_frames": len(seq),
        "startup": start,
        "peak_rss_mb": peak_resident_bytes() / 2**20,
        "rss_before_mb": rss0 / 2**20,
        "memory_report": mem[max(keypoints)],
        "memory_arena": arena,
        "settings": {},
    }
    for k in keypoints:
        rs = [r for r in records if r["max_keypoints"] == k]
        acc = summarize(
            np.array([r["t_err_m"] for r in rs]), np.array([r["r_err_deg"] for r in rs])
        )
        lat = {
            s: percentiles([r["timings_ms"][s] for r in rs if s in r["timings_ms"]])
            for s in STAGES
            if any(s in r["timings_ms"] for r in rs)
        }
        summary["settings"][str(k)] = {"accuracy": acc, "latency_ms": lat}
    out.mkdir(parents=True, exist_ok=True)
    (out / "frames.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    write_json(out / "summary.json", summary)
    (out / "report.md").write_text(report_markdown(summary))
    plot_latency_accuracy(summary, out / "latency_accuracy.png")
    return summary


def probe_memory(map_path: Path, data: Path, split: str, frames: int, arena: bool):
    """One localizer in this (fresh) process: steady resident and peak memory and
    median latency, with onnxruntime's memory arena on or off."""
    seq = open_dataset(data)[split]
    idx = np.linspace(0, len(seq) - 1, min(frames, len(seq))).astype(int)
    imgs = [seq[int(i)] for i in idx]
    base = resident_bytes()
    opts = LocalizerOptions(memory_arena=arena)
    with Localizer.from_file(map_path, opts) as loc:
        loc.localize(imgs[0].rgb, imgs[0].camera)
        ms = [loc.localize(f.rgb, f.camera).timings_ms["total"] for f in imgs]
        steady = resident_bytes()
    return {
        "memory_arena": arena,
        "baseline_mb": base / 2**20,
        "steady_mb": steady / 2**20,
        "peak_mb": peak_resident_bytes() / 2**20,
        "median_ms": float(np.median(ms)),
    }


def memory_sweep(map_path: Path, data: Path, split: str, frames: int) -> list[dict]:
    """:func:`probe_memory` with the arena on and off, each in its own process."""
    import subprocess

    out = []
    for arena in (True, False):
        cmd = [
            sys.executable,
            "-m",
            "splatloc_eval.bench_localize",
            str(map_path),
            str(data),
            "--split",
            split,
            "--frames",
            str(frames),
            "--probe-arena",
            str(int(arena)),
        ]
        res = subprocess.run(cmd, check=True, capture_output=True, text=True)
        out.append(json.loads(res.stdout.strip().splitlines()[-1]))
    return out


def report_markdown(s: dict) -> str:
    st = s["startup"]
    lines = [
        "# Runtime latency and memory",
        "",
        f"Map `{Path(s['map']).name}` ({s['map_bytes'] / 1e6:.2f} MB), {s['frames']} "
        f"frames, each localized once per setting (round-robin). Peak resident memory "
        f"of the runtime process: **{s['peak_rss_mb']:.0f} MB**.",
        "",
        f"Start-up: map open + validation {st['map_open_ms']:.1f} ms, localizer "
        f"creation {st['localizer_create_ms']:.0f} ms, first frame "
        f"{st['first_frame_ms']:.0f} ms.",
        "",
        "| max keypoints | stage | median ms | p90 ms | p99 ms |",
        "|---|---|---|---|---|",
    ]
    for k, v in s["settings"].items():
        for stage, p in v["latency_ms"].items():
            lines.append(
                f"| {k} | {stage} | {p['median']:.1f} | {p['p90']:.1f} "
                f"| {p['p99']:.1f} |"
            )
    lines += [
        "",
        "| max keypoints | median cm | median deg | 1cm/1deg | 5cm/5deg | localized |",
        "|---|---|---|---|---|---|",
    ]
    for k, v in s["settings"].items():
        a = v["accuracy"]
        lines.append(
            f"| {k} | {a['median_t_cm']:.2f} | {a['median_r_deg']:.3f} | "
            f"{100 * a['recall_1cm_1deg']:.1f}% | {100 * a['recall_5cm_5deg']:.1f}% | "
            f"{100 * a['localized']:.1f}% |"
        )
    lines += [
        "",
        "One localizer per process (fresh), onnxruntime memory arena on and off:",
        "",
        "| memory arena | steady resident MB | peak MB | median ms |",
        "|---|---|---|---|",
    ]
    for m in s["memory_arena"]:
        lines.append(
            f"| {'on' if m['memory_arena'] else 'off'} | {m['steady_mb']:.0f} | "
            f"{m['peak_mb']:.0f} | {m['median_ms']:.0f} |"
        )
    lines += ["", "![latency vs accuracy](latency_accuracy.png)", ""]
    return "\n".join(lines)


def plot_latency_accuracy(s: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ks = sorted(s["settings"], key=int)
    lat = [s["settings"][k]["latency_ms"]["total"]["median"] for k in ks]
    tail = [
        s["settings"][k]["latency_ms"]["total"]["p90"]
        - s["settings"][k]["latency_ms"]["total"]["median"]
        for k in ks
    ]
    rec = [100 * s["settings"][k]["accuracy"]["recall_2cm_2deg"] for k in ks]
    fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=110)
    ax.errorbar(lat, rec, xerr=[np.zeros(len(ks)), tail], marker="o", capsize=3)
    for k, x, y in zip(ks, lat, rec, strict=True):
        ax.annotate(f"{k} kpts", (x, y), textcoords="offset points", xytext=(6, -10))
    ax.set_xlabel("end-to-end latency, median (bar to p90), ms")
    ax.set_ylabel("recall at 2 cm / 2 deg, %")
    ax.set_title(
        f"Latency vs accuracy over the keypoint budget\n{s['frames']} of the "
        f"{s.get('split_frames', '?')} {s.get('split', 'test')} frames (accuracy "
        f"tables: all {s.get('split_frames', '?')})",
        fontsize=10,
    )
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="splatloc-bench",
        description=__doc__.split("\n\n")[0],
        formatter_class=HelpFormatter,
    )
    p.add_argument("map", type=Path, help=".slmap file written by splatloc-export")
    p.add_argument("data", type=Path, help="dataset folder with the query frames")
    p.add_argument("--split", default="test", help="sequence of the dataset to time")
    p.add_argument(
        "--frames",
        type=int,
        default=40,
        help="frames, spread evenly over the split (0 = all)",
    )
    p.add_argument(
        "--warmup", type=int, default=3, help="untimed frames before each setting"
    )
    p.add_argument(
        "--keypoints",
        type=int,
        nargs="+",
        default=[256, 512, 1024],
        help="max_keypoints settings of the sweep",
    )
    p.add_argument(
        "--threads", type=int, default=2, help="onnxruntime intra-op threads"
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("bench_out"),
        help="folder for report.md, summary JSON and the latency plot",
    )
    p.add_argument(
        "--probe-arena", type=int, choices=[0, 1], default=None, help=argparse.SUPPRESS
    )  # internal: one memory probe, JSON out
    add_common_arguments(p)
    a = p.parse_args(argv)
    setup_logging(a)
    if a.probe_arena is not None:  # before any check: the probe measures memory
        print(
            json.dumps(
                probe_memory(a.map, a.data, a.split, a.frames, bool(a.probe_arena))
            )
        )
        return 0
    bad = check_map_path(a.map)
    if bad:
        return fail("splatloc-bench", bad)
    if a.out.exists() and not a.out.is_dir():
        return fail("splatloc-bench", f"--out {a.out} is a file; name a folder")
    try:
        MapFile.open(a.map).close()
    except (MapFormatError, OSError) as e:
        return fail("splatloc-bench", f"map {a.map}: {e}")
    try:
        open_dataset(a.data)[a.split]
    except (ValueError, OSError) as e:
        return fail("splatloc-bench", f"{e}")
    except KeyError:
        return fail("splatloc-bench", f"{a.data} has no split {a.split!r}")
    s = run(
        a.map,
        a.data,
        a.out,
        split=a.split,
        frames=a.frames,
        warmup=a.warmup,
        keypoints=tuple(a.keypoints),
        threads=a.threads,
    )
    top = s["settings"][str(max(a.keypoints))]["latency_ms"]
    print(
        f"splatloc-bench: median {top['total']['median']:.0f} ms end to end "
        f"(extract {top['extract']['median']:.0f} ms), peak RSS "
        f"{s['peak_rss_mb']:.0f} MB; report {a.out / 'report.md'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
