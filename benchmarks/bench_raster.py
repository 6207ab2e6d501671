"""Forward+backward time of the differentiable rasterizer: numba vs torch reference.

Each (backend, image size, Gaussian count) case runs in its own subprocess, so peak
RSS is per case and start-up (imports, numba cache load) is measured apart from
steady state. The scene is a synthetic room (6 x 4 x 3 m) with flat Gaussians on
every wall, floor and ceiling, seen from near one end wall; the loss is L1 of RGB +
expected depth + sigmoid(landmark score) against a random target, back-propagated
to means, quats, log-scales, opacity logits, colours and score logits (the
trainer's parameters). JIT compile time is measured once with an empty cache.

    python benchmarks/bench_raster.py            # writes benchmarks/results/raster.*
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
SIZES = {"320x240": (320, 240), "640x480": (640, 480)}
COUNTS = (20_000, 100_000, 200_000)
ROOM = (6.0, 4.0, 3.0)


def make_room(n: int, seed: int = 0):
    """Trainer-style parameters of n Gaussians spread over the room's six faces."""
    import torch

    g = torch.Generator().manual_seed(seed)
    lx, ly, lz = ROOM
    faces = [  # (axis of the normal, its coordinate, area)
        (0, 0.0, ly * lz),
        (0, lx, ly * lz),
        (1, 0.0, lx * lz),
        (1, ly, lx * lz),
        (2, 0.0, lx * ly),
        (2, lz, lx * ly),
    ]
    area = torch.tensor([f[2] for f in faces])
    face = torch.multinomial(area / area.sum(), n, replacement=True, generator=g)
    means = torch.rand(n, 3, generator=g) * torch.tensor(ROOM)
    normal_axis = torch.tensor([f[0] for f in faces])[face]
    means[torch.arange(n), normal_axis] = torch.tensor([f[1] for f in faces])[face]
    spacing = (float(area.sum()) / n) ** 0.5
    log_scales = torch.full((n, 3), torch.log(torch.tensor(0.6 * spacing)))
    log_scales[torch.arange(n), normal_axis] = torch.log(torch.tensor(0.06 * spacing))
    log_scales += 0.2 * torch.randn(n, 3, generator=g)
    quats = torch.tensor([1.0, 0.0, 0.0, 0.0]) + 0.1 * torch.randn(n, 4, generator=g)
    opacity = 0.3 + 0.65 * torch.rand(n, generator=g)
    return {
        "means": means,
        "quats": quats,
        "log_scales": log_scales,
        "opacity_logits": torch.logit(opacity),
        "rgb": torch.rand(n, 3, generator=g),
        "score_logits": torch.randn(n, 1, generator=g),
    }


def room_view(width: int):
    """World-to-camera pose near the x = 0 wall looking down the room, and fx."""
    import numpy as np

    from splatloc_rt.geometry import invert_pose, look_at

    lx, ly, lz = ROOM
    t_wc = look_at(
        np.array([0.4, 0.45 * ly, 0.5 * lz]),
        np.array([lx, 0.55 * ly, 0.5 * lz]),
        np.array([0.0, 0.0, 1.0]),
    )
    return invert_pose(t_wc), 0.8 * width


def bbox_pairs(info, width: int, height: int) -> int:
    """(pixel, Gaussian) pairs inside the visible Gaussians' bboxes: the work."""
    import torch

    m, r = info.means2d.detach(), info.radii.float()
    lo = (m - r).ceil().clamp(min=0)
    hi = torch.minimum((m + r).floor(), torch.tensor([width - 1.0, height - 1.0]))
    n = (hi - lo + 1).clamp(min=0)
    return int((n[:, 0] * n[:, 1]).sum())


def run_case(backend: str, size: str, n: int, iters: int, warmup: int) -> dict:
    """One case in this process; returns timings, stage profile and memory."""
    t_start = time.perf_counter()
    import psutil
    import torch

    from splatloc_rt.camera import Camera
    from splatloc_train.gaussians import raster_numba, rasterize

    width, height = SIZES[size]
    viewmat_np, f = room_view(width)
    cam = Camera(f, f, (width - 1) / 2, (height - 1) / 2, width, height)
    viewmat = torch.from_numpy(viewmat_np).float()
    params = {k: v.requires_grad_(True) for k, v in make_room(n).items()}
    g = torch.Generator().manual_seed(1)
    target = torch.rand(height, width, 5, generator=g)
    target[..., 3] *= ROOM[0]

    stage: dict[str, float] = {}
    for name in ("_bin_tiles", "_forward", "_backward", "_reduce"):
        fn = getattr(raster_numba, name)

        def timed(*args, _fn=fn, _name=name):
            t0 = time.perf_counter()
            out = _fn(*args)
            stage[_name] = stage.get(_name, 0.0) + time.perf_counter() - t0
            return out

        setattr(raster_numba, name, timed)

    def iteration() -> dict[str, float]:
        stage.clear()
        for p in params.values():
            p.grad = None
        t0 = time.perf_counter()
        c0 = time.process_time()
        rgb, depth, alpha, info = rasterize(
            params["means"],
            params["quats"],
            params["log_scales"].exp(),
            torch.sigmoid(params["opacity_logits"]),
            torch.cat([params["rgb"], torch.sigmoid(params["score_logits"])], 1),
            viewmat,
            cam,
            backend=backend,
        )
        pred = torch.cat([rgb[..., :3], depth, rgb[..., 3:]], dim=-1)
        loss = (pred - target).abs().mean()
        t1 = time.perf_counter()
        loss.backward()
        t2 = time.perf_counter()
        cpu = time.process_time() - c0
        out = {"forward": t1 - t0, "backward": t2 - t1, "total": t2 - t0, "cpu": cpu}
        out |= {f"numba{k}": v for k, v in stage.items()}
        out["visible"] = int(info.ids.numel())
        out["pairs"] = bbox_pairs(info, width, height)
        out["alpha_mean"] = float(alpha.detach().mean())
        return out

    rss_base = psutil.Process().memory_info().rss
    t_first = time.perf_counter()
    iteration()
    first_s = time.perf_counter() - t_first
    for _ in range(max(0, warmup - 1)):
        iteration()
    runs = [iteration() for _ in range(iters)]
    totals = sorted(r["total"] for r in runs)

    def pct(q: float) -> float:
        return totals[min(len(totals) - 1, round(q * (len(totals) - 1)))]

    keys = [k for k in runs[0] if k not in ("visible", "alpha_mean", "pairs")]
    median_stage = {
        k: sorted(r[k] for r in runs)[len(runs) // 2] for k in keys if k != "total"
    }
    return {
        "backend": backend,
        "size": size,
        "n": n,
        "visible": runs[0]["visible"],
        "pairs_per_pixel": round(runs[0]["pairs"] / (width * height), 1),
        "cpu_median_s": sorted(r["cpu"] for r in runs)[len(runs) // 2],
        "alpha_mean": round(runs[0]["alpha_mean"], 3),
        "iters": iters,
        "median_s": pct(0.5),
        "p90_s": pct(0.9),
        "first_iter_s": first_s,
        "startup_s": t_first - t_start,
        "stages_median_s": median_stage,
        "rss_base_mb": rss_base / 2**20,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "threads": int(torch.get_num_threads()),
    }


def run_subprocess(args: list[str], env: dict | None = None) -> dict:
    out = subprocess.run(
        [sys.executable, __file__, *args],
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    if out.returncode != 0:
        raise RuntimeError(f"case {args} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure_jit() -> dict:
    """First-render time of a tiny scene with an empty numba cache, then warm."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cold = run_subprocess(["--jit-probe"], env)
        warm = run_subprocess(["--jit-probe"], env)
    return {
        "cold_first_render_s": cold["first_s"],
        "cached_first_render_s": warm["first_s"],
    }


def jit_probe() -> dict:
    import torch

    from splatloc_rt.camera import Camera
    from splatloc_train.gaussians import rasterize

    params = [t.requires_grad_(True) for t in make_room(500).values()]
    cam = Camera(64.0, 64.0, 39.5, 29.5, 80, 60)
    viewmat = torch.from_numpy(room_view(80)[0]).float()
    t0 = time.perf_counter()
    rgb, _, _, _ = rasterize(
        params[0], params[1], params[2].exp(), torch.sigmoid(params[3]),
        params[4], viewmat, cam, backend="numba",
    )  # fmt: skip
    rgb.sum().backward()
    return {"first_s": time.perf_counter() - t0}


def write_report(results: dict) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    rows = {(r["backend"], r["size"], r["n"]): r for r in results["cases"]}
    lines = [
        "# Rasterizer forward+backward (benchmarks/bench_raster.py)",
        "",
        f"Machine: {results['machine']}; {results['threads']} threads, "
        "OMP_WAIT_POLICY=PASSIVE. One subprocess per case; "
        f"{results['warmup']} warm-up iterations, then the median and p90 of "
        f"{results['iters_numba']} (numba) / {results['iters_torch']} (torch) "
        "iterations. Loss: L1 on RGB + expected depth + score, gradients to all six "
        "parameter groups. CPU s is process CPU time (both threads) per "
        "iteration, the figure least disturbed by other load on the machine; "
        "pairs/px counts (pixel, Gaussian) pairs inside the visible bboxes. "
        f"Load average (1 min) before / after the run: {results['load'][0]:.1f} / "
        f"{results['load'][1]:.1f} on {os.cpu_count()} cores (shared machine). "
        "Peak RSS is the whole process (torch + numba imports "
        "included; the base column is RSS after building the scene).",
        "",
        "| image | N | visible | pairs/px | numba median s | numba p90 s | "
        "numba CPU s | torch median s | torch p90 s | torch CPU s | "
        "torch / numba (wall / CPU) | "
        "numba peak RSS MB (base) | torch peak RSS MB (base) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for size in SIZES:
        for n in results["counts"]:
            nb = rows.get(("numba", size, n))
            tr = rows.get(("torch", size, n))
            if nb is None:
                continue
            t_med = f"{tr['median_s']:.3f}" if tr else "skipped"
            t_p90 = f"{tr['p90_s']:.3f}" if tr else "-"
            t_cpu = f"{tr['cpu_median_s']:.3f}" if tr else "-"
            ratio = (
                f"{tr['median_s'] / nb['median_s']:.1f}x / "
                f"{tr['cpu_median_s'] / nb['cpu_median_s']:.1f}x"
                if tr
                else "-"
            )
            t_rss = f"{tr['peak_rss_mb']:.0f} ({tr['rss_base_mb']:.0f})" if tr else "-"
            lines.append(
                f"| {size} | {n // 1000}k | {nb['visible']} | "
                f"{nb['pairs_per_pixel']} | {nb['median_s']:.3f} | "
                f"{nb['p90_s']:.3f} | {nb['cpu_median_s']:.3f} | "
                f"{t_med} | {t_p90} | {t_cpu} | {ratio} | "
                f"{nb['peak_rss_mb']:.0f} ({nb['rss_base_mb']:.0f}) | {t_rss} |"
            )
    lines += [
        "",
        "## Where the numba iteration goes (medians, seconds)",
        "",
        "forward = cull + projection + binning + forward kernel; backward = numba "
        "backward kernel + per-Gaussian reduction + torch autograd of the "
        "projection and parameter activations.",
        "",
        "| image | N | forward | of which bin | of which fwd kernel | backward | "
        "of which bwd kernel | of which reduce | torch rest (total - kernels) | "
        "numba kernels share |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for size in SIZES:
        for n in results["counts"]:
            nb = rows.get(("numba", size, n))
            if nb is None:
                continue
            s = nb["stages_median_s"]
            kernels = sum(s.get(f"numba_{k}", 0.0) for k in (
                "bin_tiles", "forward", "backward", "reduce"))  # fmt: skip
            lines.append(
                f"| {size} | {n // 1000}k | {s['forward']:.3f} | "
                f"{s.get('numba_bin_tiles', 0):.3f} | "
                f"{s.get('numba_forward', 0):.3f} | "
                f"{s['backward']:.3f} | {s.get('numba_backward', 0):.3f} | "
                f"{s.get('numba_reduce', 0):.4f} | "
                f"{nb['median_s'] - kernels:.3f} | {kernels / nb['median_s']:.0%} |"
            )
    jit = results["jit"]
    lines += [
        "",
        "## Start-up",
        "",
        f"- First render + backward of a tiny scene with an empty numba cache "
        f"(compiles the kernels): {jit['cold_first_render_s']:.1f} s; with the "
        f"cache filled: {jit['cached_first_render_s']:.2f} s.",
        "- Per case, process start-up to the first iteration (imports, scene) and "
        "the first iteration are in raster.json (`startup_s`, `first_iter_s`).",
    ]
    if results["skipped"]:
        lines.append(f"- Torch reference skipped for: {', '.join(results['skipped'])}.")
    for path, text in (
        (RESULTS / "raster.md", "\n".join(lines) + "\n"),
        (RESULTS / "raster.json", json.dumps(results, indent=1) + "\n"),
    ):
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iters-numba", type=int, default=10)
    ap.add_argument("--iters-torch", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--counts", type=int, nargs="+", default=list(COUNTS))
    ap.add_argument("--sizes", nargs="+", default=list(SIZES), choices=list(SIZES))
    ap.add_argument(
        "--torch-max-pairs",
        type=float,
        default=640 * 480 * 200_000,
        help="skip the torch reference when width*height*N exceeds this",
    )
    ap.add_argument("--case", nargs=3, metavar=("BACKEND", "SIZE", "N"))
    ap.add_argument("--jit-probe", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.jit_probe:
        print(json.dumps(jit_probe()))
        return
    if args.case:
        backend, size, n = args.case
        iters = args.iters_numba if backend == "numba" else args.iters_torch
        print(json.dumps(run_case(backend, size, int(n), iters, args.warmup)))
        return

    import torch

    common = ["--warmup", str(args.warmup), "--iters-numba", str(args.iters_numba),
              "--iters-torch", str(args.iters_torch)]  # fmt: skip
    load_before = os.getloadavg()[0]
    cases, skipped = [], []
    for size in args.sizes:
        w, h = SIZES[size]
        for n in args.counts:
            for backend in ("numba", "torch"):
                if backend == "torch" and w * h * n > args.torch_max_pairs:
                    skipped.append(f"{size} {n // 1000}k")
                    continue
                r = run_subprocess([*common, "--case", backend, size, str(n)])
                print(f"{backend:5s} {size} {n:>6d}: median {r['median_s']:.3f} s "
                      f"p90 {r['p90_s']:.3f} s, peak RSS {r['peak_rss_mb']:.0f} MB",
                      flush=True)  # fmt: skip
                cases.append(r)
    results = {
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, torch "
        f"{torch.__version__}",
        "threads": torch.get_num_threads(),
        "warmup": args.warmup,
        "iters_numba": args.iters_numba,
        "iters_torch": args.iters_torch,
        "counts": args.counts,
        "cases": cases,
        "skipped": skipped,
        "jit": measure_jit(),
    }
    results["load"] = [load_before, os.getloadavg()[0]]
    write_report(results)
    print((RESULTS / "raster.md").read_text())


if __name__ == "__main__":
    main()
