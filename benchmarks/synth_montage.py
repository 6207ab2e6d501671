"""The README's pictures of what ``splatloc-synth`` makes, depth with a colour bar.

``docs/synth_montage.png``: four training frames of the room preset (seed 0), colour
over exact depth; ``docs/synth_kinect.png``: two of them, exact depth over the
Kinect-model depth (noise, quantisation, holes). Depth shares one colour scale in
metres (black = no depth). Renders six frames lazily (``build``), nothing written
but the PNGs.

    python benchmarks/synth_montage.py            # writes docs/synth_*.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

DOCS = Path(__file__).resolve().parents[1] / "docs"
TILE_W = 250
"""Width of one frame in the figures, pixels."""


def colour_depth(depth: np.ndarray, d_max: float) -> np.ndarray:
    """RGB turbo image of ``depth`` over [0, d_max] m; 0 (no depth) black."""
    q = np.rint(np.clip(depth / d_max, 0, 1) * 255).astype(np.uint8)
    rgb = cv2.applyColorMap(q, cv2.COLORMAP_TURBO)[..., ::-1].copy()
    rgb[depth <= 0] = 0
    return rgb


def depth_bar(height: int, d_max: float, width: int = 64) -> np.ndarray:
    """Vertical colour bar (far at the top) with tick labels in metres."""
    ramp = np.linspace(d_max, 0, height)[:, None].repeat(16, 1)
    strip = np.full((height, width, 3), 255, np.uint8)
    strip[:, 4:20] = colour_depth(ramp, d_max)
    step = 1.0 if d_max <= 6 else 2.0
    for d in np.arange(0, d_max + 1e-9, step):
        y = int(np.clip((1 - d / d_max) * (height - 1), 10, height - 4))
        cv2.line(strip, (20, y), (24, y), (0, 0, 0), 1)
        cv2.putText(strip, f"{d:g} m", (26, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.38,
                    (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
    return strip


def _tile(img: np.ndarray) -> np.ndarray:
    h = round(img.shape[0] * TILE_W / img.shape[1])
    interp = cv2.INTER_AREA if img.ndim == 3 and img.dtype == np.uint8 else 0
    return cv2.resize(img, (TILE_W, h), interpolation=interp or cv2.INTER_NEAREST)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    img = img.copy()
    for col, th in (((0, 0, 0), 3), ((255, 255, 255), 1)):
        cv2.putText(img, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, col, th,
                    cv2.LINE_AA)  # fmt: skip
    return img


def _save(path: Path, rgb: np.ndarray) -> None:
    ok, png = cv2.imencode(".png", rgb[..., ::-1])
    if not ok:
        raise OSError(f"could not encode {path}")
    path.write_bytes(png.tobytes())


def main(argv: list[str] | None = None) -> int:
    from splatloc_train.synth.generate import build

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=DOCS, help="folder for the PNGs")
    p.add_argument("--seed", type=int, default=0, help="seed of the room")
    a = p.parse_args(argv)
    exact = build("room", a.seed, with_coverage=False).splits["train"]
    kinect = build("room", a.seed, depth_noise="kinect", with_coverage=False).splits[
        "train"
    ]
    picks = np.linspace(0, len(exact) - 1, 6).astype(int)[1:5]
    frames = [exact[int(i)] for i in picks]
    d_max = float(np.ceil(max(f.depth.max() for f in frames)))
    top = [_tile(f.rgb) for f in frames]
    bottom = [_tile(colour_depth(f.depth, d_max)) for f in frames]
    body = np.concatenate([np.concatenate(top, 1), np.concatenate(bottom, 1)], 0)
    bar = depth_bar(bottom[0].shape[0], d_max)
    pad = np.full((top[0].shape[0], bar.shape[1], 3), 255, np.uint8)
    _save(
        a.out / "synth_montage.png",
        np.concatenate([body, np.concatenate([pad, bar], 0)], 1),
    )
    pair = picks[2:4]
    rows = [
        [_label(_tile(colour_depth(exact[int(i)].depth, d_max)), "exact")
         for i in pair],
        [_label(_tile(colour_depth(kinect[int(i)].depth, d_max)), "kinect model")
         for i in pair],
    ]  # fmt: skip
    body = np.concatenate([np.concatenate(r, 1) for r in rows], 0)
    bar = depth_bar(body.shape[0], d_max)
    _save(a.out / "synth_kinect.png", np.concatenate([body, bar], 1))
    print(f"wrote {a.out / 'synth_montage.png'} and {a.out / 'synth_kinect.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
