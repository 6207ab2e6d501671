"""``splatloc-train DATA WS``: map a scene into a workspace."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

from .data import open_dataset
from .train import PRESETS, train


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
    rows += [(f"time {k}", f"{v['seconds']:.1f} s") for k, v in st.items()]
    rows.append(("peak memory", f"{s['peak_rss_mb']:.0f} MB"))
    w = max(len(k) for k, _ in rows)
    return [f"  {k:<{w}}  {v}" for k, v in rows]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="splatloc-train",
        description="Map an RGB-D sequence with poses into a SplatLoc workspace. "
        "Re-running on the same workspace resumes: finished stages are skipped.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("data", help="dataset folder (see `open_dataset` for formats)")
    p.add_argument("workspace", help="output workspace folder (created or resumed)")
    p.add_argument("--format", default="auto", help="dataset format or 'auto'")
    p.add_argument("--preset", choices=sorted(PRESETS), default="fast")
    p.add_argument(
        "--extractor",
        choices=["aliked-n16", "aliked-t16"],
        default=None,
        help="feature network (default: the preset's)",
    )
    p.add_argument("--landmarks", type=int, default=None, help="landmarks to select")
    p.add_argument(
        "--landmark-score",
        choices=["spawn", "learned"],
        default=None,
        help="Sig from the spawning pixel's score or the Gaussians' learned score",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    a = p.parse_args(argv)
    cfg = PRESETS[a.preset]
    if a.extractor:
        cfg = dataclasses.replace(cfg, extractor=a.extractor)
    if a.landmarks is not None:
        if a.landmarks < 1:
            p.error("--landmarks must be >= 1")
        cfg = dataclasses.replace(
            cfg, selection=dataclasses.replace(cfg.selection, n_landmarks=a.landmarks)
        )
    if a.landmark_score:
        cfg = dataclasses.replace(cfg, landmark_score=a.landmark_score)
    try:
        ds = open_dataset(a.data, a.format)
    except (ValueError, FileNotFoundError) as e:
        print(f"splatloc-train: {e}", file=sys.stderr)
        return 2
    print(
        f"splatloc-train: {ds.format} dataset at {ds.root}, "
        f"{len(ds.train)} training frames, preset {a.preset}"
    )
    t0 = time.perf_counter()
    summary = train(ds, a.workspace, cfg, progress=not a.quiet)
    print(f"splatloc-train: wrote {a.workspace} in {time.perf_counter() - t0:.0f} s")
    print("\n".join(_summary_lines(summary)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
