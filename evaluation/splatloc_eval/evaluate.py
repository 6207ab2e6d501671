"""``splatloc-eval MAP DATA``: localize every test frame and score it.

Writes, under ``--out``: ``poses.txt`` (hloc format, ``name qw qx qy qz tx ty tz``,
world-to-camera, localized frames only; ``name`` is the image path relative to the
dataset root, as hloc's evaluation expects), ``frames.jsonl`` (one record per frame,
failed ones included: errors, inliers, timings, reason) and ``summary.json``. No frame
is dropped: a failure counts as an infinite error in medians and recalls.
"""

from __future__ import annotations

import argparse
import dataclasses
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
from splatloc_rt.localizer import STAGES, Localizer, LocalizerOptions
from splatloc_rt.mapfile import MapFile, MapFormatError
from splatloc_rt.memory import peak_resident_bytes
from splatloc_train.data import Sequence, open_dataset
from splatloc_train.workspace import write_json

from .metrics import format_summary, summarize, view_bins
from .report import table

VIEW_COLUMNS = [
    ("bin", "bin", ""),
    ("frames", "frames", ""),
    ("closer", "closer", ""),
    ("farther", "farther", ""),
    ("correct", "correct", ""),
    ("wrong", "wrong", ""),
    ("5cm/5° %", "recall_pct", ".1f"),
    ("with infeasible: frames", "frames_all", ""),
    ("5cm/5° %", "recall_all_pct", ".1f"),
]
"""Columns of the viewpoint-bin table (``frames``: feasible frames of the bin)."""


WORLD_DOWN = np.array([0.0, 0.0, -1.0])
"""Gravity in the world of every generated scene and of Replica (z up)."""


class SimulatedImu:
    """The gravity a device's IMU reports at a ground-truth pose: the world's
    :data:`WORLD_DOWN` in the camera's axes, tilted by ``noise_deg`` about a random
    horizontal axis (seeded: the same tilts on every run). Phones' gravity is good
    to about a degree; the map's own down (``splatloc_rt.accept.level_down``) is
    estimated from its keyframes and is not this vector."""

    def __init__(self, noise_deg: float, seed: int = 0):
        if not (np.isfinite(noise_deg) and 0 <= noise_deg < 90):
            raise ValueError(f"IMU noise must be in [0, 90) degrees, got {noise_deg}")
        self.noise_deg = float(noise_deg)
        self._rng = np.random.default_rng(seed)

    def __call__(self, T_wc: np.ndarray) -> np.ndarray:
        g = np.asarray(T_wc, np.float64)[:3, :3].T @ WORLD_DOWN
        axis = np.cross(g, self._rng.normal(size=3))
        axis /= np.linalg.norm(axis)
        a = np.radians(self.noise_deg)  # Rodrigues; axis is perpendicular to g
        return g * np.cos(a) + np.cross(axis, g) * np.sin(a)


def evaluate_sequence(
    localizer,
    sequence: Sequence,
    *,
    video: bool = False,
    frame_ms: float = 33.3,
    progress: bool = True,
    imu: SimulatedImu | None = None,
) -> tuple[list[dict], dict]:
    """Localize each frame of ``sequence`` with anything that has
    ``localize(image, camera) -> LocalizeResult`` (our Localizer, a baseline), and
    with ``imu`` its gravity as ``gravity=`` (None for frames without ground
    truth); returns (per-frame records, summary)."""
    from splatloc_rt.cli_support import progress as progress_bar

    records = []
    for i in progress_bar(range(len(sequence)), desc="localize", disable=not progress):
        f = sequence[i]
        kw = {"gravity": imu(f.T_wc) if f.valid else None} if imu else {}
        if video:
            res = localizer.localize_for_video(f.rgb, f.camera, i * frame_ms, **kw)
        else:
            res = localizer.localize(f.rgb, f.camera, **kw)
        rec = {
            "name": f.name,
            "num_keypoints": res.num_keypoints,
            "num_candidates": res.num_candidates,
            "retrieved": list(res.retrieved),
            "used_prior": res.used_prior,
            "tracked": bool(getattr(res, "tracked", False)),
            "quick": bool(getattr(res, "quick", False)),
            "degraded": res.degraded,
            "query_warp": list(res.query_warp),
            "timings_ms": res.timings_ms,
            "t_err_m": float("inf"),
            "r_err_deg": float("inf"),
            "gt_valid": f.valid,
        }
        rec.update(judged_fields(res, f.T_wc if f.valid else None))
        if res.success and f.valid:
            rec["t_err_m"], rec["r_err_deg"] = rec["h_t_err_m"], rec["h_r_err_deg"]
        if res.success:
            rec["pose"] = res.to_hloc_line(sequence.image_name(i))
        records.append(rec)
    scored = [r for r in records if r["gt_valid"]]
    summary = summarize(
        np.array([r["t_err_m"] for r in scored]),
        np.array([r["r_err_deg"] for r in scored]),
    )
    for stage in (*STAGES, "total"):
        ms = [r["timings_ms"][stage] for r in records if stage in r["timings_ms"]]
        if ms:
            summary[f"median_ms_{stage}"] = float(np.median(ms))
    summary["quick_frames"] = sum(r["quick"] for r in records)
    return records, summary


def judged_fields(res, T_wc: np.ndarray | None) -> dict:
    """The acceptance fields of one result: its verdict and the floor's inputs,
    confidence, ambiguous, evidence, the error of the pose hypothesis (accepted or
    not; inf without one or without ground truth) and, for a frame that was
    retried, the same of every retry, so that :mod:`splatloc_eval.rejection` can
    move the threshold and refit afterwards."""
    out = {
        "success": bool(res.success),
        "reason": res.reason,
        "num_matches": res.num_matches,
        "num_inliers": res.num_inliers,
        "reprojection_error_px": res.reprojection_error_px,
        "confidence": float(getattr(res, "confidence", 0.0)),
        "ambiguous": bool(getattr(res, "ambiguous", False)),
        "evidence": dict(getattr(res, "evidence", {}) or {}),
        "h_t_err_m": float("inf"),
        "h_r_err_deg": float("inf"),
    }
    hyp = getattr(res, "hypothesis_from_world", None)
    if hyp is None and res.success:
        hyp = res.cam_from_world
    out["has_hypothesis"] = hyp is not None
    if hyp is not None and T_wc is not None:
        dt, dr = pose_error(hyp, invert_pose(T_wc))
        out["h_t_err_m"], out["h_r_err_deg"] = float(dt), float(dr)
    retries = getattr(res, "retries", ())
    if retries:  # every try the confidence model judged, for its calibration
        out["retries"] = [
            {"query_warp": list(r.query_warp), **judged_fields(r, T_wc)}
            for r in retries
        ]
    return out


def score_viewpoints(
    records: list[dict], summary: dict, root: Path | str, split: str
) -> list[dict] | None:
    """Recall per viewpoint bin when the data's meta.json records each test frame's
    viewpoint change (``splatloc-synth`` does): adds ``scale_log2``, ``angle_deg``
    and ``resolved`` to every record and the rows of
    :func:`~.metrics.view_bins` to ``summary["view_bins"]``. None otherwise."""
    path = Path(root) / "meta.json"
    if split != "test" or not path.is_file():
        return None
    meta = json.loads(path.read_text())
    keys = ("scale_log2", "angle_deg", "resolved")
    if not all(len(meta.get(f"test_{k}", ())) == len(records) for k in keys):
        return None
    vals = {
        k: np.array([np.nan if v is None else v for v in meta[f"test_{k}"]], float)
        for k in keys
    }
    for i, rec in enumerate(records):
        rec.update({k: float(v[i]) for k, v in vals.items()})
    rows = view_bins(
        np.array([r["t_err_m"] for r in records]),
        np.array([r["r_err_deg"] for r in records]),
        vals["scale_log2"],
        vals["angle_deg"],
        vals["resolved"],
    )
    summary["view_bins"] = rows
    return rows


def format_view_bins(rows: list[dict]) -> str:
    """The viewpoint-bin rows as one Markdown table."""
    shown = [
        {**r, "recall_pct": 100 * r["recall"], "recall_all_pct": 100 * r["recall_all"]}
        for r in rows
    ]
    return table(shown, VIEW_COLUMNS)


def write_results(out: Path, records: list[dict], summary: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    poses = "".join(r["pose"] + "\n" for r in records if "pose" in r)
    (out / "poses.txt").write_text(poses)
    (out / "frames.jsonl").write_text(
        "".join(
            json.dumps({k: v for k, v in r.items() if k != "pose"}) + "\n"
            for r in records
        )
    )
    write_json(out / "summary.json", summary)


def localizer_option(text: str) -> tuple[str, object]:
    """``NAME=VALUE`` of one :class:`LocalizerOptions` field, VALUE parsed as the
    field is annotated (``none`` for None)."""
    name, sep, value = text.partition("=")
    fields = {f.name: f for f in dataclasses.fields(LocalizerOptions)}
    if not sep or name not in fields:
        raise argparse.ArgumentTypeError(
            f"--option needs NAME=VALUE with NAME one of {sorted(fields)}, got {text!r}"
        )
    if value.lower() == "none":
        return name, None
    # the annotation names the type: "int | None", "float", "bool", "str" ...
    annotation = str(fields[name].type).split(" | ")[0]
    if annotation == "tuple[tuple[float, ...], ...]":  # "A:S,A:SX:SY"; empty: ()
        warps = [v.split(":") for v in value.split(",") if v.strip()]
        try:
            if any(len(w) not in (2, 3) for w in warps):
                raise ValueError
            return name, tuple(tuple(map(float, w)) for w in warps)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"--option {name} takes ANGLE:SCALE or ANGLE:SCALE_X:SCALE_Y warps "
                f"separated by commas (e.g. 90:1,0:0.5,0:1:1.41; empty for none), "
                f"got {value!r}"
            ) from None
    kind = {"int": int, "float": float, "bool": bool, "str": str}[annotation]
    if kind is bool:
        if value.lower() not in ("true", "false"):
            raise argparse.ArgumentTypeError(f"--option {name} takes true or false")
        return name, value.lower() == "true"
    try:
        return name, kind(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--option {name} takes a value of type {kind.__name__}, got {value!r}"
        ) from None


def _checked_option(text: str) -> str:
    localizer_option(text)  # argparse reports its ArgumentTypeError
    return text


def add_option_argument(p: argparse.ArgumentParser, help: str) -> None:
    """The repeatable ``--option NAME=VALUE`` flag of every command that builds a
    localizer: checked as it is parsed, kept as text (commands hand it on to
    child processes); :func:`localizer_options` turns the list into fields."""
    p.add_argument(
        "--option",
        type=_checked_option,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help=help,
    )


def localizer_options(texts) -> dict[str, object]:
    """``LocalizerOptions`` keyword arguments from ``--option`` texts."""
    return dict(map(localizer_option, texts))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="splatloc-eval",
        description="Localize every frame of a dataset split against a map and report "
        "median errors and recalls (failures count as infinite error).",
        formatter_class=HelpFormatter,
    )
    p.add_argument("map", help=".slmap file written by splatloc-export")
    p.add_argument("data", help="dataset folder (any format open_dataset reads)")
    p.add_argument(
        "--format", default="auto", help="dataset format, or auto to detect it"
    )
    p.add_argument("--split", default="test", help="sequence of the dataset to score")
    p.add_argument(
        "--out",
        type=Path,
        default=Path("eval_out"),
        help="folder for poses.txt, frames.jsonl and summary.json",
    )
    p.add_argument("--video", action="store_true", help="use localize_for_video")
    p.add_argument(
        "--threads", type=int, default=2, help="onnxruntime intra-op threads"
    )
    add_option_argument(
        p,
        "a LocalizerOptions field, e.g. --option pnp_backend=usac_magsac "
        "--option retrieval_top_k=3 --option query_warps=90:1,0:0.5,0:1:1.41 "
        "(ANGLE:SCALE or ANGLE:SCALE_X:SCALE_Y, empty for none; repeatable)",
    )
    p.add_argument(
        "--descriptors",
        choices=["auto", "baked", "decoder"],
        default="auto",
        help="landmark descriptors from the baked table or the ONNX decoder",
    )
    p.add_argument(
        "--must-reject",
        action="append",
        default=[],
        metavar="DATA",
        help="a dataset of another place (e.g. splatloc-synth --test-only with another "
        "seed) whose test split must be rejected; repeatable (splatloc_eval.rejection)",
    )
    p.add_argument(
        "--reject-synthetic",
        type=int,
        default=0,
        metavar="N",
        help="add N must-reject frames per kind (blank, noise, blur, over- and "
        "under-exposed) made from the evaluated split's frames",
    )
    p.add_argument(
        "--imu-gravity",
        type=float,
        default=None,
        metavar="NOISE_DEG",
        help="pass each frame the gravity an IMU would measure at its ground-truth "
        "pose, off by NOISE_DEG (z-up datasets: every generated scene, Replica); "
        "must-reject frames get their source frame's",
    )
    add_common_arguments(p)
    a = p.parse_args(argv)
    setup_logging(a)
    if a.reject_synthetic < 0:
        return fail("splatloc-eval", "--reject-synthetic must be >= 0")
    try:
        imu = None if a.imu_gravity is None else SimulatedImu(a.imu_gravity)
    except ValueError as e:
        return fail("splatloc-eval", f"--imu-gravity: {e}")
    bad = check_map_path(a.map)
    if bad:
        return fail("splatloc-eval", bad)
    if Path(a.out).exists() and not Path(a.out).is_dir():
        return fail("splatloc-eval", f"--out {a.out} is a file; name a folder")
    try:
        MapFile.open(a.map).close()
    except (MapFormatError, OSError) as e:
        return fail("splatloc-eval", f"map {a.map}: {e}")
    try:
        seq = open_dataset(a.data, a.format)[a.split]
        reject_seqs = [(d, open_dataset(d, a.format)["test"]) for d in a.must_reject]
        opts = LocalizerOptions(
            threads=a.threads, descriptors=a.descriptors, **localizer_options(a.option)
        )
        loc = Localizer.from_file(a.map, opts)
    except (ValueError, KeyError, FileNotFoundError) as e:
        return fail("splatloc-eval", str(e))
    t0 = time.perf_counter()
    with loc:
        records, summary = evaluate_sequence(
            loc, seq, video=a.video, progress=not a.quiet, imu=imu
        )
        summary["imu_gravity_deg"] = a.imu_gravity
        summary["wall_s"] = time.perf_counter() - t0
        rejects = []
        if reject_seqs or a.reject_synthetic:
            from .rejection import evaluate_must_reject, must_reject_items

            items = must_reject_items(seq, reject_seqs, a.reject_synthetic)
            rejects = evaluate_must_reject(loc, items, progress=not a.quiet, imu=imu)
    summary["peak_rss_mb"] = peak_resident_bytes() / 2**20
    summary["map_bytes"] = Path(a.map).stat().st_size
    bins = score_viewpoints(records, summary, a.data, a.split)
    from .rejection import format_rejection, rejection_summary, write_rejection

    summary["rejection"] = rejection_summary(records, rejects, loc.options)
    write_rejection(a.out, rejects, summary["rejection"])
    write_results(a.out, records, summary)
    print(f"splatloc-eval: {format_summary(summary)}")
    print(format_rejection(summary["rejection"]))
    if bins:
        print(
            "recall per viewpoint bin (feasible frames; 'wrong': accepted, off by "
            "more than 5 cm / 5 deg):"
        )
        print(format_view_bins(bins))
    print(
        f"  median latency {summary.get('median_ms_total', float('nan')):.0f} ms; "
        f"the quick first match decided {summary['quick_frames']} of "
        f"{len(records)} frames; results in {a.out}/"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
