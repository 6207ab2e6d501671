"""``splatloc-synth OUT --preset room --seed 0``: write a synthetic RGB-D scene."""

from __future__ import annotations

import argparse
import sys

from splatloc_rt.cli_support import (
    HelpFormatter,
    add_common_arguments,
    fail,
    setup_logging,
)

from .presets import PRESETS
from .sensor import DEPTH_NOISE
from .trajectory import OVERLAPS


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--size must look like 640x480, got {text!r}"
        ) from None
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"--size must be at least 16x16, got {text!r}")
    return w, h


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="splatloc-synth",
        description="Render a synthetic indoor RGB-D scene (train and test sequences "
        "with exact poses and depth) in the Semantic-NeRF Replica layout plus "
        "meta.json, readable by splatloc_train.data.open_dataset.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("out", help="output folder (created; replaced if it is a scene)")
    p.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="room",
        help="tiny: 320x240, ~25 frames/sequence, for tests; room: one furnished "
        "room, 640x480, 300 train + 150 test frames; apartment: three rooms "
        "joined by doorways",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of every random choice")
    p.add_argument(
        "--depth-noise",
        choices=DEPTH_NOISE,
        default="none",
        help="none: exact depth (Replica); kinect: structured-light noise, "
        "quantisation and holes (12-Scenes/7-Scenes-like)",
    )
    p.add_argument(
        "--size",
        type=_size,
        default=None,
        metavar="WxH",
        help="image size; the Replica intrinsics are scaled to it (default: preset's)",
    )
    p.add_argument(
        "--overlap",
        choices=OVERLAPS,
        default=None,
        help="how close the test path stays to the training path: high (within "
        "0.5 m, same view directions), replica (independent path through the same "
        "space), low (away from it, other heights, dimmer light), viewpoint (not a "
        "path: views up to 4x closer or farther and 45 deg off the training views, "
        "spread over the evaluation bins); default: preset's",
    )
    p.add_argument(
        "--test-only",
        action="store_true",
        help="write only the test split (Sequence_2); the training frames of a "
        "preset and seed are the same for every --overlap, so a map made from the "
        "full scene evaluates on it",
    )
    p.add_argument(
        "--twins",
        action="store_true",
        help="deliberate twins: the first room's furniture and posters are copied "
        "into the other rooms where they fit (presets with several rooms)",
    )
    p.add_argument(
        "--roll",
        type=float,
        default=0.0,
        metavar="DEG",
        help="turn every test view about its optical axis by DEG degrees, the "
        "image content counter-clockwise (90: a phone held in portrait, frames "
        "still landscape); the training views stay level",
    )
    add_common_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(args)
    from .generate import generate

    try:
        s = generate(
            args.out,
            args.preset,
            args.seed,
            depth_noise=args.depth_noise,
            size=args.size,
            overlap=args.overlap,
            test_only=args.test_only,
            progress=not args.quiet,
            twins=args.twins,
            roll_deg=args.roll,
        )
    except (ValueError, FileExistsError, RuntimeError) as e:
        return fail("splatloc-synth", str(e))
    w, h = s["size"]
    frames = ", ".join(f"{k} {v}" for k, v in s["frames"].items())
    print(
        f"wrote {s['path']}: preset {s['preset']}, seed {s['seed']}, {w}x{h}, "
        f"frames per sequence: {frames}\n"
        f"  {s['seconds_per_frame'] * 1000:.0f} ms per frame, {s['total_s']:.1f} s in "
        f"total (scene + paths + coverage {s['setup_s']:.1f} s); median test "
        f"coverage {s['test_coverage_median']}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
