"""``splatloc-train DATA WS``: map a scene into a workspace."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import time

from splatloc_rt.cli_support import (
    HelpFormatter,
    add_common_arguments,
    fail,
    setup_logging,
)

from .data import open_dataset
from .features.networks import NETWORKS
from .gaussians.train import PRESETS as GAUSSIAN_PRESETS
from .novel_views import NovelViewConfig
from .train import DEFAULT_PRESET, PRESETS, TrainConfig, train
from .workspace import Workspace, WorkspaceError

log = logging.getLogger("splatloc-train")


def _summary_lines(s: dict) -> list[str]:
    st = s["stages"]
    o, f, lm, kf = st["observe"], st["field"], st["landmarks"], st["keyframes"]
    rows = [
        ("keyframes", f"{o['keyframes']}"),
        ("points (key)", f"{o['points']:,} ({o['key_points']:,})"),
        (
            "surface",
            f"{o['surface_vertices']:,} vertices, {o['surface_area_m2']:.1f} m2",
        ),
        ("surface samples", f"{o['surface_samples']:,}"),
        ("landmarks", f"{lm['landmarks']:,} of {lm['candidates']:,} candidates"),
        (
            "field cosine",
            f"{f['holdout_cosine']:.4f} (held-out, p10 {f['holdout_cosine_p10']:.4f})",
        ),
        (
            "field identification",
            f"self {100 * f['self_identification']:.1f} % (constant descriptor "
            f"{100 * f['self_identification_floor']:.1f} %), held-out "
            + (
                "not measured"
                if f["heldout_identification"] is None
                else f"{100 * f['heldout_identification']:.1f} % (fused "
                f"{100 * f['heldout_identification_fused']:.1f} %, constant "
                f"{100 * f['heldout_identification_floor']:.1f} %)"
            ),
        ),
        ("retrieval", f"{kf['global_dim']}-d VLAD per keyframe"),
    ]
    g = st.get("gaussians", {})
    if g.get("gaussians"):
        rows.append(("gaussians", f"{g['gaussians']:,}"))
        if "test_psnr" in g:
            rows.append(
                (
                    "test renders",
                    f"PSNR {g['test_psnr']:.2f} dB, SSIM {g['test_ssim']:.3f}",
                )
            )
    af = st.get("gaussian_features", {})
    if "render_cosine" in af:
        rows.append(
            (
                "alpha features",
                f"PCA keeps {100 * af['explained_variance']:.1f} %, render cosine "
                f"{af['render_cosine']:.3f}",
            )
        )
    rows += [(f"time {k}", f"{v['seconds']:.1f} s") for k, v in st.items()]
    rows.append(("peak memory", f"{s['peak_rss_mb']:.0f} MB"))
    w = max(len(k) for k, _ in rows)
    return [f"  {k:<{w}}  {v}" for k, v in rows]


def _config(a: argparse.Namespace) -> TrainConfig:
    cfg = PRESETS[a.preset]
    if a.extractor:
        cfg = dataclasses.replace(cfg, extractor=a.extractor)
    if a.gaussians:
        cfg = dataclasses.replace(
            cfg, gaussians=None if a.gaussians == "none" else a.gaussians
        )
    if a.landmarks is not None:
        if a.landmarks < 1:
            raise ValueError("--landmarks must be >= 1")
        cfg = dataclasses.replace(
            cfg, selection=dataclasses.replace(cfg.selection, n_landmarks=a.landmarks)
        )
    if a.landmark_score:
        cfg = dataclasses.replace(cfg, landmark_score=a.landmark_score)
    if a.no_novel_views:
        cfg = dataclasses.replace(
            cfg, novel_views=NovelViewConfig(yaw_deg=(), close_ups=())
        )
    return cfg


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="splatloc-train",
        description="Map an RGB-D sequence with poses into a SplatLoc workspace. "
        "Re-running on the same workspace resumes: finished stages are skipped.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("data", help="dataset folder (see `open_dataset` for formats)")
    p.add_argument("workspace", help="output workspace folder (created or resumed)")
    p.add_argument(
        "--format", default="auto", help="dataset format, or auto to detect it"
    )
    p.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default=DEFAULT_PRESET,
        help="named training configuration (README: presets)",
    )
    p.add_argument(
        "--extractor",
        choices=sorted(NETWORKS),
        default=None,
        help="feature network (default: the preset's)",
    )
    p.add_argument(
        "--gaussians",
        choices=["none", *sorted(GAUSSIAN_PRESETS)],
        default=None,
        help="Gaussian map preset (default: the preset's; fast-noreg = Lreg off)",
    )
    p.add_argument(
        "--landmarks",
        type=int,
        default=None,
        help="landmarks to select (default: the preset's)",
    )
    p.add_argument(
        "--landmark-score",
        choices=["spawn", "learned"],
        default=None,
        help="Sig from the spawning pixel's score or the Gaussians' learned score "
        "(default: the preset's)",
    )
    p.add_argument(
        "--no-novel-views",
        action="store_true",
        help="skip stage novel_views (descriptors of the keyframes re-rendered 35 "
        "deg to either side merged into the landmarks', and from twice as close "
        "kept beside them; README, 'Decisions')",
    )
    add_common_arguments(p)
    a = p.parse_args(argv)
    setup_logging(a)
    try:
        cfg = _config(a)
    except ValueError as e:
        return fail("splatloc-train", str(e))
    try:
        Workspace.check_target(a.workspace)
        ds = open_dataset(a.data, a.format)
    except (ValueError, FileNotFoundError) as e:
        return fail("splatloc-train", str(e))
    log.info(
        f"splatloc-train: {ds.format} dataset at {ds.root}, "
        f"{len(ds.train)} training frames, preset {a.preset}"
    )
    t0 = time.perf_counter()
    try:
        summary = train(ds, a.workspace, cfg, progress=not a.quiet, log=log.info)
    except WorkspaceError as e:
        return fail("splatloc-train", str(e))
    print(f"splatloc-train: wrote {a.workspace} in {time.perf_counter() - t0:.0f} s")
    print("\n".join(_summary_lines(summary)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
