"""How many right matches each PROSAC order puts first (LocalizerOptions.prosac_order).

PROSAC draws its samples from the top of the match list, so what matters on a hard
frame is how many of the first K matches are right. For each frame this runs the
localizer's own first round (extraction, retrieval, culling, nearest-neighbour
matching) and counts, against the ground-truth pose, the right matches among all of
them and among the first K by cosine and by margin, beside the floor of a random
order (K x right / matches, expected). A match is right when its
keypoint lies within ``--px`` of its landmark's ground-truth projection and that
landmark projects nearest to it (occlusion is not checked: the counts are an upper
bound, the same for both orders).

    python benchmarks/bench_match_order.py map.slmap out/room --frames 105,110,115,120
"""

from __future__ import annotations

import argparse

import numpy as np

from splatloc_rt.geometry import invert_pose
from splatloc_rt.localizer import Localizer, _Timer
from splatloc_rt.match import match_descriptors
from splatloc_train.data import open_dataset


def right_matches(loc: Localizer, image, camera, T_wc, px: float, top: int) -> dict:
    """Counts of right matches of one frame's first round (see the module doc)."""
    img, cam = loc._prepare(image, camera)
    n_kp, n_cand, _ = loc._budget()
    feats = loc._extractor(img)
    kp, desc = feats.keypoints[:n_kp], feats.descriptors[:n_kp]
    o = loc.options
    _, ids = loc._candidates(desc, cam, None, n_cand, _Timer())
    m = match_descriptors(
        desc,
        loc._descriptors(ids),
        mutual=o.mutual,
        ratio=o.ratio_test,
        min_similarity=o.min_similarity,
    )
    T = invert_pose(T_wc)
    pc = loc._xyz[ids].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    uv, _ = cam.project(pc)
    uv = np.where(np.isfinite(uv), uv, 1e9)
    d = np.linalg.norm(kp[m.query, None, :] - uv[None], axis=2)
    right = (d.argmin(1) == m.landmark) & (d.min(1) < px)
    out = {"matches": len(m.query), "right": int(right.sum())}
    for name, quality in (("similarity", m.similarity), ("margin", m.margin)):
        first = np.argsort(-quality, kind="stable")[:top]
        out[name] = int(right[first].sum())
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("map")
    p.add_argument("data", help="dataset folder (any format open_dataset reads)")
    p.add_argument("--split", default="test")
    p.add_argument("--frames", required=True, help="comma-separated frame indices")
    p.add_argument("--top", type=int, default=100, help="K: the first K matches")
    p.add_argument("--px", type=float, default=3.0, help="right-match radius")
    a = p.parse_args(argv)
    seq = open_dataset(a.data)[a.split]
    print(
        f"| frame | matches | right | right in first {a.top}: similarity | margin "
        "| random order (expected) |"
    )
    print("|---|---|---|---|---|---|")
    with Localizer.from_file(a.map) as loc:
        for i in (int(x) for x in a.frames.split(",")):
            f = seq[i]
            c = right_matches(loc, f.rgb, f.camera, f.T_wc, a.px, a.top)
            floor = a.top * c["right"] / max(c["matches"], 1)
            print(f"| {i} | {c['matches']} | {c['right']} | {c['similarity']} | "
                  f"{c['margin']} | {floor:.1f} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
