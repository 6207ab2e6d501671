"""The workspace's ``renders.png``: test renders beside their images and the
rendered landmark scores."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from ..workspace import atomic_path
from .metrics import psnr, ssim


def _score_colourbar(height: int, width: int, size: float) -> np.ndarray:
    """RGB strip: the viridis scale from 1 (top) to 0 (bottom) with tick labels."""
    ramp = np.linspace(255, 0, height)[:, None].repeat(max(8, width // 3), 1)
    bar = cv2.applyColorMap(np.rint(ramp).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    strip = np.full((height, width, 3), 255, np.uint8)
    strip[:, : bar.shape[1]] = bar[..., ::-1]
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.6 * size
    thick = max(1, round(size))
    for value in (1.0, 0.5, 0.0):
        y = int(np.clip((1 - value) * (height - 1) + 6 * size, 18 * size, height - 8))
        cv2.putText(strip, f"{value:g}", (bar.shape[1] + 3, y), font, scale,
                    (0, 0, 0), thick, cv2.LINE_AA)  # fmt: skip
    return strip


def save_render_comparison(
    path: Path | str,
    renders: Sequence[dict[str, np.ndarray]],
    images: Sequence[np.ndarray],
) -> None:
    """PNG with a header naming the columns, then one row per frame: render |
    ground truth | rendered landmark score (viridis, with its colour bar), the render
    labelled with its PSNR/SSIM. Written atomically."""
    if len(renders) != len(images) or not renders:
        raise ValueError(
            f"renders and images must be non-empty and of one length, "
            f"got {len(renders)} and {len(images)}"
        )
    rows = []
    w = np.shape(images[0])[1]
    size = max(w / 640, 0.75)  # legible from 160 px wide up
    font = cv2.FONT_HERSHEY_SIMPLEX
    bar_w = int(60 * size)
    for r, gt in zip(renders, images, strict=True):
        if r["rgb"].shape != np.shape(gt):
            raise ValueError(f"render {r['rgb'].shape} and image {np.shape(gt)} differ")
        heat = cv2.applyColorMap(
            np.rint(np.clip(r["score"], 0, 1) * 255).astype(np.uint8),
            cv2.COLORMAP_VIRIDIS,
        )[..., ::-1]
        render = np.array(r["rgb"], dtype=np.uint8, copy=True)  # labelled below
        text = f"{psnr(render, gt):.2f} dB  SSIM {ssim(render, gt):.3f}"
        for colour, width in (((0, 0, 0), 3), ((255, 255, 255), 1)):
            thick = max(1, round(width * size))
            org = (4, int(4 + 22 * size))
            cv2.putText(render, text, org, font, 0.6 * size, colour, thick, cv2.LINE_AA)
        bar = _score_colourbar(render.shape[0], bar_w, size)
        rows.append(np.concatenate([render, gt, heat, bar], axis=1))
    body = np.concatenate(rows, axis=0)
    header = np.full((int(34 * size), body.shape[1], 3), 255, np.uint8)
    titles = ("render", "ground truth", "landmark score (rendered, 0-1)")
    for k, title in enumerate(titles):
        cv2.putText(header, title, (k * w + 6, int(24 * size)), font, 0.75 * size,
                    (0, 0, 0), max(1, round(size)), cv2.LINE_AA)  # fmt: skip
    ok, png = cv2.imencode(".png", np.concatenate([header, body], axis=0)[..., ::-1])
    if not ok:
        raise ValueError(f"could not encode {path} as PNG")
    with atomic_path(Path(path)) as tmp:
        tmp.write_bytes(png.tobytes())
