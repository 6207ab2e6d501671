"""``splatloc-export WS MAP``: pack a trained workspace into one ``.slmap`` file."""

from __future__ import annotations

import argparse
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
from splatloc_train.workspace import Workspace, WorkspaceError

from .export import CHOICES, ExportConfig, export_map


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError as e:
        raise argparse.ArgumentTypeError(
            f"expected WxH such as 640x480, got {text!r}"
        ) from e
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"size {w}x{h} is too small (min 16x16)")
    return w, h


def emit_ply(ws: Workspace, path: Path) -> str:
    """Gaussians when the workspace has them, else the landmarks as small splats
    (colour = saliency, blue to red), both in the INRIA 3DGS PLY layout."""
    import torch

    from splatloc_train.artifacts import Landmarks
    from splatloc_train.gaussians.model import SH_C0, GaussianModel
    from splatloc_train.gaussians.ply import write_gaussians_ply
    from splatloc_train.workspace import write_bytes

    if ws.path("gaussians.ply").exists():
        write_bytes(path, ws.path("gaussians.ply").read_bytes())
        return "gaussians"
    lm = Landmarks.load(ws)
    n = len(lm.xyz)
    sal = lm.saliency.astype(np.float64)
    s = (sal - sal.min()) / max(np.ptp(sal), 1e-9)
    rgb = np.stack([s, 0.3 + 0.4 * (1 - s), 1 - s], axis=1)
    score = np.clip(lm.score.astype(np.float64), 1e-4, 1 - 1e-4)
    f32 = torch.float32
    model = GaussianModel.from_tensors(
        is_key=torch.ones(n, dtype=torch.bool),
        marker=torch.as_tensor(lm.score, dtype=f32),
        means=torch.as_tensor(lm.xyz, dtype=f32),
        quats=torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1),
        log_scales=torch.full((n, 3), float(np.log(0.01))),
        opacity_logits=torch.full((n,), float(np.log(0.9 / 0.1))),
        sh0=torch.as_tensor((rgb - 0.5) / SH_C0, dtype=f32),
        score_logits=torch.as_tensor(np.log(score / (1 - score)), dtype=f32),
    )
    write_gaussians_ply(model, path)
    return "landmarks"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="splatloc-export",
        description="Export a SplatLoc workspace to a compact, validated map file.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("workspace", help="workspace folder written by splatloc-train")
    p.add_argument("map", help="output .slmap file")
    p.add_argument(
        "--descriptors",
        choices=CHOICES["descriptors"],
        default=ExportConfig.descriptors,
        help="pre-decode descriptors at the landmarks, ship the ONNX decoder, or both",
    )
    p.add_argument(
        "--precision",
        choices=CHOICES["precision"],
        default=ExportConfig.precision,
        help="storage of the baked descriptors",
    )
    p.add_argument(
        "--baked-from",
        choices=CHOICES["baked_from"],
        default=ExportConfig.baked_from,
        help="baked descriptors from the fused feature volume, the distilled field, "
        "or the Gaussians' alpha-blended latents (the LangSplat-style baseline: "
        "each landmark's key Gaussian, or rendered at its spawning keyframe)",
    )
    p.add_argument(
        "--no-close-ups",
        action="store_true",
        help="leave out the workspace's close-up descriptors (map section "
        "view_descriptors: a smaller map that localizes worse from close up)",
    )
    p.add_argument(
        "--extractor-size",
        type=_size,
        default=None,
        metavar="WxH",
        help="input size of the query extractor (default: the keyframes' size)",
    )
    p.add_argument(
        "--max-keypoints",
        type=int,
        default=ExportConfig.max_keypoints,
        help="keypoints the query extractor returns at full resolution (each "
        "pyramid level adds its share; default: the workspace's "
        "retrieval_keypoints, which its keyframes' descriptors were made from)",
    )
    p.add_argument(
        "--emit-ply",
        type=Path,
        default=None,
        metavar="PATH",
        help="also write Gaussians (or landmarks) as an INRIA 3DGS PLY",
    )
    add_common_arguments(p)
    a = p.parse_args(argv)
    setup_logging(a)
    out = Path(a.map)
    if not out.parent.is_dir():
        return fail("splatloc-export", f"folder {out.parent} does not exist")
    if out.is_dir():
        return fail("splatloc-export", f"{out} is a folder; name the .slmap file")
    t0 = time.perf_counter()
    try:
        cfg = ExportConfig(
            descriptors=a.descriptors,
            precision=a.precision,
            baked_from=a.baked_from,
            close_ups=not a.no_close_ups,
            extractor_size=a.extractor_size,
            max_keypoints=a.max_keypoints,
        )
        contents = export_map(a.workspace, out, cfg)
        if a.emit_ply:
            what = emit_ply(Workspace.open(a.workspace), a.emit_ply)
            print(f"splatloc-export: wrote {what} to {a.emit_ply}")
    except (WorkspaceError, ValueError) as e:
        return fail("splatloc-export", str(e))
    n, d = len(contents.landmark_xyz), contents.extractor.descriptor_dim
    raw = n * d * 4
    size = out.stat().st_size
    views = contents.view_descriptors
    close = "" if views is None else f" + {len(views)} close-up"
    print(
        f"splatloc-export: wrote {out} ({size / 1e6:.2f} MB, {n} landmarks, "
        f"{contents.keyframes.count} keyframes, descriptors {a.descriptors}/"
        f"{a.precision}{close}) in {time.perf_counter() - t0:.0f} s; raw float32 "
        f"landmark descriptors alone would be {raw / 1e6:.2f} MB"
    )
    print(f"  inspect it with: splatloc-inspect {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
