"""Training the Gaussian map: incremental keyframes, losses, densification.

SplatLoc's schedule (the official ``train_gaussians.py``, MonoGS style): keyframes
join one by one (:meth:`GaussianModel.add_frame`: key Gaussians at every pixel whose
score passes the threshold, 1/64 of the others), each followed by a few mapping
iterations on random views of the newest keyframes, then a refinement phase on all
of them. The loss of a view is

    w_c ((1 - l) L1(rgb) + l (1 - SSIM)) + w_d L1(depth) + w_m BCE(score) + w_r Lreg

with ``Lreg`` the mean over key Gaussians and axes of ``|s - delta (1 - m)|`` (the
official isotropic, marker-dependent scale). 3DGS densification clones small and
splits large Gaussians with a high view-space positional gradient and prunes
transparent or huge ones; key Gaussians are never pruned, cloned or split, and their
centres never move (the model detaches them).

Simplifications for a 2-core CPU, each a config field: one view per iteration
(MonoGS sums the loss over the whole window each iteration, ``window`` x the cost),
training at 1/``downscale`` resolution, ~1/10 of 3DGS's 30k iterations and hence no
opacity reset (its period, 3k, is about our whole refinement).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from splatloc_rt.camera import Camera
from splatloc_rt.cli_support import progress as progress_bar
from splatloc_rt.geometry import invert_pose, is_rigid

from .imaging import downscaled_camera, pixel_blocks
from .metrics import ssim_torch
from .model import GaussianInitConfig, GaussianModel
from .project import quat_to_rotmat
from .raster import Backend, RasterInfo


@dataclass(frozen=True)
class GaussianTrainConfig:
    """Schedule, learning rates, loss weights and densification of the trainer."""

    iterations_per_keyframe: int = 10
    """Mapping iterations after each keyframe joins (SplatLoc: 10)."""
    window: int = 5
    """Mapping iterations draw their view from the newest this-many keyframes."""
    refine_iterations: int = 3000
    """Refinement iterations over all keyframes after the last one joined (SplatLoc:
    26k on a GPU; see ``PRESETS`` for the CPU-sized ones)."""
    downscale: int = 2
    """Train on images shrunk by this integer factor (block means; 2: 640x480 ->
    320x240). Rendering cost scales with pixels."""
    key_score_threshold: float = 0.2
    """A training pixel whose score (the mean over its full-resolution block, also
    the BCE target and the marker) exceeds this spawns a key Gaussian: the
    pipeline's ALIKED threshold. On the room scene it keeps ~3 % of the pixels at
    either resolution; the block max would keep 7 % (2.3x the key Gaussians)."""
    init: GaussianInitConfig = dataclasses.field(
        default_factory=lambda: GaussianInitConfig(initial_score=0.5)
    )
    """How keyframe pixels become Gaussians; learned scores start at 0.5 as in the
    official code, so what they end at is learned from rendering alone."""
    depth_edge_tolerance: float = 0.05
    """A downscaled depth pixel is invalid when its block's depths spread more than
    this fraction of their mean (no Gaussians float between fore- and background)."""
    lr_means: float = 1.6e-4
    """Position learning rate at the start, times the scene extent (3DGS)."""
    lr_means_final: float = 1.6e-6
    """Position learning rate at the end, times the scene extent; it decays
    exponentially over the whole run (3DGS)."""
    lr_quats: float = 1e-3
    """Rotation learning rate (3DGS)."""
    lr_scales: float = 5e-3
    """Log-scale learning rate (3DGS)."""
    lr_opacity: float = 0.05
    """Opacity-logit learning rate (3DGS)."""
    lr_colour: float = 2.5e-3
    """SH degree-0 colour learning rate (3DGS ``feature_lr``)."""
    lr_score: float = 0.025
    """Landmark-score logit learning rate: 10x the colour rate, because our schedule
    is ~1/10 of the official one and a score must travel from 0.5 to its target."""
    colour_weight: float = 1.0
    """Weight of the colour term (SplatLoc: 1.0)."""
    ssim_lambda: float = 0.2
    """Share of (1 - SSIM) in the colour term, the rest is L1 (3DGS: 0.2)."""
    depth_weight: float = 0.5
    """Weight of the L1 depth term on pixels with valid depth (SplatLoc: 0.5); the
    alpha-blended (not alpha-normalised) depth, so holes are pulled to opaque."""
    score_weight: float = 1.0
    """Weight of BCE(rendered score, extractor score map) (SplatLoc: 1.0)."""
    reg_weight: float = 0.01
    """Weight of the key-Gaussian scale regularizer Lreg (SplatLoc: 0.01)."""
    reg_delta: float = 0.02
    """Lreg pulls every scale axis of a key Gaussian to delta (1 - marker) metres."""
    densify_every: int = 100
    """Densify and prune every this-many iterations (3DGS: 100)."""
    densify_until: float = 0.5
    """Densification stops after this fraction of the refinement phase (3DGS: 15k
    of 30k); it runs throughout mapping."""
    densify_grad_threshold: float = 2e-4
    """Mean view-space positional gradient (NDC units: the pixel gradient times half
    the image size, as gsplat) above which a Gaussian is cloned or split (3DGS)."""
    percent_dense: float = 0.01
    """Gaussians larger than this fraction of the scene extent are split, smaller
    ones cloned (3DGS)."""
    split_factor: float = 1.6
    """A split Gaussian becomes two, sampled from it, with scales divided by this."""
    min_opacity: float = 0.005
    """Non-key Gaussians more transparent than this are pruned (3DGS)."""
    max_scale: float = 0.1
    """Non-key Gaussians with a scale above this fraction of the extent are pruned."""
    max_gaussians: int = 400_000
    """No cloning or splitting once the model holds this many (CPU memory/time)."""
    log_every: int = 50
    """Loss terms are averaged and recorded in the history every this-many steps."""
    backend: Backend = "auto"
    """Rasterizer backend (numba on CPU, gsplat on CUDA)."""
    seed: int = 0
    """Seed of spawning, view order and split sampling."""

    def __post_init__(self) -> None:
        positive = (
            "iterations_per_keyframe",
            "window",
            "downscale",
            "densify_every",
            "log_every",
            "max_gaussians",
            "lr_means",
            "lr_means_final",
            "reg_delta",
            "split_factor",
            "percent_dense",
            "max_scale",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("refine_iterations", "densify_grad_threshold", "min_opacity"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("ssim_lambda", "densify_until", "key_score_threshold"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.split_factor <= 1:
            raise ValueError(f"split_factor must be > 1, got {self.split_factor}")


PRESETS: dict[str, GaussianTrainConfig] = {
    "fast": GaussianTrainConfig(refine_iterations=1000),
    "default": GaussianTrainConfig(),
    # the paper's ablation: key-Gaussian regularization off
    "fast-noreg": GaussianTrainConfig(refine_iterations=1000, reg_weight=0.0),
    # a pipeline check in seconds (tests); not a usable map
    "smoke": GaussianTrainConfig(
        iterations_per_keyframe=1, refine_iterations=10, downscale=4
    ),
}
"""Named configs. ``fast`` on the generated ``room`` (60 keyframes of 640x480,
trained at 320x240, 2 cores shared with other jobs): 1600 steps in 895 s, ending at
328k Gaussians (134k key). In the profile of an earlier run (same code, 1290 s on
a busier machine) rendering (projection + raster forward) took 43 % and backward
50 %, about half of each the numba kernels and half the torch projection with its
autograd (benchmarks/results/raster.md); losses 4 %, Adam 3 %. Test views
(10, 640x480): PSNR 16.8 dB / SSIM 0.614, 20.2 dB over the pixels the map covers.
``default`` adds 2000 refinement steps (about +20 min)."""


@dataclass(frozen=True)
class GaussianTrainResult:
    """A trained model and how it got there."""

    model: GaussianModel
    """The trained Gaussians."""
    camera: Camera
    """The (downscaled) camera the model was trained with."""
    seconds: float
    """Wall time of the whole call."""
    iterations: int
    """Optimizer steps taken (mapping + refinement)."""
    history: tuple[dict, ...]
    """Loss terms averaged over every ``log_every`` steps, with the step, phase and
    Gaussian counts."""
    phase_seconds: dict[str, float]
    """Wall time per part: prepare, spawn, render (projection + raster forward),
    loss, backward, step (Adam), densify; and per phase: mapping, refinement."""


FrameTuple = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""(rgb uint8 HxWx3, depth float32 HxW metres, T_wc 4x4, score float32 HxW)."""


@dataclass(frozen=True)
class _View:
    """One keyframe at the training resolution."""

    rgb: torch.Tensor  # [H, W, 3] in [0, 1]
    depth: torch.Tensor  # [H, W, 1] metres, 0 = invalid
    score: torch.Tensor  # [H, W, 1] block-mean extractor score, the BCE target
    viewmat: torch.Tensor  # [4, 4] world-to-camera
    spawn: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    """(rgb uint8, depth, score, T_wc) for add_frame."""


def _check_frames(frames: Sequence[FrameTuple], camera: Camera) -> None:
    if not isinstance(camera, Camera):
        raise ValueError(
            f"camera must be a splatloc_rt.camera.Camera, got {type(camera).__name__}"
        )
    if len(frames) == 0:
        raise ValueError(
            "frames is empty: pass the keyframes as (rgb, depth, T_wc, score) tuples"
        )
    for i, f in enumerate(frames):
        if len(f) != 4:
            raise ValueError(
                f"frames[{i}] must be (rgb, depth, T_wc, score), got {len(f)} items"
            )
        rgb, depth, T_wc, score = f
        camera.check_image(rgb, f"frames[{i}] rgb")
        if rgb.ndim != 3:
            raise ValueError(f"frames[{i}] rgb must be HxWx3 colour, got {rgb.shape}")
        camera.check_depth(depth, f"frames[{i}] depth")
        if not is_rigid(T_wc, atol=1e-4):
            raise ValueError(f"frames[{i}] T_wc must be a finite rigid 4x4 pose")
        score = np.asarray(score)
        if score.shape != depth.shape:
            raise ValueError(
                f"frames[{i}] score must have shape {depth.shape} like "
                f"the depth, got {score.shape}"
            )
        if not (np.all(np.isfinite(score)) and score.min() >= 0 and score.max() <= 1):
            raise ValueError(f"frames[{i}] score must be finite and in [0, 1]")


def _prepare(f: FrameTuple, cfg: GaussianTrainConfig) -> _View:
    rgb, depth, T_wc, score = f
    s = cfg.downscale
    rgb_s = np.rint(pixel_blocks(rgb.astype(np.float32), s).mean(2)).astype(np.uint8)
    d = pixel_blocks(np.asarray(depth, np.float32), s)
    d_mean = d.mean(2)
    ok = (d.min(2) > 0) & (np.ptp(d, axis=2) <= cfg.depth_edge_tolerance * d_mean)
    depth_s = np.where(ok, d_mean, 0.0).astype(np.float32)
    score_s = pixel_blocks(np.asarray(score, np.float32), s).mean(2)
    T_wc = np.asarray(T_wc, np.float64)
    return _View(
        rgb=torch.from_numpy(rgb_s.astype(np.float32) / 255.0),
        depth=torch.from_numpy(depth_s)[..., None],
        score=torch.from_numpy(score_s)[..., None],
        viewmat=torch.from_numpy(invert_pose(T_wc).astype(np.float32)),
        spawn=(rgb_s, depth_s, score_s, T_wc),
    )


def _scene_extent(views: Sequence[_View]) -> float:
    """3DGS's extent (1.1 x the largest camera distance from their mean), at least
    the median scene depth so that one or two close cameras still give a scale."""
    centres = np.stack([v.spawn[3][:3, 3] for v in views])
    radius = 1.1 * float(np.linalg.norm(centres - centres.mean(0), axis=1).max())
    depths = np.concatenate([v.spawn[1][v.spawn[1] > 0] for v in views])
    return max(radius, float(np.median(depths)) if len(depths) else 1.0)


def _loss_terms(
    out: dict[str, torch.Tensor], view: _View, model: GaussianModel, delta: float
) -> dict[str, torch.Tensor]:
    valid = (view.depth > 0).float()
    blended_depth = out["depth"] * out["alpha"]
    score = out["score"].clamp(1e-6, 1 - 1e-6)
    key = model.is_key
    if bool(key.any()):
        target = delta * (1 - model.marker[key].clamp(0, 1))
        reg = (model.log_scales[key].exp() - target[:, None]).abs().mean()
    else:
        reg = model.log_scales.sum() * 0.0
    return {
        "l1": (out["rgb"] - view.rgb).abs().mean(),
        "ssim": ssim_torch(out["rgb"], view.rgb),
        "depth": ((blended_depth - view.depth).abs() * valid).sum()
        / valid.sum().clamp(min=1.0),
        "score": F.binary_cross_entropy(score, view.score),
        "reg": reg,
    }


def _gather_rows(t: torch.Tensor, src: torch.Tensor) -> torch.Tensor:
    """Rows ``t[src]``, zero where ``src`` is -1 (a zero row is appended last)."""
    return torch.cat([t, t.new_zeros((1, *t.shape[1:]))])[src]


class _Adam:
    """torch Adam, one group per model field, whose moments follow reindexing."""

    def __init__(self, model: GaussianModel, lrs: dict[str, float]) -> None:
        self.model = model
        groups = [
            {"params": [getattr(model, n)], "lr": lr, "name": n}
            for n, lr in lrs.items()
        ]
        self.opt = torch.optim.Adam(groups, eps=1e-15)

    def sync(self, src: torch.Tensor) -> None:
        """The model's rows changed: new row i continues old row ``src[i]``'s
        moments (-1: a new Gaussian, zero moments)."""
        for g in self.opt.param_groups:
            state = self.opt.state.pop(g["params"][0], None)
            g["params"] = [getattr(self.model, g["name"])]
            if state:
                for k in ("exp_avg", "exp_avg_sq"):
                    state[k] = _gather_rows(state[k], src)
                self.opt.state[g["params"][0]] = state

    def set_lr(self, name: str, lr: float) -> None:
        for g in self.opt.param_groups:
            if g["name"] == name:
                g["lr"] = lr


class _Trainer:
    """State of one training run: model, optimizer, densification statistics."""

    def __init__(
        self, cfg: GaussianTrainConfig, camera: Camera, extent: float, total: int
    ) -> None:
        self.cfg, self.camera, self.extent, self.total = cfg, camera, extent, total
        self.model = GaussianModel()
        self.opt = _Adam(
            self.model,
            {
                "means": cfg.lr_means * extent,
                "quats": cfg.lr_quats,
                "log_scales": cfg.lr_scales,
                "opacity_logits": cfg.lr_opacity,
                "sh0": cfg.lr_colour,
                "score_logits": cfg.lr_score,
            },
        )
        self.rng = np.random.default_rng(cfg.seed)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.grad_sum = torch.zeros(0)
        self.grad_count = torch.zeros(0)
        self.iteration = 0
        self.densify_stop = 0
        self.history: list[dict] = []
        self.window_terms: list[dict[str, float]] = []
        self.times = dict.fromkeys(
            ("prepare", "spawn", "render", "loss", "backward", "step", "densify"), 0.0
        )
        self.start = time.perf_counter()

    def _reindexed(self, src: torch.Tensor) -> None:
        """Carry optimizer moments and gradient statistics over to new rows."""
        self.opt.sync(src)
        self.grad_sum = _gather_rows(self.grad_sum, src)
        self.grad_count = _gather_rows(self.grad_count, src)

    def spawn(self, view: _View) -> None:
        t = time.perf_counter()
        rgb, depth, score, T_wc = view.spawn
        n_old = len(self.model)
        self.model.add_frame(
            rgb,
            depth,
            self.camera,
            T_wc,
            score,
            score > self.cfg.key_score_threshold,
            self.rng,
            self.cfg.init,
        )
        new = torch.full((len(self.model) - n_old,), -1)
        self._reindexed(torch.cat([torch.arange(n_old), new]))
        self.times["spawn"] += time.perf_counter() - t

    def _means_lr(self) -> float:
        """3DGS's exponential decay from lr_means to lr_means_final."""
        c = self.cfg
        frac = min(self.iteration / max(self.total - 1, 1), 1.0)
        return self.extent * math.exp(
            (1 - frac) * math.log(c.lr_means) + frac * math.log(c.lr_means_final)
        )

    def step(self, view: _View, phase: str) -> None:
        c, tm = self.cfg, self.times
        t0 = time.perf_counter()
        self.opt.set_lr("means", self._means_lr())
        out, info = self.model.render(view.viewmat, self.camera, c.backend)
        t1 = time.perf_counter()
        terms = _loss_terms(out, view, self.model, c.reg_delta)
        loss = (
            c.colour_weight
            * ((1 - c.ssim_lambda) * terms["l1"] + c.ssim_lambda * (1 - terms["ssim"]))
            + c.depth_weight * terms["depth"]
            + c.score_weight * terms["score"]
            + c.reg_weight * terms["reg"]
        )
        t2 = time.perf_counter()
        loss.backward()
        t3 = time.perf_counter()
        self._accumulate(info)
        self.opt.opt.step()
        self.opt.opt.zero_grad(set_to_none=True)
        t4 = time.perf_counter()
        tm["render"] += t1 - t0
        tm["loss"] += t2 - t1
        tm["backward"] += t3 - t2
        tm["step"] += t4 - t3
        self.iteration += 1
        self.window_terms.append(
            {
                "loss": float(loss.detach()),
                **{k: float(v.detach()) for k, v in terms.items()},
            }
        )
        if self.iteration % c.log_every == 0:
            self.flush(phase)
        if (
            self.iteration % c.densify_every == 0
            and self.iteration <= self.densify_stop
        ):
            self.densify()

    def _accumulate(self, info: RasterInfo) -> None:
        g = info.means2d.grad
        if g is None or len(info.ids) == 0:
            return
        scale = torch.tensor([self.camera.width / 2, self.camera.height / 2])
        self.grad_sum.index_add_(0, info.ids, (g * scale).norm(dim=1))
        self.grad_count.index_add_(0, info.ids, torch.ones(len(info.ids)))

    def flush(self, phase: str) -> None:
        if not self.window_terms:
            return
        keys = self.window_terms[0].keys()
        mean = {k: float(np.mean([w[k] for w in self.window_terms])) for k in keys}
        self.history.append(
            {
                "iteration": self.iteration,
                "phase": phase,
                **mean,
                "gaussians": len(self.model),
                "key_gaussians": int(self.model.is_key.sum()),
                "seconds": time.perf_counter() - self.start,
            }
        )
        self.window_terms = []

    def densify(self) -> None:
        """3DGS clone / split / prune of non-key Gaussians."""
        t = time.perf_counter()
        c, m = self.cfg, self.model
        with torch.no_grad():
            scales = m.log_scales.exp()
            max_scale = scales.max(dim=1).values
            prune = ~m.is_key & (
                (torch.sigmoid(m.opacity_logits) < c.min_opacity)
                | (max_scale > c.max_scale * self.extent)
            )
            mean_grad = self.grad_sum / self.grad_count.clamp(min=1)
            grow = ~m.is_key & ~prune & (mean_grad >= c.densify_grad_threshold)
            if len(m) >= c.max_gaussians:
                grow[:] = False
            small = max_scale <= c.percent_dense * self.extent
            clone = torch.nonzero(grow & small).squeeze(1)
            split = torch.nonzero(grow & ~small).squeeze(1)
            keep = torch.nonzero(~prune & ~(grow & ~small)).squeeze(1)
            index = torch.cat([keep, clone, split, split])
            n_new = len(clone) + 2 * len(split)
            m.reindex(index)
            if len(split):
                rows = torch.arange(len(index) - 2 * len(split), len(index))
                local = (
                    torch.randn((len(rows), 3), generator=self.gen)
                    * scales[index[rows]]
                )
                rot = quat_to_rotmat(m.quats[rows])
                m.means[rows] += torch.einsum("nij,nj->ni", rot, local)
                m.log_scales[rows] -= math.log(c.split_factor)
            self._reindexed(torch.cat([keep, torch.full((n_new,), -1)]))
            self.grad_sum.zero_()
            self.grad_count.zero_()
        self.times["densify"] += time.perf_counter() - t


def train_gaussians(
    frames: Sequence[FrameTuple],
    camera: Camera,
    config: GaussianTrainConfig = GaussianTrainConfig(),
    *,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> GaussianTrainResult:
    """Train the Gaussian map on keyframes (rgb, depth, T_wc, extractor score map)
    seen by ``camera``, incrementally then refined (module docstring)."""
    _check_frames(frames, camera)
    start = time.perf_counter()
    cam = downscaled_camera(camera, config.downscale)
    views = [_prepare(f, config) for f in frames]
    mapping_steps = len(views) * config.iterations_per_keyframe
    total = mapping_steps + config.refine_iterations
    tr = _Trainer(config, cam, _scene_extent(views), total)
    tr.times["prepare"] = time.perf_counter() - start
    tr.densify_stop = mapping_steps + int(
        config.densify_until * config.refine_iterations
    )
    bar = progress_bar(total=total, disable=not progress, desc="gaussians", unit="it")
    phases = {}
    t = time.perf_counter()
    for k, view in enumerate(views):
        tr.spawn(view)
        first = max(0, k + 1 - config.window)
        for _ in range(config.iterations_per_keyframe):
            tr.step(views[int(tr.rng.integers(first, k + 1))], "mapping")
            bar.update()
    tr.flush("mapping")
    phases["mapping"] = time.perf_counter() - t
    log(
        f"gaussians: mapped {len(views)} keyframes in {phases['mapping']:.1f} s, "
        f"{len(tr.model)} Gaussians ({int(tr.model.is_key.sum())} key)"
    )
    t = time.perf_counter()
    order = np.concatenate(
        [
            tr.rng.permutation(len(views))
            for _ in range(-(-config.refine_iterations // len(views)))
        ]
    )
    for i in range(config.refine_iterations):
        tr.step(views[int(order[i])], "refinement")
        bar.update()
    tr.flush("refinement")
    bar.close()
    phases["refinement"] = time.perf_counter() - t
    seconds = time.perf_counter() - start
    last = tr.history[-1] if tr.history else {}
    log(
        f"gaussians: {tr.iteration} iterations in {seconds:.1f} s, "
        f"{len(tr.model)} Gaussians, last loss {last.get('loss', float('nan')):.4f}"
    )
    return GaussianTrainResult(
        model=tr.model,
        camera=cam,
        seconds=seconds,
        iterations=tr.iteration,
        history=tuple(tr.history),
        phase_seconds={**tr.times, **phases},
    )
