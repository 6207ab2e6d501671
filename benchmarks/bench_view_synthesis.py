"""How much a virtual view placed where the query stands would help its matches.

For each query frame (with its ground-truth pose), the landmarks it sees (projected,
depth-consistent) are described three ways and the query's own ALIKED descriptor at
each landmark's projection is ranked against the descriptors of all of them: the
map's (fused, merged with its novel views), the best keyframe's own (the keyframe
seeing most of them), and the same keyframe forward-warped to the query's pose (what
``splatloc_train.novel_views`` would give with a virtual camera exactly there: the
headroom of view synthesis). The columns are the share of landmarks whose own
descriptor ranks first, beside the floor of a random descriptor (1 / landmarks).
``--zoom 0.5`` shrinks the query and the render alike, as the localizer's zoomed-out
warp does for close-ups.

    python benchmarks/bench_view_synthesis.py map.slmap out/room_vp out/room \\
        --frames 72,96,104,127,144 --zoom 0.5
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np
import torch

from splatloc_rt.geometry import invert_pose
from splatloc_rt.localizer import Localizer
from splatloc_train.data import open_dataset
from splatloc_train.features.networks import pretrained
from splatloc_train.keyframes import visible_landmarks
from splatloc_train.novel_views import forward_warp


def _zoomed(image: np.ndarray, zoom: float) -> np.ndarray:
    if zoom == 1.0:
        return image
    h, w = image.shape[:2]
    M = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), 0.0, zoom)
    return cv2.warpAffine(image, M, (w, h), flags=cv2.INTER_AREA)


def _dense(net, image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    with torch.inference_mode():
        x = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)[None]
        d = net.describe(net.encode(x.float() / 255.0), torch.from_numpy(uv).float())
    d = d.numpy()
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


def _first(query: np.ndarray, described: np.ndarray) -> float:
    """Share of rows of ``query`` whose own row of ``described`` is the most similar."""
    s = query @ described.T
    return float(np.mean(s.argmax(1) == np.arange(len(s))))


def frame_row(loc, net, descriptors, mapping, frame, zoom: float) -> dict:
    """The three shares of one frame (see the module doc); ``mapping`` is the
    sequence the map's keyframes were taken from."""
    cam, xyz = frame.camera, loc._xyz.astype(np.float64)
    vis = visible_landmarks(xyz, frame.T_wc, cam, frame.depth, 0.03)
    kf = loc._map.keyframes
    off, idx = kf.visible_offsets.astype(np.int64), kf.visible_indices
    counts = [np.isin(vis, idx[off[k] : off[k + 1]]).sum() for k in range(kf.count)]
    best = int(np.argmax(counts))
    key = mapping[mapping.names.index(kf.names[best])]
    render, rdepth, hole = forward_warp(key.rgb, key.depth, cam, key.T_wc, frame.T_wc)
    # landmarks the render shows, away from its holes
    near_hole = cv2.dilate(hole.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    ids = vis[visible_landmarks(xyz[vis], frame.T_wc, cam, rdepth, 0.03)]
    T = invert_pose(frame.T_wc)
    uv, _ = cam.project(xyz[ids] @ T[:3, :3].T + T[:3, 3])
    ui = np.clip(np.rint(uv[:, 0]).astype(int), 0, cam.width - 1)
    vi = np.clip(np.rint(uv[:, 1]).astype(int), 0, cam.height - 1)
    keep = ~near_hole[vi, ui]
    ids, uv = ids[keep], uv[keep]
    if len(ids) < 2:
        return {"landmarks": len(ids)}
    centre = np.array([(cam.width - 1) / 2, (cam.height - 1) / 2])
    uvz = centre + zoom * (uv - centre)
    query = _dense(net, _zoomed(frame.rgb, zoom), uvz)
    Tk = invert_pose(key.T_wc)
    uvk, _ = cam.project(xyz[ids] @ Tk[:3, :3].T + Tk[:3, 3])
    return {
        "landmarks": len(ids),
        "keyframe": kf.names[best],
        "map": _first(query, descriptors[ids]),
        "keyframe_own": _first(query, _dense(net, key.rgb, uvk)),
        "render_at_query": _first(query, _dense(net, _zoomed(render, zoom), uvz)),
        "floor": 1.0 / len(ids),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("map")
    p.add_argument("data", help="the queries' dataset (its test split)")
    p.add_argument("mapping", help="the mapping dataset (its train split)")
    p.add_argument("--frames", required=True, help="comma-separated test indices")
    p.add_argument("--zoom", type=float, default=1.0, help="query shrink, (0, 1]")
    a = p.parse_args(argv)
    if not 0 < a.zoom <= 1:
        p.error(f"--zoom must be in (0, 1], got {a.zoom}")
    loc = Localizer.from_file(a.map)
    net = pretrained(loc._map.extractor.model_name)
    descriptors = loc._descriptors(np.arange(len(loc._xyz))).astype(np.float32)
    mapping = open_dataset(a.mapping)["train"]
    test = open_dataset(a.data)["test"]
    print("frame  landmarks  keyframe  map  keyframe-own  render-at-query  floor")
    for i in (int(x) for x in a.frames.split(",")):
        r = frame_row(loc, net, descriptors, mapping, test[i], a.zoom)
        if "map" not in r:
            print(f"{i:5d}  {r['landmarks']:9d}  (too few landmarks in the render)")
            continue
        print(
            f"{i:5d}  {r['landmarks']:9d}  {r['keyframe']:>8}  {100 * r['map']:4.1f} % "
            f"{100 * r['keyframe_own']:11.1f} %  {100 * r['render_at_query']:14.1f} % "
            f" {100 * r['floor']:4.1f} %"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
