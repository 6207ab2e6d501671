"""Draw a scene and its two camera sequences, render frames on demand, write Replica.

Everything random is drawn from ``numpy.random.default_rng([seed, stream, ...])`` with
a fixed stream per purpose, so a seed fixes the scene, both paths and every frame's
noise, and frames can be rendered in any order (the Sequence loader is random-access).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from splatloc_rt.camera import Camera
from splatloc_train.data import Sequence, write_replica

from .coverage import ViewChangeMeter
from .layout import Scene, build_scene
from .presets import Preset, get_preset
from .raycast import Lights, cast, projector_shadow
from .sensor import DEPTH_NOISE, develop, exposure_walk, kinect_depth, vignette
from .sensor import white_balance as draw_white_balance
from .textures import attributions, load_atlas
from .trajectory import OVERLAPS, make_trajectory, motion_stats
from .viewpoint import viewpoint_poses

GENERATOR_VERSION = "splatloc-synth 1"
"""Recorded in meta.json; bump when the same seed would give different data."""

_LAYOUT, _TRAIN, _TEST, _SENSOR, _FRAME = range(5)


def _rng(seed: int, *stream: int) -> np.random.Generator:
    return np.random.default_rng([seed, *stream])


@dataclass(frozen=True)
class SynthScene:
    """A generated scene: geometry plus lazily rendered train/test sequences."""

    preset: Preset
    """The configuration it was drawn from (with overrides applied)."""
    seed: int
    """Seed of every random choice."""
    scene: Scene
    """Quads, materials, lights, floor plan."""
    splits: dict[str, Sequence]
    """``train`` and ``test``; frames render when accessed."""
    meta: dict
    """Extra meta.json keys (seed, preset, attributions, coverage ...)."""


class _FrameRenderer:
    """The Sequence loader of one sequence: renders frame i when asked."""

    def __init__(self, synth: Scene, preset, camera, T_wc, lights, seed, seq, noise):
        self.synth, self.preset, self.camera, self.T_wc = synth, preset, camera, T_wc
        self.lights, self.seed, self.seq, self.noise = lights, seed, seq, noise
        rng = _rng(seed, _SENSOR, seq)
        self.gain = exposure_walk(len(T_wc), preset.sensor, rng)
        self.wb = draw_white_balance(preset.sensor, rng)
        self.vig = vignette(camera.width, camera.height, preset.sensor.vignetting)

    def __call__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        s, p = self.synth, self.preset
        hits = cast(
            s.quads, self.camera, self.T_wc[i], materials=s.materials, atlas=s.atlas,
            lights=self.lights, supersample=p.supersample,
        )  # fmt: skip
        rng = _rng(self.seed, _FRAME, self.seq, i)
        rgb = develop(hits.radiance, self.gain[i], self.wb, self.vig, p.sensor, rng)
        if self.noise == "none":
            return rgb, hits.depth
        shadow = projector_shadow(
            s.quads, self.camera, self.T_wc[i], hits, p.kinect.baseline
        )
        return rgb, kinect_depth(hits.depth, hits.cos_incidence, shadow, p.kinect, rng)


def _roll(deg: float) -> np.ndarray:
    """(4, 4) camera-frame rotation about the optical axis (OpenCV axes: x right,
    y down, z forward) that turns the image content ``deg`` counter-clockwise on
    screen (a point right of the centre goes up for 90)."""
    a = math.radians(deg)
    out = np.eye(4)
    out[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    return out


def build(
    preset: str | Preset = "room",
    seed: int = 0,
    *,
    depth_noise: str = "none",
    size: tuple[int, int] | None = None,
    overlap: str | None = None,
    with_coverage: bool = True,
    twins: bool = False,
    roll_deg: float = 0.0,
) -> SynthScene:
    """Draw the scene and both trajectories; frames are rendered later, on access.

    ``size`` (width, height) scales the Replica intrinsics consistently; ``overlap``
    overrides the preset's train/test overlap ("high", "replica", "low", or
    "viewpoint": test views up to 4x closer/farther and 45 degrees off the training
    views, :mod:`.viewpoint`). meta.json records every test frame's coverage and
    viewpoint change (:class:`~.coverage.ViewChange`). ``twins`` copies the first
    room's furniture and posters into the other rooms (``LayoutConfig.twins``).
    ``roll_deg`` turns every test camera about its optical axis (counter-clockwise
    in the image, as the runtime's warps turn): 90 is a phone held in portrait,
    whose sensor still gives landscape frames (the training views stay level).
    """
    preset = get_preset(preset)
    ok = isinstance(roll_deg, (int, float)) and not isinstance(roll_deg, bool)
    if not (ok and -180 <= roll_deg <= 180):
        raise ValueError(f"roll_deg must be a number in [-180, 180], got {roll_deg!r}")
    if twins:
        if preset.layout.rooms < 2:
            raise ValueError(
                f"twins needs a preset with several rooms (apartment), got "
                f"{preset.name!r} with {preset.layout.rooms}"
            )
        preset = replace(preset, layout=replace(preset.layout, twins=True))
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if depth_noise not in DEPTH_NOISE:
        raise ValueError(
            f"depth_noise must be one of {DEPTH_NOISE}, got {depth_noise!r}"
        )
    overlap = overlap or preset.overlap
    if overlap not in OVERLAPS:
        raise ValueError(f"overlap must be one of {OVERLAPS}, got {overlap!r}")
    if size is not None and (
        len(size) != 2 or any(int(x) != x or x < 16 for x in size)
    ):
        raise ValueError(f"size must be (width, height), integers >= 16, got {size!r}")
    camera: Camera = preset.camera(size)
    scene = build_scene(preset.layout, load_atlas(), _rng(seed, _LAYOUT))
    train_T = make_trajectory(scene.plan, preset.train, _rng(seed, _TRAIN))
    test_cfg, test_lights = preset.test, scene.lights
    if overlap == "low":
        test_cfg = replace(test_cfg, height=preset.low_overlap_height)
        L = scene.lights
        scale = np.float32(preset.low_overlap_light)
        test_lights = Lights(L.position, L.rgb * scale, L.room, L.ambient * scale)
    if overlap == "viewpoint":
        test_T = viewpoint_poses(
            scene, camera, train_T, test_cfg.frames, _rng(seed, _TEST)
        )
    else:
        test_T = make_trajectory(
            scene.plan, test_cfg, _rng(seed, _TEST), overlap=overlap, train=train_T
        )
    if roll_deg:
        test_T = test_T @ _roll(roll_deg)
    splits = {}
    for seq, (split, T, lights) in enumerate(
        [("train", train_T, scene.lights), ("test", test_T, test_lights)]
    ):
        loader = _FrameRenderer(
            scene, preset, camera, T, lights, seed, seq, depth_noise
        )
        names = tuple(f"rgb_{i}" for i in range(len(T)))
        splits[split] = Sequence(names, T, camera, loader)
    meta: dict = {
        "generator": GENERATOR_VERSION,
        "preset": preset.name,
        "seed": int(seed),
        "overlap": overlap,
        "twins": preset.layout.twins,
        "test_roll_deg": float(roll_deg),
        "depth_noise": depth_noise,
        "supersample": preset.supersample,
        "world": "z up, metres; traj_w_c rows are T_wc with OpenCV camera axes",
        "frames": {"train": len(train_T), "test": len(test_T)},
        "scene": scene.summary,
        "motion": {"train": motion_stats(train_T), "test": motion_stats(test_T)},
        "textures": attributions(),
    }
    if with_coverage:
        vc = ViewChangeMeter(scene.quads, camera, train_T).measure_all(test_T)
        meta["test_coverage_median"] = round(float(np.median(vc.coverage)), 4)
        meta.update(vc.to_meta())
    return SynthScene(preset, int(seed), scene, splits, meta)


def generate(
    out: Path | str,
    preset: str | Preset = "room",
    seed: int = 0,
    *,
    depth_noise: str = "none",
    size: tuple[int, int] | None = None,
    overlap: str | None = None,
    test_only: bool = False,
    progress: bool = False,
    twins: bool = False,
    roll_deg: float = 0.0,
) -> dict:
    """Build a scene and write it to ``out`` in the Semantic-NeRF Replica layout plus
    meta.json. Returns a summary: path, frames, size, seconds per frame.

    ``test_only`` writes the test split alone: the training frames of a preset and
    seed do not depend on ``overlap``, so a map of the full scene evaluates on it.
    """
    t0 = time.perf_counter()
    synth = build(
        preset, seed, depth_noise=depth_noise, size=size, overlap=overlap,
        twins=twins, roll_deg=roll_deg,
    )  # fmt: skip
    t1 = time.perf_counter()
    splits = {"test": synth.splits["test"]} if test_only else synth.splits
    path = write_replica(out, splits, meta=synth.meta, progress=progress)
    t2 = time.perf_counter()
    n = sum(len(s) for s in splits.values())
    cam = synth.splits["train"].camera
    return {
        "path": str(path),
        "preset": synth.preset.name,
        "seed": synth.seed,
        "frames": {k: len(v) for k, v in splits.items()},
        "size": (cam.width, cam.height),
        "setup_s": round(t1 - t0, 3),
        "seconds_per_frame": round((t2 - t1) / n, 4),
        "total_s": round(t2 - t0, 3),
        "test_coverage_median": synth.meta.get("test_coverage_median"),
    }
