"""``splatloc-demo``: the whole toolkit on the built-in generated room, in one run.

generate the scene -> train the workspace -> export maps -> evaluate our map and the
baselines on the same test frames (each in its own torch-free process, so peak memory
is the runtime's) -> latency/memory benchmark -> ``report/index.md`` with figures.
Every step reuses what a previous run left in ``--out``, so a re-run is quick. The
rows are in :mod:`.variants`, the figures in :mod:`.report`, the prose in
``templates/``.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from splatloc_rt.cli_support import (
    HelpFormatter,
    add_common_arguments,
    fail,
    setup_logging,
)
from splatloc_rt.localizer import STAGES
from splatloc_rt.mapfile import MapFile

from .rejection import report_section
from .report import (
    ar_overlay,
    draw_matches,
    plot_errors,
    plot_view_bins,
    render,
    save_small,
    table,
)
from .variants import (
    BENCH_ROWS,
    VARIANTS_FULL,
    VARIANTS_GAUSSIANS,
    VARIANTS_QUICK,
    VIDEO_ROWS,
    VIEWPOINT_ABLATIONS,
    VIEWPOINT_ROWS,
    Variant,
    train_config,
)


def log(msg: str) -> None:
    logging.getLogger("splatloc-demo").info(f"[demo {time.strftime('%H:%M:%S')}] {msg}")


def step_scene(out: Path, preset: str, seed: int) -> Path:
    from splatloc_train.synth.generate import generate

    data = out / f"scene_{preset}_{seed}"
    if (data / "meta.json").exists():
        log(f"scene {data} exists, reused")
        return data
    log(f"generating the {preset!r} scene (seed {seed}) ...")
    s = generate(data, preset, seed=seed, progress=True)
    log(f"scene written: {s['frames']} frames at {s['size']}")
    return data


def step_viewpoint_scene(out: Path, preset: str, seed: int) -> Path:
    """The viewpoint test split of the same scene (same training frames, so the
    demo's maps evaluate on it): views up to 4x closer/farther and 45 deg off."""
    from splatloc_train.synth.generate import generate

    data = out / f"scene_{preset}_{seed}_viewpoint"
    if (data / "meta.json").exists():
        log(f"viewpoint test split {data} exists, reused")
        return data
    log(f"generating the viewpoint test split of the {preset!r} scene ...")
    generate(data, preset, seed=seed, overlap="viewpoint", test_only=True)
    return data


def step_other_place(out: Path, preset: str, seed: int) -> Path:
    """The test split of another scene of the same preset (another seed): a place
    the maps never saw, whose every frame must be rejected."""
    from splatloc_train.synth.generate import generate

    data = out / f"scene_{preset}_{seed}_test"
    if (data / "meta.json").exists():
        log(f"other place {data} exists, reused")
        return data
    log(f"generating another {preset!r} scene (seed {seed}), test split only ...")
    generate(data, preset, seed=seed, test_only=True)
    return data


REJECT_SYNTHETIC = 40
"""Must-reject frames per kind (blank, noise, blur, over-, under-exposed) made from
the test split for the main map's evaluation: 200 beside the other place."""


def step_train(out: Path, data: Path, preset: str, variants) -> dict[str, Path]:
    from splatloc_train.data import open_dataset
    from splatloc_train.train import train
    from splatloc_train.workspace import Workspace

    ds = open_dataset(data)
    base = out / "ws"
    log("training the workspace (resumable; finished stages are skipped) ...")
    summary = train(ds, base, train_config(preset), progress=True, log=log)
    spaces = {"saliency_default": base}
    for v in variants:
        if v.ws_key in spaces:
            continue
        ws_path = out / f"ws_{v.ws_key}"
        if not ws_path.exists() and v.extractor == "aliked-n16":
            src, stages = _fork_source(out, base, preset, v, variants)
            Workspace.open(src).fork(ws_path, stages)
        log(f"workspace variant {v.ws_key} ...")
        slow = v.gaussians is not None or v.extractor != "aliked-n16"
        train(
            ds,
            ws_path,
            train_config(preset, v),
            progress=slow,
            log=log if slow else lambda m: None,
        )
        spaces[v.ws_key] = ws_path
    (out / "train_summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return spaces


def _fork_source(
    out: Path, base: Path, preset: str, v: Variant, variants
) -> tuple[Path, tuple[str, ...]]:
    """The workspace a variant shares its finished upstream stages with: one that
    already trained the same Gaussians (20+ minutes saved), else the base, with
    every stage whose config (upstream included) the variant shares."""
    from splatloc_train.train import stage_configs
    from splatloc_train.workspace import Workspace

    shared = ("observe", "field", "gaussians", "gaussian_features")
    want = stage_configs(train_config(preset, v))
    if v.gaussians is not None:
        for other in variants:
            p = out / f"ws_{other.ws_key}"
            if other.ws_key == v.ws_key or not (p / "workspace.json").exists():
                continue
            if all(Workspace.open(p).stage_done(k, want[k]) for k in shared):
                return p, shared
    done = Workspace.open(base)
    return base, tuple(k for k in want if done.stage_done(k, want[k]))


def step_export(
    out: Path, spaces: dict[str, Path], variants, image_size: tuple[int, int]
) -> dict[str, Path]:
    """Each variant's map (``image_size``: the keyframes' (width, height), which
    ``Variant.extractor_width`` caps for the query extractor)."""
    from splatloc_export.export import ExportConfig, export_map

    maps = {}
    (out / "maps").mkdir(exist_ok=True)
    for v in variants:
        path = out / "maps" / f"{v.map_key}.slmap"
        src = spaces[v.ws_key]
        if (
            not path.exists()
            or path.stat().st_mtime < (src / "workspace.json").stat().st_mtime
        ):
            log(f"exporting {path.name} ...")
            export_map(
                src,
                path,
                ExportConfig(
                    descriptors=v.descriptors,
                    precision=v.precision,
                    baked_from=v.baked_from,
                    close_ups=v.close_ups,
                    extractor_size=_capped(image_size, v.extractor_width),
                ),
            )
        maps[v.name] = path
    return maps


def _capped(size: tuple[int, int], width: int | None) -> tuple[int, int] | None:
    """``size`` scaled down to ``width`` (aspect kept), or None when it fits."""
    w, h = size
    return None if width is None or w <= width else (width, round(h * width / w))


def run_eval(
    map_path: Path, data: Path, dest: Path, descriptors: str, options=(), extra=()
) -> dict:
    """Evaluate in a fresh process: its peak RSS is the torch-free runtime's.
    ``options``: ``NAME=VALUE`` LocalizerOptions fields (``splatloc-eval --option``);
    ``extra``: more splatloc-eval arguments."""
    cmd = [
        sys.executable,
        "-m",
        "splatloc_eval.evaluate",
        str(map_path),
        str(data),
        "--out",
        str(dest),
        "--descriptors",
        descriptors,
        *(f"--option={o}" for o in options),
        *extra,
    ]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return json.loads((dest / "summary.json").read_text())


def run_bench(
    map_path: Path, data: Path, dest: Path, options=(), sweep: bool = True
) -> dict:
    """``splatloc-bench`` on 30 frames beside the SIFT baseline, in its own process
    (it asserts that torch stays out of it). ``sweep=False`` times only the map's
    own ``max_keypoints``: with the arena off, localizers sharing a process fault in
    the pages each other's release handed back (XFeat apartment map: 126 ms median
    among three settings against 87 ms alone)."""
    cmd = [sys.executable, "-m", "splatloc_eval.bench_localize", str(map_path)]
    cmd += [str(data), "--frames", "30", "--sift", "--out", str(dest)]
    cmd += [f"--option={o}" for o in options]
    if not sweep:
        with MapFile.open(map_path) as m:
            cmd += ["--keypoints", str(m.budgets.max_keypoints)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return json.loads((dest / "summary.json").read_text())


def run_sift_eval(
    data: Path, dest: Path, train_data: Path | None = None
) -> dict | None:
    cmd = [
        sys.executable,
        "-m",
        "splatloc_eval.baselines.evaluate_sift",
        str(data),
        "--out",
        str(dest),
    ]
    if train_data is not None:
        cmd += ["--train-data", str(train_data)]
    try:
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    except (subprocess.CalledProcessError, FileNotFoundError) as e:
        log(f"classical SIFT baseline unavailable: {e}")
        return None
    return json.loads((dest / "summary.json").read_text())


def load_records(dest: Path) -> list[dict]:
    return [json.loads(ln) for ln in (dest / "frames.jsonl").read_text().splitlines()]


def make_figures(out: Path, data: Path, main_map: Path, rec: list[dict]) -> list[str]:
    """Error plot, matched keypoints and AR overlays for three test frames."""
    from splatloc_rt.geometry import invert_pose
    from splatloc_rt.localizer import Localizer
    from splatloc_train.data import open_dataset

    rep = out / "report"
    plot_errors(rec, rep / "errors.png", "SplatLoc-rt on the test trajectory")
    seq = open_dataset(data).test
    # two easy frames and the hardest: the middle failure, or the largest error when
    # every frame is localized (the report always promises three)
    err = np.array([r["t_err_m"] for r in rec], float)
    hard = np.flatnonzero(~(err < 0.05))
    worst = int(hard[len(hard) // 2]) if len(hard) else int(np.argmax(err))
    picks = list(dict.fromkeys([0, len(seq) // 2, worst]))
    names = []
    with Localizer.from_file(main_map) as loc:
        for i in picks:
            f = seq[int(i)]
            res = loc.localize(f.rgb, f.camera)
            draw_matches(f.rgb, res.inliers, rep / f"matches_{i}.png")
            # the virtual cube sits 1.2 m in front of the true camera, in the world
            anchor = f.T_wc[:3, 3] + 1.2 * f.T_wc[:3, 2]
            ar_overlay(
                f.rgb,
                f.camera,
                res.cam_from_world if res.success else None,
                invert_pose(f.T_wc),
                anchor,
                rep / f"ar_{i}.png",
            )
            names.append(str(i))
    return names


def gaussian_summary(out: Path, spaces: dict[str, Path], variants) -> list[dict]:
    """Per trained Gaussian preset: rendering quality on test views, training time,
    key-Gaussian scales, and the fit of the alpha-blended features (all from the
    workspace's stage records and PLY); the first preset's render comparison is
    copied into the report."""
    from splatloc_train.gaussians.ply import read_gaussians_ply
    from splatloc_train.workspace import Workspace

    rows, seen = [], set()
    for v in variants:
        if v.gaussians is None or v.gaussians in seen:
            continue
        seen.add(v.gaussians)
        ws = Workspace.open(spaces[v.ws_key])
        g = ws.stage_record("gaussians")
        f = ws.stage_record("gaussian_features")
        m = read_gaussians_ply(ws.path("gaussians.ply"))
        key_scale = m.log_scales.detach()[m.is_key].exp().max(dim=1).values
        rows.append(
            {
                "preset": v.gaussians,
                "gaussians": g["gaussians"],
                "key": int(m.is_key.sum()),
                "minutes": g["train_seconds"] / 60,
                "psnr": g.get("test_psnr"),
                "psnr_observed": g.get("test_psnr_observed"),
                "observed": 100 * g.get("test_observed_fraction", float("nan")),
                "ssim": g.get("test_ssim"),
                "key_scale_mm": 1000 * float(key_scale.median()),
                "explained": 100 * f["explained_variance"],
                "render_cos": f["render_cosine"],
            }
        )
        if len(rows) == 1:
            import cv2

            save_small(
                out / "report" / "gaussians_render.png",
                cv2.imread(str(ws.path("renders.png"))),
                max_width=960,
            )
    return rows


def write_index(
    out: Path,
    rows: list[dict],
    benches: dict[str, dict],
    figs: list[str],
    meta: dict,
    gauss: list[dict],
    viewpoint: dict[str, list[dict]],
    rejection: str,
):
    cols = [
        ("method", "name", ""),
        ("map MB", "map_mb", ".2f"),
        ("landmarks", "landmarks", ""),
        ("median cm", "median_t_cm", ".2f"),
        ("median deg", "median_r_deg", ".3f"),
        ("1cm/1°", "r1", ".1f"),
        ("2cm/2°", "r2", ".1f"),
        ("5cm/5°", "r5", ".1f"),
        ("localized %", "loc", ".1f"),
        ("extract ms", "extract", ".0f"),
        ("other stages ms", "other", ".1f"),
        ("total ms", "total", ".0f"),
        ("peak RSS MB", "rss", ".0f"),
    ]
    bench = next(iter(benches.values()))  # the main map's
    st = bench["settings"][max(bench["settings"], key=int)]["latency_ms"]
    lat_rows = [
        {"stage": k, "median": v["median"], "p90": v["p90"], "p99": v["p99"]}
        for k, v in st.items()
    ]
    su = bench["startup"]
    text = render(
        "report.md",
        preset=meta["preset"],
        seed=meta["seed"],
        train_frames=meta["train_frames"],
        test_frames=meta["test_frames"],
        date=time.strftime("%Y-%m-%d"),
        results_table=table(rows, cols),
        stages_table=table(
            rows,
            [("method", "name", "")]
            + [(k, f"ms_{k}", ".1f") for k in STAGES]
            + [("total", "total", ".0f")],
        ),
        method_notes="\n".join(f"- **{r['name']}**: {r['description']}" for r in rows),
        latency_table=table(
            lat_rows,
            [
                ("stage", "stage", ""),
                ("median ms", "median", ".1f"),
                ("p90 ms", "p90", ".1f"),
                ("p99 ms", "p99", ".1f"),
            ],
        ),
        map_open_ms=f"{su['map_open_ms']:.1f}",
        localizer_create_ms=f"{su['localizer_create_ms']:.0f}",
        first_frame_ms=f"{su['first_frame_ms']:.0f}",
        peak_rss_mb=f"{bench['peak_rss_mb']:.0f}",
        budget_table=_budget_table(benches),
        viewpoint_section=_viewpoint_section(viewpoint),
        rejection_section=rejection,
        gaussian_section=_gaussian_section(gauss),
        match_figures="\n".join(f"![matches {i}](matches_{i}.png)" for i in figs),
        ar_figures="\n".join(f"![ar {i}](ar_{i}.png)" for i in figs),
    )
    (out / "report" / "index.md").write_text(text)


def _budget_table(benches: dict[str, dict]) -> str:
    """Each benchmarked map against issue 15's budgets: latency beside SIFT's in
    the same run, memory of fresh processes."""
    rows = []
    for name, b in benches.items():
        top = b["settings"][max(b["settings"], key=int)]["latency_ms"]["total"]
        sift = b["sift"]["latency_ms"]["total"] if "sift" in b else None
        mem = {m["memory_arena"]: m for m in b["memory_arena"]}
        rows.append(
            {
                "map": name,
                "options": " ".join(b.get("options", [])) or "–",
                "ours": f"{top['median']:.0f} / {top['p90']:.0f} / {top['p99']:.0f}",
                "sift": f"{sift['median']:.0f} / {sift['p99']:.0f}" if sift else None,
                "ratio": f"{top['median'] / sift['median']:.2f}x" if sift else None,
                **{
                    k: f"{m['steady_mb']:.0f} / {m['peak_mb']:.0f}"
                    for k, m in (("on", mem.get(True)), ("off", mem.get(False)))
                    if m
                },
            }
        )
    return table(
        rows,
        [
            ("map", "map", ""),
            ("options", "options", ""),
            ("ms p50 / p90 / p99", "ours", ""),
            ("SIFT p50 / p99 (same run)", "sift", ""),
            ("ours / SIFT", "ratio", ""),
            ("MB steady / peak, arena on", "on", ""),
            ("arena off", "off", ""),
        ],
    )


def _viewpoint_section(results: dict[str, list[dict]]) -> str:
    """Recall per viewpoint bin, the methods side by side, and the plot."""
    if not results:
        return ""
    names = list(results)

    def pct(r: dict, n_key: str, key: str) -> str:
        if r["axis"] == "infeasible" or not r[n_key]:
            return "–"
        return f"{100 * r[key]:.1f}"

    rows = []
    for k, first in enumerate(results[names[0]]):
        row = {
            "axis": first["axis"],
            "bin": first["bin"],
            "frames": first["frames"],
            "frames_all": first["frames_all"],
        }
        for n in names:
            r = results[n][k]
            row[f"{n}_recall"] = pct(r, "frames", "recall")
            row[f"{n}_wrong"] = r["wrong"]
            row[f"{n}_all"] = pct(r, "frames_all", "recall_all")
        rows.append(row)
    cols = [
        ("axis", "axis", ""),
        ("bin", "bin", ""),
        ("frames", "frames", ""),
        ("with infeasible", "frames_all", ""),
    ]
    for n in names:
        cols += [
            (f"{n} 5cm/5° %", f"{n}_recall", ""),
            (f"{n} wrong", f"{n}_wrong", ""),
            (f"{n} % of all", f"{n}_all", ""),
        ]
    return render("viewpoint.md", bins_table=table(rows, cols))


def _gaussian_section(gauss: list[dict]) -> str:
    if not gauss:
        return render("gaussians_skipped.md")
    cols = [
        ("Gaussian preset", "preset", ""),
        ("Gaussians", "gaussians", ","),
        ("key", "key", ","),
        ("train min", "minutes", ".1f"),
        ("test PSNR dB", "psnr", ".2f"),
        ("PSNR covered dB", "psnr_observed", ".2f"),
        ("covered %", "observed", ".0f"),
        ("test SSIM", "ssim", ".3f"),
        ("median key scale mm", "key_scale_mm", ".1f"),
        ("PCA variance kept %", "explained", ".1f"),
        ("alpha render cosine", "render_cos", ".3f"),
    ]
    return render("gaussians.md", gaussians_table=table(gauss, cols))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="splatloc-demo",
        description="Generate a room, map it, export it, localize its held-out test "
        "trajectory with our map and the baselines, and write a report.",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("demo_out"),
        help="folder for the scene, workspaces, maps and report (reused)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="the tiny scene and seven variants (about 11 minutes from scratch)",
    )
    p.add_argument(
        "--gaussians",
        action="store_true",
        help="also train Gaussian maps for the alpha-blended features, learned-score "
        "and Lreg rows (about 45 more minutes on the room)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the generated scene")
    add_common_arguments(p)
    a = p.parse_args(argv)
    setup_logging(a)
    if a.out.exists() and not a.out.is_dir():
        return fail("splatloc-demo", f"--out {a.out} is a file; name a folder")
    t0 = time.perf_counter()
    preset = "tiny" if a.quick else "room"
    variants = (VARIANTS_QUICK if a.quick else VARIANTS_FULL) + (
        VARIANTS_GAUSSIANS if a.gaussians else ()
    )
    out = a.out
    (out / "report").mkdir(parents=True, exist_ok=True)
    data = step_scene(out, preset, a.seed)
    spaces = step_train(out, data, preset, variants)
    from splatloc_train.data import open_dataset

    cam = open_dataset(data).train.camera
    maps = step_export(out, spaces, variants, (cam.width, cam.height))
    other = step_other_place(out, preset, a.seed + 1)
    reject_args = ("--must-reject", str(other), "--reject-synthetic")
    reject_args += (str(REJECT_SYNTHETIC),)
    rows = []
    for v in variants:
        log(f"evaluating {v.name} ...")
        dest = out / "eval" / _folder(v.name)
        extra = reject_args if v is variants[0] else ()
        s = run_eval(maps[v.name], data, dest, v.runtime_descriptors, v.options, extra)
        rows.append(_row(v.name, v.description, s, _landmarks(maps[v.name])))
    for name, (source, description) in VIDEO_ROWS.items():
        v = next((v for v in variants if v.name == source), None)
        if v is None:
            continue
        log(f"evaluating {name} ...")
        dest = out / "eval" / _folder(name)
        s = run_eval(
            maps[v.name], data, dest, v.runtime_descriptors, v.options, ("--video",)
        )
        rows.append(_row(name, description, s, _landmarks(maps[v.name])))
    log("evaluating the classical SIFT baseline ...")
    sift = run_sift_eval(data, out / "eval" / "sift")
    if sift is not None:
        rows.append(
            _row(
                "classical SIFT",
                "OpenCV SIFT + PnP on depth-lifted keyframe keypoints",
                sift,
                None,
            )
        )
    vp_data = step_viewpoint_scene(out, preset, a.seed)
    viewpoint, vp_summary = {}, {}
    for v in variants:
        if v.name not in VIEWPOINT_ROWS:
            continue
        log(f"evaluating {v.name} on the viewpoint split ...")
        dest = out / "eval_viewpoint" / _folder(v.name)
        s = run_eval(maps[v.name], vp_data, dest, v.runtime_descriptors)
        viewpoint[v.name] = s["view_bins"]
        vp_summary[v.name] = s
    for name, options in VIEWPOINT_ABLATIONS.items():
        log(f"evaluating {name} on the viewpoint split ...")
        dest = out / "eval_viewpoint" / _folder(name)
        v = variants[0]
        s = run_eval(maps[v.name], vp_data, dest, v.runtime_descriptors, options)
        viewpoint[name] = s["view_bins"]
        vp_summary[name] = s
    log("evaluating the classical SIFT baseline on the viewpoint split ...")
    sift_vp = run_sift_eval(vp_data, out / "eval_viewpoint" / "sift", data)
    if sift_vp is not None:
        viewpoint["SIFT"] = sift_vp["view_bins"]
        vp_summary["SIFT"] = sift_vp
    plot_view_bins(viewpoint, out / "report" / "viewpoint_bins.png")
    main_map = maps[variants[0].name]
    benches = {}
    for v in variants:
        if v is variants[0] or v.name in BENCH_ROWS:
            log(f"latency / memory benchmark of {v.name} beside SIFT ...")
            name = "bench" if v is variants[0] else f"bench_{_folder(v.name)}"
            benches[v.name] = run_bench(
                maps[v.name], data, out / name, v.options, sweep=v is variants[0]
            )
    (out / "report" / "latency_accuracy.png").write_bytes(
        (out / "bench" / "latency_accuracy.png").read_bytes()
    )
    main_eval = out / "eval" / _folder(variants[0].name)
    figs = make_figures(out, data, main_map, load_records(main_eval))
    from splatloc_train.data import open_dataset

    ds = open_dataset(data)
    meta = {
        "preset": preset,
        "seed": a.seed,
        "train_frames": len(ds.train),
        "test_frames": len(ds.test),
    }
    gauss = gaussian_summary(out, spaces, variants)
    rejection = report_section(
        {f"{variants[0].name}, test split + must-reject queries": main_eval},
        out / "report" / "rejection_curve.png",
    )
    write_index(out, rows, benches, figs, meta, gauss, viewpoint, rejection)
    (out / "report" / "results.json").write_text(json.dumps(rows, indent=2))
    r = rows[0]
    log(
        f"done in {time.perf_counter() - t0:.0f} s: ours {r['map_mb']:.2f} MB, median "
        f"{r['median_t_cm']:.2f} cm / {r['median_r_deg']:.3f} deg, 5cm/5deg "
        f"{r['r5']:.1f}%, {r['total']:.0f} ms per frame"
    )
    print(f"report: {out / 'report' / 'index.md'}")
    return 0


def _folder(name: str) -> str:
    """A row name as the folder its evaluation writes ("ours, t16" -> "ours_t16")."""
    return name.replace(" ", "_").replace(",", "")


def _landmarks(path: Path) -> int:
    with MapFile.open(path) as m:
        return m.landmarks.count


def _row(name: str, description: str, s: dict, landmarks: int | None) -> dict:
    other = sum(s.get(f"median_ms_{k}", 0.0) for k in STAGES[1:])
    return {
        **{f"ms_{k}": s.get(f"median_ms_{k}") for k in STAGES},
        "name": name,
        "description": description,
        "map_mb": s.get("map_bytes", 0) / 1e6,
        "landmarks": landmarks,
        "median_t_cm": s["median_t_cm"],
        "median_r_deg": s["median_r_deg"],
        "r1": 100 * s["recall_1cm_1deg"],
        "r2": 100 * s["recall_2cm_2deg"],
        "r5": 100 * s["recall_5cm_5deg"],
        "loc": 100 * s["localized"],
        "extract": s.get("median_ms_extract"),
        "other": other,
        "total": s.get("median_ms_total"),
        "rss": s.get("peak_rss_mb"),
    }


if __name__ == "__main__":
    sys.exit(main())
