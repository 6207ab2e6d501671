"""Latency and memory of the runtime: ``splatloc-bench MAP DATA``
(``python -m splatloc_eval.bench_localize``).

Start-up (map open + validation, session creation, first frame) is reported apart
from steady state. Steady state: warm-up frames, then every test frame once per
setting, round-robin over the settings of the keypoint sweep so that machine load
hits all settings alike; median / p90 / p99 per stage and end to end; peak resident
memory of this process, which never imports torch (checked). Writes ``frames.jsonl``,
``summary.json``, ``report.md`` and ``latency_accuracy.png`` under ``--out``.

``--against DIR`` times another checkout's runtime side by side (``git worktree add
DIR main``): a child process imports ``splatloc_rt`` from ``DIR/runtime`` and
localizes each frame in lockstep with this one, with the same ``--option``
settings, the two taking turns at going first, so that machine load hits both alike;
the report compares per-stage percentiles, the stages after extraction as a share of
extraction, accuracy and how many poses moved.

``--sift`` adds the classical SIFT baseline (its map built from DATA's training split)
to the same round-robin, so the report's latency ratio comes from one run.
``--option NAME=VALUE`` sets a ``LocalizerOptions`` field for every localizer of the
run (e.g. ``latency_budget_ms=100``), the memory probes included.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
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
from splatloc_rt.localizer import STAGES as LOCALIZER_STAGES
from splatloc_rt.localizer import Localizer, LocalizerOptions
from splatloc_rt.mapfile import MapFile, MapFormatError
from splatloc_rt.memory import peak_resident_bytes, resident_bytes
from splatloc_train.data import open_dataset
from splatloc_train.workspace import write_json

from .evaluate import add_option_argument, localizer_options
from .metrics import summarize, within

STAGES = (*LOCALIZER_STAGES, "after_extract", "total")
"""Stages reported; ``after_extract`` is ``total`` less ``extract`` (issue 15's
budget for the stages after extraction is a share of extraction)."""


def percentiles(values: list[float]) -> dict[str, float]:
    v = np.asarray(values, np.float64)
    return {
        "median": float(np.median(v)),
        "p90": float(np.percentile(v, 90)),
        "p99": float(np.percentile(v, 99)),
        "n": len(v),
    }


VIDEO_FRAME_MS = 1000.0 / 30.0
"""Timestamp step of ``--video``: the generated paths are 30 fps streams."""


def with_after_extract(timings: dict[str, float]) -> dict[str, float]:
    return {**timings, "after_extract": timings["total"] - timings.get("extract", 0)}


def serve(map_path: Path, data: Path, split: str, threads: int, options: dict) -> int:
    """The child of ``--against``: says which runtime it imported, then localizes
    the frames named on stdin (``index max_keypoints``), one JSON line each, with
    the parent's ``--option`` settings; only the public runtime API, so that older
    checkouts serve too."""
    import splatloc_rt

    seq = open_dataset(data)[split]
    print(json.dumps({"runtime": str(Path(splatloc_rt.__file__).parent)}), flush=True)
    locs: dict[int, Localizer] = {}
    for line in sys.stdin:
        i, k = (int(x) for x in line.split())
        if k not in locs:
            opts = LocalizerOptions(
                **{"threads": threads, **options, "max_keypoints": k}
            )
            locs[k] = Localizer.from_file(map_path, opts)
        f = seq[i]
        res = locs[k].localize(f.rgb, f.camera)
        out = {
            "success": res.success,
            "cam_from_world": res.cam_from_world.tolist(),
            "num_inliers": res.num_inliers,
            "timings_ms": res.timings_ms,
        }
        print(json.dumps(out), flush=True)
    return 0


class Against:
    """Another checkout's runtime in a child process (:func:`serve`), one frame
    at a time."""

    def __init__(
        self,
        root: Path,
        map_path: Path,
        data: Path,
        split: str,
        threads: int,
        option_args: tuple[str, ...] = (),
    ):
        runtime = (root / "runtime").resolve()
        if not (runtime / "splatloc_rt").is_dir():
            raise ValueError(f"--against {root}: no runtime/splatloc_rt in it")
        env = {**os.environ, "PYTHONPATH": str(runtime)}
        cmd = [sys.executable, "-m", "splatloc_eval.bench_localize", str(map_path)]
        cmd += [str(data), "--split", split, "--threads", str(threads), "--serve"]
        cmd += [f"--option={o}" for o in option_args]
        self._proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env
        )
        got = Path(self._reply()["runtime"]).resolve()
        if got != runtime / "splatloc_rt":
            self.close()
            raise RuntimeError(f"--against child imported {got}, not {runtime}")

    def _reply(self) -> dict:
        line = self._proc.stdout.readline()
        if not line:
            raise RuntimeError("the --against child exited (see its stderr)")
        return json.loads(line)

    def localize(self, index: int, max_keypoints: int) -> dict:
        self._proc.stdin.write(f"{index} {max_keypoints}\n")
        self._proc.stdin.flush()
        return self._reply()

    def close(self) -> None:
        self._proc.stdin.close()
        self._proc.wait()


def record(f, k: int, gt, success: bool, T: np.ndarray, inliers: int, timings):
    dt, dr = (float("inf"),) * 2
    if success and gt is not None:
        dt, dr = (float(x) for x in pose_error(T, gt))
    return {
        "frame": f.name,
        "max_keypoints": k,
        "success": success,
        "t_err_m": dt,
        "r_err_deg": dr,
        "num_inliers": inliers,
        "timings_ms": with_after_extract(timings),
        "cam_from_world": np.asarray(T).tolist(),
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


def default_keypoints(top: int) -> tuple[int, ...]:
    """The sweep when none is named: the map's own ``max_keypoints`` (what users
    get, the row the summary line and the demo report) and its half and quarter."""
    return (top // 4, top // 2, top)


def run(
    map_path: Path,
    data: Path,
    out: Path,
    *,
    split: str = "test",
    frames: int = 0,
    warmup: int = 3,
    keypoints: tuple[int, ...] | None = None,
    threads: int = 2,
    against: Path | None = None,
    option_args: tuple[str, ...] = (),
    sift: bool = False,
    video: bool = False,
) -> dict:
    """Time the map's localizers (one per ``keypoints`` setting) frame by frame,
    round-robin, beside SIFT and another checkout when asked. ``video``: every frame
    of the split in order through ``localize_for_video`` at 30 fps (``frames`` is
    ignored; SIFT, which has no video mode, localizes each frame; ``main`` refuses
    it with ``against``, whose child serves ``localize`` only)."""
    options = localizer_options(option_args)
    seq = open_dataset(data)[split]
    idx = (
        np.arange(len(seq))
        if frames <= 0 or video
        else np.linspace(0, len(seq) - 1, min(frames, len(seq))).astype(int)
    )
    rss0 = resident_bytes()
    opts = LocalizerOptions(**{"threads": threads, **options})
    start, base = startup(map_path, opts, seq[int(idx[0])])
    keypoints = keypoints or default_keypoints(base.options.max_keypoints)
    base.close()
    locs = {
        k: Localizer.from_file(map_path, dataclasses.replace(opts, max_keypoints=k))
        for k in keypoints
    }
    sift_loc = _sift_localizer(data) if sift else None
    sift_records = []
    other = (
        Against(against, map_path, data, split, threads, option_args)
        if against
        else None
    )
    for _ in range(warmup):
        for k, loc in locs.items():
            f = seq[int(idx[0])]
            loc.localize(f.rgb, f.camera)
            if other:
                other.localize(int(idx[0]), k)
    records = []
    for n, i in enumerate(idx):
        f = seq[int(i)]
        gt = invert_pose(f.T_wc) if f.valid else None
        for m, (k, loc) in enumerate(locs.items()):  # round-robin over the settings
            first = other is not None and (n + m) % 2 == 1  # taking turns
            r = other.localize(int(i), k) if first else None
            if video:
                res = loc.localize_for_video(f.rgb, f.camera, n * VIDEO_FRAME_MS)
            else:
                res = loc.localize(f.rgb, f.camera)
            if other and not first:
                r = other.localize(int(i), k)
            records.append(
                record(
                    f, k, gt, res.success, res.cam_from_world, res.num_inliers,
                    res.timings_ms,
                )
                | {"tracked": res.tracked, "quick": res.quick}
            )  # fmt: skip
            if r is not None:
                records[-1]["against"] = record(
                    f, k, gt, r["success"], np.array(r["cam_from_world"]),
                    r["num_inliers"], r["timings_ms"],
                )  # fmt: skip
        if sift_loc is not None:
            res = sift_loc.localize(f.rgb, f.camera)
            sift_records.append(
                record(
                    f, 0, gt, res.success, res.cam_from_world, res.num_inliers,
                    res.timings_ms,
                )
            )  # fmt: skip
    if other:
        other.close()
    if sift_loc is not None:
        sift_loc.close()
    mem = {name: loc.memory_report() for name, loc in locs.items()}
    for loc in locs.values():
        loc.close()
    arena = memory_sweep(map_path, data, split, min(len(idx), 10), option_args)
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
        "options": list(option_args),
        "video": video,
        "settings": {},
    }
    for k in keypoints:
        rs = [r for r in records if r["max_keypoints"] == k]
        summary["settings"][str(k)] = setting_summary(rs)
        if sift_records:
            summary["sift"] = setting_summary(sift_records)
        if against:
            summary.setdefault("against", {"checkout": checkout_name(against)})
            summary["against"][str(k)] = {
                **setting_summary([r["against"] for r in rs]),
                "poses_moved": poses_moved(rs),
            }
    out.mkdir(parents=True, exist_ok=True)
    (out / "frames.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    write_json(out / "summary.json", summary)
    (out / "report.md").write_text(report_markdown(summary))
    plot_latency_accuracy(summary, out / "latency_accuracy.png")
    return summary


def _sift_localizer(data: Path):
    """The classical SIFT baseline with its map built from ``data``'s training
    split (the same construction as its evaluation)."""
    from .baselines.classical_sift import SiftLocalizer, SiftMap

    return SiftLocalizer(SiftMap.build(open_dataset(data).train, progress=False))


def checkout_name(root: Path) -> str:
    """``folder @ commit`` of a checkout (no machine path in reports)."""
    head = subprocess.run(
        ["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
        capture_output=True,
        text=True,
    ).stdout.strip()
    return f"{root.resolve().name} @ {head or 'unknown commit'}"


def setting_summary(rs: list[dict]) -> dict:
    """Accuracy and per-stage latency percentiles of one setting's records."""
    acc = summarize(
        np.array([r["t_err_m"] for r in rs]), np.array([r["r_err_deg"] for r in rs])
    )
    acc["wrong_accepted"] = sum(
        r["success"] and not within(r["t_err_m"], r["r_err_deg"]) for r in rs
    )
    acc["tracked"] = sum(bool(r.get("tracked")) for r in rs)
    acc["quick"] = sum(bool(r.get("quick")) for r in rs)
    lat = {
        s: percentiles([r["timings_ms"][s] for r in rs if s in r["timings_ms"]])
        for s in STAGES
        if any(s in r["timings_ms"] for r in rs)
    }
    return {"accuracy": acc, "latency_ms": lat}


def poses_moved(rs: list[dict]) -> dict:
    """Frames whose accept/reject differs between the two runtimes, and the
    largest change of an accepted pose (translation m, rotation deg)."""
    both = [r for r in rs if r["success"] and r["against"]["success"]]
    gaps = [
        pose_error(
            np.array(r["cam_from_world"]), np.array(r["against"]["cam_from_world"])
        )
        for r in both
    ]
    return {
        "verdict_differs": sum(r["success"] != r["against"]["success"] for r in rs),
        "max_t_m": float(max((g[0] for g in gaps), default=0.0)),
        "max_r_deg": float(max((g[1] for g in gaps), default=0.0)),
    }


def probe_memory(
    map_path: Path, data: Path, split: str, frames: int, arena: bool, options=None
):
    """One localizer in this (fresh) process: steady resident and peak memory and
    median latency, with onnxruntime's memory arena on or off (off also hands the
    freed heap back to the OS after each frame, as ``memory_arena=False`` does).
    Frames are read one at a time, as an app gets them: holding the whole set
    (20 frames with depth, about 40 MB) counted the benchmark's data as ours."""
    seq = open_dataset(data)[split]
    idx = np.linspace(0, len(seq) - 1, min(frames, len(seq))).astype(int)
    base = resident_bytes()
    opts = LocalizerOptions(**{**(options or {}), "memory_arena": arena})
    with Localizer.from_file(map_path, opts) as loc:
        ms = []
        for n, i in enumerate([idx[0], *idx]):  # the first frame warms up
            f = seq[int(i)]
            res = loc.localize(f.rgb, f.camera)
            if n:
                ms.append(res.timings_ms["total"])
            del f
        steady = resident_bytes()
    return {
        "memory_arena": arena,
        "baseline_mb": base / 2**20,
        "steady_mb": steady / 2**20,
        "peak_mb": peak_resident_bytes() / 2**20,
        "median_ms": float(np.median(ms)),
    }


def memory_sweep(
    map_path: Path, data: Path, split: str, frames: int, option_args=()
) -> list[dict]:
    """:func:`probe_memory` with the arena on and off, each in its own process."""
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
            *(x for o in option_args for x in ("--option", o)),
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
        f"frames, each localized once per setting (round-robin)"
        + (
            ", in order as a 30 fps stream (`localize_for_video`; SIFT localizes "
            "each frame)"
            if s.get("video")
            else ""
        )
        + f". Peak resident memory of the runtime process: "
        f"**{s['peak_rss_mb']:.0f} MB**.",
        "",
        f"Start-up: map open + validation {st['map_open_ms']:.1f} ms, localizer "
        f"creation {st['localizer_create_ms']:.0f} ms, first frame "
        f"{st['first_frame_ms']:.0f} ms."
        + (f" Options: `{' '.join(s['options'])}`." if s.get("options") else ""),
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
    if "sift" in s:
        for stage, p in s["sift"]["latency_ms"].items():
            lines.append(
                f"| SIFT | {stage} | {p['median']:.1f} | {p['p90']:.1f} "
                f"| {p['p99']:.1f} |"
            )
    lines += [
        "",
        "| max keypoints | median cm | median deg | 1cm/1deg | 5cm/5deg | localized "
        "| wrong accepted | tracked | quick |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    accuracy = {k: v["accuracy"] for k, v in s["settings"].items()}
    if "sift" in s:
        accuracy["SIFT"] = s["sift"]["accuracy"]
    for k, a in accuracy.items():
        lines.append(
            f"| {k} | {a['median_t_cm']:.2f} | {a['median_r_deg']:.3f} | "
            f"{100 * a['recall_1cm_1deg']:.1f}% | {100 * a['recall_5cm_5deg']:.1f}% | "
            f"{100 * a['localized']:.1f}% | {a['wrong_accepted']} | "
            f"{a.get('tracked', 0)} | {a.get('quick', 0)} |"
        )
    if "sift" in s:
        sift = s["sift"]["latency_ms"]["total"]
        lines += ["", "End to end against the SIFT baseline, same run (ms):", ""]
        lines += ["| max keypoints | ours median / p99 | SIFT median / p99 | ratio |"]
        lines += ["|---|---|---|---|"]
        for k, v in s["settings"].items():
            t = v["latency_ms"]["total"]
            lines.append(
                f"| {k} | {t['median']:.0f} / {t['p99']:.0f} | {sift['median']:.0f} "
                f"/ {sift['p99']:.0f} | {t['median'] / sift['median']:.2f}x |"
            )
    lines += [
        "",
        "One localizer per process (fresh): onnxruntime's memory arena on, and off "
        "(activations freed after each run, the freed heap handed back to the OS "
        "after each frame):",
        "",
        "| memory arena | steady resident MB | peak MB | median ms |",
        "|---|---|---|---|",
    ]
    for m in s["memory_arena"]:
        lines.append(
            f"| {'on' if m['memory_arena'] else 'off'} | {m['steady_mb']:.0f} | "
            f"{m['peak_mb']:.0f} | {m['median_ms']:.0f} |"
        )
    if "against" in s:
        lines += against_markdown(s)
    lines += ["", "![latency vs accuracy](latency_accuracy.png)", ""]
    return "\n".join(lines)


def _share(latency: dict) -> str:
    """Median of the stages after extraction over median extraction."""
    ratio = latency["after_extract"]["median"] / latency["extract"]["median"]
    return f"{100 * ratio:.1f} %"


def against_markdown(s: dict) -> list[str]:
    """The ``--against`` tables: latency per stage, then accuracy, both runtimes."""
    lines = [
        "",
        f"## Side by side with `{s['against']['checkout']}`",
        "",
        "Same frames in lockstep, the two processes taking turns at going first. "
        "ms as median / p90 / p99.",
        "",
        "| max keypoints | stage | this | against |",
        "|---|---|---|---|",
    ]
    for k, v in s["settings"].items():
        theirs = s["against"][k]["latency_ms"]
        for stage, p in v["latency_ms"].items():
            q = theirs.get(stage)
            cells = [
                f"{x['median']:.1f} / {x['p90']:.1f} / {x['p99']:.1f}" if x else "-"
                for x in (p, q)
            ]
            lines.append(f"| {k} | {stage} | {cells[0]} | {cells[1]} |")
        lines.append(
            f"| {k} | after extraction / extraction | {_share(v['latency_ms'])} | "
            f"{_share(theirs)} |"
        )
    lines += [
        "",
        "| max keypoints | runtime | median cm | 1cm/1deg | 5cm/5deg | wrong accepted "
        "| verdicts differing | largest pose change |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for k, v in s["settings"].items():
        moved = s["against"][k]["poses_moved"]
        for name, a in (
            ("this", v["accuracy"]),
            ("against", s["against"][k]["accuracy"]),
        ):
            lines.append(
                f"| {k} | {name} | {a['median_t_cm']:.3f} | "
                f"{100 * a['recall_1cm_1deg']:.1f}% | "
                f"{100 * a['recall_5cm_5deg']:.1f}% | {a['wrong_accepted']} | "
                f"{moved['verdict_differs']} | "
                f"{100 * moved['max_t_m']:.3f} cm / {moved['max_r_deg']:.4f} deg |"
            )
    return lines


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
    for i, (k, x, y) in enumerate(zip(ks, lat, rec, strict=True)):
        # one line lower per setting: settings often land on the same point
        dy = 6 - 12 * i
        ax.annotate(f"{k} kpts", (x, y), textcoords="offset points", xytext=(6, dy))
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
        default=None,
        help="max_keypoints settings of the sweep (default: the map's own "
        "max_keypoints, its half and its quarter). With memory_arena=false, time one: "
        "localizers in one process fault in the pages each other's release handed "
        "back",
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
        "--against",
        type=Path,
        default=None,
        help="another checkout of this repository (git worktree add DIR main) whose "
        "runtime localizes the same frames side by side, in a child process, with "
        "the same --option settings",
    )
    add_option_argument(
        p,
        "a LocalizerOptions field for every localizer of the run, as in "
        "splatloc-eval (e.g. latency_budget_ms=100; repeatable)",
    )
    p.add_argument(
        "--sift",
        action="store_true",
        help="also localize every frame with the classical SIFT baseline (its map "
        "built from DATA's training split) in the same round-robin, and report our "
        "latency over its",
    )
    p.add_argument(
        "--video",
        action="store_true",
        help="every frame of the split in order through localize_for_video at 30 "
        "fps (--frames is ignored; the report counts the tracked frames)",
    )
    p.add_argument(
        "--probe-arena", type=int, choices=[0, 1], default=None, help=argparse.SUPPRESS
    )  # internal: one memory probe, JSON out
    p.add_argument(
        "--serve", action="store_true", help=argparse.SUPPRESS
    )  # internal: the child of --against
    add_common_arguments(p)
    a = p.parse_args(argv)
    setup_logging(a)
    options = localizer_options(a.option)
    try:
        LocalizerOptions(**options)
    except ValueError as e:
        return fail("splatloc-bench", str(e))
    if a.serve:
        return serve(a.map, a.data, a.split, a.threads, options)
    if a.probe_arena is not None:  # before any check: the probe measures memory
        probe = probe_memory(
            a.map, a.data, a.split, a.frames, bool(a.probe_arena), options
        )
        print(json.dumps(probe))
        return 0
    bad = check_map_path(a.map)
    if bad:
        return fail("splatloc-bench", bad)
    if a.out.exists() and not a.out.is_dir():
        return fail("splatloc-bench", f"--out {a.out} is a file; name a folder")
    if a.against and not (a.against / "runtime" / "splatloc_rt").is_dir():
        return fail("splatloc-bench", f"--against {a.against}: not a checkout")
    if a.against and a.video:
        return fail(
            "splatloc-bench",
            "--video with --against: the other checkout serves localize only; "
            "time the stream without --against",
        )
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
        keypoints=tuple(a.keypoints or ()),
        threads=a.threads,
        against=a.against,
        option_args=tuple(a.option),
        sift=a.sift,
        video=a.video,
    )
    top = s["settings"][max(s["settings"], key=int)]["latency_ms"]
    print(
        f"splatloc-bench: median {top['total']['median']:.0f} ms end to end "
        f"(extract {top['extract']['median']:.0f} ms), peak RSS "
        f"{s['peak_rss_mb']:.0f} MB; report {a.out / 'report.md'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
