"""Feature extractor benchmark: the ONNX ALIKED and XFeat extractors against OpenCV
SIFT and ORB.

Latency: the exported graphs (aliked-n16, aliked-t16, xfeat) through
``splatloc_rt.extract``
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

``--matrix`` measures the ALIKED query extractor's options instead, all of them in one
round-robin run beside the shipped configuration (n16, 640x480, pyramid levels
(1.0, 0.5), fp32, onnxruntime's full graph optimisation, 2 intra-op threads): the model,
the input size (the 640x480 frame resized with INTER_AREA, as the localizer does), one
pyramid level or two, onnxruntime's graph optimisation level and thread settings, and
the precision (int8: onnxruntime's static QDQ quantization calibrated on the scene's
training frames; fp16). Each with latency percentiles, the resident memory of a fresh
process that runs the graph (steady and peak, with and without onnxruntime's CPU
memory arena) and correct matches (counted in 640x480 pixels):

    python benchmarks/bench_extract.py --matrix   # writes .../extract_matrix.*
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from splatloc_eval.report import table
from splatloc_rt.extract import Extractor
from splatloc_rt.geometry import invert_pose, transform_points

SIZES = ((640, 480), (320, 240))
ALIKED = ("aliked-n16", "aliked-t16")
NETWORKS = (*ALIKED, "xfeat")
"""The networks of the default run (the option matrix is ALIKED's)."""
THREADS = 2
PIXEL_THRESHOLD = 3.0
FULL_SIZE = (640, 480)
"""Frame size of the matrix's scene; smaller extractor inputs are resized from it."""
MATRIX_SIZES = ((640, 480), (480, 360), (320, 240))
PYRAMID, ONE_LEVEL = (1.0, 0.5), (1.0,)
PRECISIONS = ("fp32", "int8", "int8-s8", "int8-all", "fp16")
"""fp32: the exported graph; int8: onnxruntime's static QDQ quantization of the Conv
nodes after its pre-processing (batch norms folded into the convs), per-channel int8
weights, uint8 activations, MinMax calibration; int8-s8: the same with int8
activations (``quantize_static``'s default); int8-all: uint8 activations for every op
type the QDQ quantizer knows (MaxPool, Resize, TopK, ... too); fp16: every float
tensor in half precision, the graph's inputs and outputs kept."""
CALIBRATION_FRAMES = 10
"""Training frames (the scene's keyframes) that calibrate the int8 graphs."""
MEMORY_FRAMES = 5
"""Frames a memory probe runs before reading its resident memory."""


@dataclass(frozen=True)
class Config:
    """One query extractor setting of the matrix."""

    model: str = "aliked-n16"
    size: tuple[int, int] = FULL_SIZE
    scales: tuple[float, ...] = PYRAMID
    precision: str = "fp32"
    optimization: str = "all"
    threads: int = THREADS
    inter_op: int = 1
    arena: bool = True
    """onnxruntime's CPU memory arena in the latency run (memory is measured both
    ways for every setting)."""

    @property
    def graph(self) -> tuple:
        """What the ONNX graph depends on (the rest is session options)."""
        return self.model, self.size, self.scales, self.precision

    @property
    def name(self) -> str:
        w, h = self.size
        parts = [self.model.removeprefix("aliked-"), f"{w}x{h}"]
        parts.append("pyramid" if len(self.scales) > 1 else "1 level")
        if self.precision != "fp32":
            parts.append(self.precision)
        if self.optimization != "all":
            parts.append(f"opt {self.optimization}")
        if (self.threads, self.inter_op) != (THREADS, 1):
            parts.append(f"{self.threads}+{self.inter_op} threads")
        if not self.arena:
            parts.append("no arena")
        return " ".join(parts)


BASELINE = Config()
"""The shipped query extractor (``ExportConfig``'s defaults, the runtime's session)."""


def matrix_configs() -> list[Config]:
    """The baseline first, then one or two factors changed at a time."""
    cfgs = [BASELINE]
    cfgs += [
        Config(model, size, scales)
        for model in ALIKED
        for size in MATRIX_SIZES
        for scales in (PYRAMID, ONE_LEVEL)
    ]
    cfgs += [
        Config(optimization=opt, threads=t)
        for opt in ("basic", "extended", "all")
        for t in (1, 2)
    ]
    cfgs += [Config(threads=1, inter_op=2), Config(threads=2, inter_op=2)]
    cfgs += [Config(precision=p) for p in PRECISIONS[1:]]
    cfgs += [Config("aliked-t16", precision="int8")]
    cfgs += [Config(size=(480, 360), scales=ONE_LEVEL, precision="int8")]
    cfgs += [Config(arena=False), Config(size=(480, 360), arena=False)]
    return list(dict.fromkeys(cfgs))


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
    p.add_argument(
        "--matrix",
        action="store_true",
        help="the ALIKED option matrix (model, input size, pyramid, graph "
        "optimisation, threads, int8/fp16) instead of the SIFT/ORB comparison; "
        "writes extract_matrix.*",
    )
    p.add_argument("--memory-probe", help=argparse.SUPPRESS)
    return p.parse_args(argv)


def make_methods(size: tuple[int, int], max_keypoints: int, startup: dict) -> dict:
    """name -> (extract(rgb) -> (keypoints [N, 2], descriptors), cv2 norm)."""
    from splatloc_export.onnx_extractor import export_extractor

    w, h = size
    methods = {}
    for name in NETWORKS:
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


def summarise(times: dict, reference: str = "SIFT") -> dict:
    ref = float(np.median(times[reference]))
    out = {}
    for n, t in times.items():
        t = np.asarray(t)
        out[n] = {
            "median_ms": round(float(np.median(t)), 1),
            "p90_ms": round(float(np.percentile(t, 90)), 1),
            "p99_ms": round(float(np.percentile(t, 99)), 1),
            "min_ms": round(float(t.min()), 1),
            f"median_vs_{reference.lower()}": round(float(np.median(t)) / ref, 2),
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
        "absolute times). ONNX = one graph per network and size (detection, NMS, "
        f"top-K, descriptors inside), max {res['max_keypoints']} keypoints; SIFT/ORB "
        f"with nfeatures={res['max_keypoints']}, grayscale conversion included.",
        "",
        f"## Latency ({res['iters']} round-robin rounds after {res['warmup']} warm-up)",
        "",
        _table(
            res["latency"],
            "method",
            [
                ("median ms", "median_ms"),
                ("p90 ms", "p90_ms"),
                ("p99 ms", "p99_ms"),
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


def build_graphs(configs: list[Config], calibration: list, tmp: Path) -> dict:
    """graph key -> (ONNX bytes, export/quantization seconds), or an error message
    when a precision cannot be built or loaded."""
    from splatloc_export.onnx_extractor import export_extractor

    graphs: dict = {}
    for cfg in configs:
        if cfg.graph in graphs:
            continue
        fp32 = replace(cfg, precision="fp32").graph
        if fp32 not in graphs:
            print(f"[matrix] export {cfg.model} {cfg.size} {cfg.scales}")
            t = time.perf_counter()
            w, h = cfg.size
            data = export_extractor(cfg.model, width=w, height=h, scales=cfg.scales)
            graphs[fp32] = (data, time.perf_counter() - t)
        if cfg.precision == "fp32":
            continue
        print(f"[matrix] {cfg.precision} {cfg.model} {cfg.size} {cfg.scales}")
        t = time.perf_counter()
        try:
            data = lower_precision(graphs[fp32][0], cfg, calibration, tmp)
            Extractor.from_bytes(data, threads=THREADS)
        except Exception as e:  # report what onnxruntime refused, keep measuring
            graphs[cfg.graph] = f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"
            continue
        graphs[cfg.graph] = (data, time.perf_counter() - t)
    return graphs


def lower_precision(data: bytes, cfg: Config, calibration: list, tmp: Path) -> bytes:
    """The fp32 graph in ``cfg.precision`` (see :data:`PRECISIONS`)."""
    import onnx

    if cfg.precision == "fp16":
        from onnxruntime.transformers.float16 import convert_float_to_float16

        half = convert_float_to_float16(onnx.load_from_string(data), keep_io_types=True)
        return half.SerializeToString()
    from onnxruntime.quantization import (
        CalibrationDataReader,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    images = [
        cv2.resize(f.rgb, cfg.size, interpolation=cv2.INTER_AREA) for f in calibration
    ]

    class Frames(CalibrationDataReader):
        def __init__(self):
            self.frames = iter(images)

        def get_next(self):
            rgb = next(self.frames, None)
            return None if rgb is None else {"image": rgb}

    src, pre, dst = tmp / "fp32.onnx", tmp / "pre.onnx", tmp / "int8.onnx"
    src.write_bytes(data)
    quant_pre_process(src, pre, skip_symbolic_shape=True)
    quantize_static(
        pre,
        dst,
        Frames(),
        quant_format=QuantFormat.QDQ,
        per_channel=True,
        activation_type=QuantType.QInt8
        if cfg.precision == "int8-s8"
        else QuantType.QUInt8,
        op_types_to_quantize=None if cfg.precision == "int8-all" else ["Conv"],
    )
    return dst.read_bytes()


def int8_convs(data: bytes, tmp: Path) -> str:
    """ "fused/all": the Conv nodes onnxruntime runs as QLinearConv (int8 arithmetic)
    after its graph optimisation, of all the graph's convolutions."""
    import onnx
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    opts.optimized_model_filepath = str(tmp / "optimized.onnx")
    ort.InferenceSession(data, sess_options=opts, providers=["CPUExecutionProvider"])
    ops = [n.op_type for n in onnx.load(opts.optimized_model_filepath).graph.node]
    convs = ops.count("QLinearConv")
    return f"{convs}/{convs + ops.count('Conv') + ops.count('FusedConv')}"


def matrix_methods(configs: list[Config], graphs: dict) -> dict:
    """config name -> (extract(640x480 rgb) -> (keypoints in 640x480 pixels,
    descriptors), cv2 norm), for the configs whose graph was built."""
    methods = {}
    for cfg in configs:
        if not isinstance(graphs[cfg.graph], tuple):
            continue
        ex = Extractor.from_bytes(
            graphs[cfg.graph][0],
            threads=cfg.threads,
            optimization=cfg.optimization,
            inter_op_threads=cfg.inter_op,
            memory_arena=cfg.arena,
        )
        to_full = np.float32(FULL_SIZE) / np.float32(cfg.size)

        def run(rgb, ex=ex, size=cfg.size, scale=to_full):
            if rgb.shape[1::-1] != size:
                rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
            f = ex(rgb)
            return (f.keypoints + 0.5) * scale - 0.5, f.descriptors

        methods[cfg.name] = (run, cv2.NORM_L2)
    return methods


def agreement(run_a, run_b, images: list) -> dict:
    """How far ``run_b``'s features are from ``run_a``'s: the share of b's keypoints
    within 1 px of one of a's, and the median cosine of their descriptors."""
    near, cos = [], []
    for rgb in images:
        ka, da = run_a(rgb)
        kb, db = run_b(rgb)
        d = np.linalg.norm(kb[:, None] - ka[None], axis=2)
        j = d.argmin(1)
        ok = d[np.arange(len(kb)), j] < 1.0
        near.append(ok.mean())
        cos.extend(np.sum(da[j[ok]] * db[ok], axis=1))
    return {
        "keypoints_within_1px": round(float(np.mean(near)), 3),
        "descriptor_cosine_median": round(float(np.median(cos)), 4),
    }


def memory(graph: bytes, cfg: Config, frames: Path, tmp: Path) -> dict:
    """Resident memory of fresh processes that run ``graph`` on the saved frames,
    with and without onnxruntime's CPU memory arena (MB)."""
    path = tmp / "probe.onnx"
    path.write_bytes(graph)
    out = {}
    for arena in (True, False):
        probe = {**asdict(cfg), "graph": str(path), "frames": str(frames)}
        probe["arena"] = arena  # both ways, whatever the latency run used
        r = subprocess.run(
            [sys.executable, __file__, "--memory-probe", json.dumps(probe)],
            capture_output=True,
            text=True,
        )
        if r.returncode:
            raise RuntimeError(f"memory probe of {cfg.name} failed: {r.stderr[-2000:]}")
        for k, v in json.loads(r.stdout.splitlines()[-1]).items():
            out[f"{k}_{'arena' if arena else 'no_arena'}"] = v
    return out


def memory_probe(spec: str) -> int:
    """Child process of :func:`memory`: open the graph, run the frames, print the
    resident memory (MB) after the imports, steady after the last frame, and peak."""
    probe = json.loads(spec)
    status = Path("/proc/self/status")
    if not status.exists():
        raise SystemExit("the memory probe reads /proc/self/status: Linux only")

    def rss() -> dict:
        kb = {}
        for line in status.read_text().splitlines():
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                kb[key] = int(value.split()[0])
        return kb

    import onnxruntime  # noqa: F401  (counted in the baseline)

    base = rss()["VmRSS"]
    ex = Extractor.from_bytes(
        Path(probe["graph"]).read_bytes(),
        threads=probe["threads"],
        memory_arena=probe["arena"],
        optimization=probe["optimization"],
        inter_op_threads=probe["inter_op"],
    )
    size = tuple(probe["size"])
    for rgb in np.load(probe["frames"]):
        ex(cv2.resize(rgb, size, interpolation=cv2.INTER_AREA))
    end = rss()
    print(
        json.dumps(
            {
                "imports_mb": round(base / 1024, 1),
                "steady_mb": round(end["VmRSS"] / 1024, 1),
                "peak_mb": round(end["VmHWM"] / 1024, 1),
            }
        )
    )
    return 0


def run_matrix(args: argparse.Namespace, res: dict) -> dict:
    """Every :func:`matrix_configs` setting: latency (one round-robin), memory (a
    fresh process each), correct matches and, for int8/fp16, agreement with fp32."""
    from splatloc_train.data import open_dataset
    from splatloc_train.synth.generate import generate

    configs = matrix_configs()
    with tempfile.TemporaryDirectory(prefix="bench-extract-") as tmp:
        tmp = Path(tmp)
        print("[matrix] scene")
        generate(tmp / "scene", "tiny", args.seed, size=FULL_SIZE, progress=False)
        ds = open_dataset(tmp / "scene")
        step = max(1, len(ds.train) // CALIBRATION_FRAMES)
        calibration = [ds.train[i] for i in range(0, len(ds.train), step)]
        calibration = calibration[:CALIBRATION_FRAMES]
        pairs = scene_pairs(tmp / "scene")
        res["pairs"] = pair_geometry(pairs)
        images = [q.rgb for _, q in pairs]
        np.save(tmp / "frames.npy", np.stack(images[:MEMORY_FRAMES]))
        graphs = build_graphs(configs, calibration, tmp)
        res["failed"] = {
            c.name: graphs[c.graph] for c in configs if isinstance(graphs[c.graph], str)
        }
        configs = [c for c in configs if c.name not in res["failed"]]
        methods = matrix_methods(configs, graphs)
        print(f"[matrix] latency, {len(methods)} settings")
        times = round_robin(methods, images, args.iters, args.warmup)
        latency = summarise(times, BASELINE.name)
        print("[matrix] correct matches")
        first = {}  # session options do not change a graph's features: count once
        for cfg in configs:
            first.setdefault(cfg.graph, cfg.name)
        counted = quality({n: methods[n] for n in first.values()}, pairs)
        quality_rows = {c.name: counted[first[c.graph]] for c in configs}
        rows = {}
        for cfg in configs:
            data, build_s = graphs[cfg.graph]
            print(f"[matrix] memory: {cfg.name}")
            row = {
                **asdict(cfg),
                "onnx_bytes": len(data),
                "build_s": round(build_s, 1),
                **latency[cfg.name],
                **quality_rows[cfg.name],
                **memory(data, cfg, tmp / "frames.npy", tmp),
            }
            if cfg.precision != "fp32":
                fp32 = methods[replace(cfg, precision="fp32").name][0]
                row |= agreement(fp32, methods[cfg.name][0], images)
            if cfg.precision.startswith("int8"):
                row["int8_convs"] = int8_convs(data, tmp)
            rows[cfg.name] = row
    res["calibration_frames"] = len(calibration)
    res["matrix"] = rows
    return res


def matrix_markdown(res: dict) -> str:
    rows = [{"setting": n, **r} for n, r in res["matrix"].items()]
    for r in rows:
        r["threads"] = f"{r['threads']}+{r['inter_op']}"
        r["arena"] = "on" if r["arena"] else "off"
    g = res["pairs"]
    lines = [
        "# ALIKED query extractor: option matrix",
        "",
        "Written by `python benchmarks/bench_extract.py --matrix`; "
        f"{res['machine']['cpu']}, {res['machine']['cores']} cores, onnxruntime "
        f"{res['versions']['onnxruntime']}, OpenCV {res['versions']['opencv']}. "
        f"Load average before/after: {res['machine']['load_before']} / "
        f"{res['machine']['load_after']} (a shared, loaded machine: compare ratios "
        "within this run, not absolute times). Baseline = the shipped query "
        f"extractor, `{BASELINE.name}` (fp32, onnxruntime's full graph optimisation, "
        f"{THREADS} intra-op threads + 1 inter-op). Every setting takes the 640x480 "
        "frame and resizes it (INTER_AREA) to its input size as the localizer does "
        "(included in the time); keypoints are counted at 1024 per full level (+512 "
        "for the half-resolution level).",
        "",
        f"Latency: {res['iters']} round-robin rounds after {res['warmup']} warm-up, "
        "all settings in one process, the order rotating each round. Memory: a fresh "
        f"process per setting and arena policy runs {MEMORY_FRAMES} frames; steady = "
        "resident after the last frame, peak = the process's high-water mark (both "
        "include Python, numpy, OpenCV and onnxruntime: "
        f"{rows[0]['imports_mb_arena']} MB before the session here). Correct "
        f"matches: {g['pairs']} query/keyframe pairs of the generated scene (preset "
        f"tiny, seed {res['seed']}, 640x480; median baseline "
        f"{g['baseline_m_median']} m, rotation {g['rotation_deg_median']} deg), "
        "mutual nearest neighbours (counted once per graph: session options do "
        "not change its features), correct within "
        f"{PIXEL_THRESHOLD:g} px of the ground truth in 640x480 pixels, means per "
        f"pair. int8 graphs are calibrated on {res['calibration_frames']} training "
        "frames of the same scene; 'kpts within 1 px' and 'desc cos' compare them "
        "with their fp32 graph on the query frames; 'int8 convs' counts the "
        "convolutions onnxruntime runs in int8 (QLinearConv) after optimising the "
        "graph.",
        "",
        table(
            rows,
            [
                ("setting", "setting", ""),
                ("opt", "optimization", ""),
                ("threads intra+inter", "threads", ""),
                ("arena", "arena", ""),
                ("median ms", "median_ms", ""),
                ("p90 ms", "p90_ms", ""),
                ("p99 ms", "p99_ms", ""),
                ("median / baseline", f"median_vs_{BASELINE.name.lower()}", ""),
                ("steady MB", "steady_mb_arena", ""),
                ("peak MB", "peak_mb_arena", ""),
                ("steady MB, no arena", "steady_mb_no_arena", ""),
                ("peak MB, no arena", "peak_mb_no_arena", ""),
                ("keypoints", "keypoints", ""),
                ("correct@3px", "correct_3px", ""),
                ("precision@3px", "precision_3px", ""),
                ("kpts within 1 px", "keypoints_within_1px", ""),
                ("desc cos", "descriptor_cosine_median", ""),
                ("int8 convs", "int8_convs", ""),
                ("ONNX bytes", "onnx_bytes", ""),
            ],
        ),
    ]
    if res["failed"]:
        lines += ["", "Settings that could not be built or loaded:", ""]
        lines += [f"- `{n}`: {e}" for n, e in res["failed"].items()]
    return "\n".join(lines) + "\n"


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
    if args.memory_probe:
        return memory_probe(args.memory_probe)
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
    if args.matrix:
        res = run_matrix(args, res)
        res["machine"]["load_after"] = round(os.getloadavg()[0], 2)
        args.out.mkdir(parents=True, exist_ok=True)
        write_bytes(
            args.out / "extract_matrix.json", json.dumps(res, indent=2).encode()
        )
        write_bytes(args.out / "extract_matrix.md", matrix_markdown(res).encode())
        print(matrix_markdown(res))
        return 0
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
