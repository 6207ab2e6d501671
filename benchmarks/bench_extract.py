"""Feature extractor benchmark: the ONNX ALIKED extractors against OpenCV SIFT and ORB.

Latency: the exported graphs (aliked-n16, aliked-t16) through ``splatloc_rt.extract``
and cv2 SIFT / ORB, all on 2 threads, after a warm-up, in round-robin order (one call of
each method per round, the order rotating), so that load on the shared machine hits all
methods alike; start-up (export, session creation, first call) is reported apart.

Quality: query/keyframe pairs of a generated scene (``splatloc_train.synth``, preset
``tiny``): each test frame is paired with the training frame nearest in position.
Matches are mutual nearest neighbours (L2; Hamming for ORB); a match is correct when
the first keypoint, lifted with its ground-truth depth and moved by the ground-truth
relative pose, lands within 3 px of the second. Matches whose first keypoint has no
depth are not counted.

    python benchmarks/bench_extract.py            # writes benchmarks/results/extract.*
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from splatloc_eval.report import table
from splatloc_rt.extract import Extractor
from splatloc_rt.geometry import invert_pose, transform_points

SIZES = ((640, 480), (320, 240))
ALIKED = ("aliked-n16", "aliked-t16")
THREADS = 2
PIXEL_THRESHOLD = 3.0


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    p.add_argument("--iters", type=int, default=20, help="timed rounds per size")
    p.add_argument("--warmup", type=int, default=3, help="untimed rounds per size")
    p.add_argument("--max-keypoints", type=int, default=1024)
    p.add_argument("--seed", type=int, default=0, help="scene generator seed")
    return p.parse_args(argv)


def make_methods(size: tuple[int, int], max_keypoints: int, startup: dict) -> dict:
    """name -> (extract(rgb) -> (keypoints [N, 2], descriptors), cv2 norm)."""
    from splatloc_export.onnx_extractor import export_extractor

    w, h = size
    methods = {}
    for name in ALIKED:
        t0 = time.perf_counter()
        data = export_extractor(name, width=w, height=h, max_keypoints=max_keypoints)
        t1 = time.perf_counter()
        ex = Extractor.from_bytes(data, threads=THREADS)
        t2 = time.perf_counter()
        ex(np.zeros((h, w, 3), np.uint8))
        t3 = time.perf_counter()
        startup[name] = {
            "onnx_bytes": len(data),
            "export_s": round(t1 - t0, 2),
            "session_s": round(t2 - t1, 3),
            "first_call_ms": round((t3 - t2) * 1e3, 1),
        }

        def run(rgb, ex=ex):
            f = ex(rgb)
            return f.keypoints, f.descriptors

        methods[f"ONNX {name}"] = (run, cv2.NORM_L2)
    for name, det, norm in (
        ("SIFT", cv2.SIFT_create(nfeatures=max_keypoints), cv2.NORM_L2),
        ("ORB", cv2.ORB_create(nfeatures=max_keypoints), cv2.NORM_HAMMING),
    ):

        def run(rgb, det=det):
            kps, desc = det.detectAndCompute(
                cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), None
            )
            xy = np.array([k.pt for k in kps], np.float32).reshape(-1, 2)
            return xy, desc

        methods[name] = (run, norm)
    return methods


def round_robin(methods: dict, images: list, iters: int, warmup: int) -> dict:
    """Per-method latency in ms: warm-up rounds, then timed rounds with the order
    of methods rotating by one each round."""
    names = list(methods)
    times = {n: [] for n in names}
    for r in range(warmup + iters):
        rgb = images[r % len(images)]
        for n in names[r % len(names) :] + names[: r % len(names)]:
            t = time.perf_counter()
            methods[n][0](rgb)
            if r >= warmup:
                times[n].append((time.perf_counter() - t) * 1e3)
    return times


def scene_pairs(root: Path) -> list:
    """(keyframe, query) frames: every test frame with the nearest training frame."""
    from splatloc_train.data import open_dataset

    ds = open_dataset(root)
    train = [ds.train[i] for i in range(len(ds.train))]
    centres = np.array([f.T_wc[:3, 3] for f in train])
    pairs = []
    for i in range(len(ds.test)):
        q = ds.test[i]
        j = int(np.linalg.norm(centres - q.T_wc[:3, 3], axis=1).argmin())
        pairs.append((train[j], q))
    return pairs


def correct_matches(ka, da, kb, db, fa, fb, norm) -> tuple[int, int, int]:
    """(MNN matches, matches with depth, correct within PIXEL_THRESHOLD)."""
    if da is None or db is None or len(ka) == 0 or len(kb) == 0:
        return 0, 0, 0
    matches = cv2.BFMatcher(norm, crossCheck=True).match(da, db)
    if not matches:
        return 0, 0, 0
    ia = np.array([m.queryIdx for m in matches])
    ib = np.array([m.trainIdx for m in matches])
    cam = fa.camera
    px = np.clip(np.rint(ka[ia]).astype(int), 0, [cam.width - 1, cam.height - 1])
    z = fa.depth[px[:, 1], px[:, 0]]
    ok = z > 0
    pts = cam.backproject(ka[ia][ok], z[ok])
    pts_b = transform_points(invert_pose(fb.T_wc) @ fa.T_wc, pts)
    uv, zb = fb.camera.project(pts_b)
    err = np.linalg.norm(uv - kb[ib][ok], axis=1)
    correct = int(np.sum((zb > 0) & (err < PIXEL_THRESHOLD)))
    return len(matches), int(ok.sum()), correct


def quality(methods: dict, pairs: list) -> dict:
    out = {}
    for name, (run, norm) in methods.items():
        rows = []
        for fa, fb in pairs:
            ka, da = run(fa.rgb)
            kb, db = run(fb.rgb)
            rows.append(
                (len(ka), len(kb), *correct_matches(ka, da, kb, db, fa, fb, norm))
            )
        r = np.array(rows, float)
        out[name] = {
            "keypoints": round(float(r[:, :2].mean()), 1),
            "mnn_matches": round(float(r[:, 2].mean()), 1),
            "correct_3px": round(float(r[:, 4].mean()), 1),
            "correct_3px_min": int(r[:, 4].min()),
            "precision_3px": round(float(r[:, 4].sum() / max(r[:, 3].sum(), 1)), 3),
        }
    return out


def pair_geometry(pairs: list) -> dict:
    dist = [np.linalg.norm(a.T_wc[:3, 3] - b.T_wc[:3, 3]) for a, b in pairs]
    rel = [a.T_wc[:3, :3].T @ b.T_wc[:3, :3] for a, b in pairs]
    ang = [np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))) for r in rel]
    return {
        "pairs": len(pairs),
        "baseline_m_median": round(float(np.median(dist)), 3),
        "rotation_deg_median": round(float(np.median(ang)), 1),
        "rotation_deg_max": round(float(np.max(ang)), 1),
    }


def summarise(times: dict) -> dict:
    sift = float(np.median(times["SIFT"]))
    out = {}
    for n, t in times.items():
        t = np.asarray(t)
        out[n] = {
            "median_ms": round(float(np.median(t)), 1),
            "p90_ms": round(float(np.percentile(t, 90)), 1),
            "min_ms": round(float(t.min()), 1),
            "median_vs_sift": round(float(np.median(t)) / sift, 2),
        }
    return out


def markdown(res: dict) -> str:
    lines = [
        "# Feature extractor benchmark",
        "",
        f"Written by `benchmarks/bench_extract.py`; {res['machine']['cpu']}, "
        f"{THREADS} threads for every method, onnxruntime "
        f"{res['versions']['onnxruntime']}, OpenCV {res['versions']['opencv']}. "
        f"Load average before/after: {res['machine']['load_before']} / "
        f"{res['machine']['load_after']} (a shared machine: compare ratios, not "
        "absolute times). ALIKED = one ONNX graph per size (detection, NMS, top-K, "
        f"descriptors inside), max {res['max_keypoints']} keypoints; SIFT/ORB with "
        f"nfeatures={res['max_keypoints']}, grayscale conversion included.",
        "",
        f"## Latency ({res['iters']} round-robin rounds after {res['warmup']} warm-up)",
        "",
        _table(
            res["latency"],
            "method",
            [
                ("median ms", "median_ms"),
                ("p90 ms", "p90_ms"),
                ("min ms", "min_ms"),
                ("median / SIFT", "median_vs_sift"),
            ],
        ),
        "",
        "## Start-up (ONNX extractors)",
        "",
        _table(
            res["startup"],
            "model",
            [
                ("ONNX bytes", "onnx_bytes"),
                ("export s", "export_s"),
                ("session s", "session_s"),
                ("first call ms", "first_call_ms"),
            ],
        ),
    ]
    g = res["pairs"]
    lines += [
        "",
        f"## Matching quality (generated scene, preset tiny, seed {res['seed']})",
        "",
        f"{g['pairs']} query/keyframe pairs (each test frame with the nearest training "
        f"frame): median baseline {g['baseline_m_median']} m, median rotation "
        f"{g['rotation_deg_median']} deg (max {g['rotation_deg_max']}). Mutual "
        "nearest-neighbour matches; correct = reprojection with ground-truth depth "
        f"and pose within {PIXEL_THRESHOLD:g} px; precision over matches with depth. "
        "Means per pair.",
        "",
        _table(
            res["quality"],
            "method",
            [
                ("keypoints", "keypoints"),
                ("MNN matches", "mnn_matches"),
                ("correct@3px", "correct_3px"),
                ("min correct", "correct_3px_min"),
                ("precision@3px", "precision_3px"),
            ],
        ),
    ]
    return "\n".join(lines) + "\n"


def _table(by_size: dict, name: str, columns: list[tuple[str, str]]) -> str:
    """Markdown table of ``{size: {name: row}}`` results, a row per (size, name)."""
    rows = [
        {"size": size, name: n, **r}
        for size, group in by_size.items()
        for n, r in group.items()
    ]
    cols = [("size", "size", ""), (name, name, "")] + [(h, k, "") for h, k in columns]
    return table(rows, cols)


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.machine()


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import onnxruntime

    from splatloc_train.synth.generate import generate
    from splatloc_train.workspace import write_bytes

    cv2.setNumThreads(THREADS)
    res = {
        "machine": {
            "cpu": cpu_name(),
            "cores": os.cpu_count(),
            "load_before": round(os.getloadavg()[0], 2),
        },
        "versions": {
            "onnxruntime": onnxruntime.__version__,
            "opencv": cv2.__version__,
            "numpy": np.__version__,
        },
        "threads": THREADS,
        "iters": args.iters,
        "warmup": args.warmup,
        "max_keypoints": args.max_keypoints,
        "seed": args.seed,
        "latency": {},
        "startup": {},
        "quality": {},
    }
    with tempfile.TemporaryDirectory(prefix="bench-extract-") as tmp:
        for w, h in SIZES:
            key = f"{w}x{h}"
            print(f"[{key}] scene, export")
            root = Path(tmp) / key
            generate(root, "tiny", args.seed, size=(w, h), progress=False)
            pairs = scene_pairs(root)
            res["pairs"] = pair_geometry(pairs)
            res["startup"][key] = {}
            methods = make_methods((w, h), args.max_keypoints, res["startup"][key])
            print(f"[{key}] latency")
            images = [q.rgb for _, q in pairs]
            times = round_robin(methods, images, args.iters, args.warmup)
            res["latency"][key] = summarise(times)
            print(f"[{key}] quality")
            res["quality"][key] = quality(methods, pairs)
    res["machine"]["load_after"] = round(os.getloadavg()[0], 2)
    args.out.mkdir(parents=True, exist_ok=True)
    write_bytes(args.out / "extract.json", json.dumps(res, indent=2).encode())
    write_bytes(args.out / "extract.md", markdown(res).encode())
    print(markdown(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
