"""Descriptor field: multi-resolution hash grid + bias-free MLP -> unit descriptor.

The encoding reproduces tiny-cuda-nn's ``HashGrid`` (``encodings/grid.h``) as SplatLoc
configures it, written only with ops the ONNX dynamo exporter maps to opset 18
(int64 arithmetic, ``BitwiseXor``, ``Floor``, ``Cast``, ``Gather``, ``Where``). Matched:

- per level ``scale = 2^(l log2 s) * base - 1`` and ``res = ceil(scale) + 1`` with
  ``s = exp2(log2(R / base) / (L - 1))``;
- level sizes ``min(next_multiple(res^3, 8), 2^T)``, tables concatenated level by level;
- a dense index ``x + y res + z res^2`` where ``res^3 <= 2^T``, else the spatial hash
  ``x*1 ^ y*2654435761 ^ z*805459861`` (uint32 wrap; exact here in int64 because
  ``2^T`` divides ``2^32``), both taken modulo the level size;
- ``pos = x * scale + 0.5`` (the offset the nerfstudio port missed), trilinear weights,
  output ordered level-major, table initialised uniform in [-1e-4, 1e-4].

Not matched (no tcnn here to test against): tcnn evaluates ``pos`` with a fused
multiply-add in fp32, so a point within one ulp of a cell face may floor differently.

Inputs are normalised by the scene box *isotropically* (divided by its longest side),
so the finest cells are ``finest_cell`` metres on every axis; the official code scales
each axis to [0, 1], which makes cells on the short axes finer than on the long one.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from splatloc_rt.cli_support import progress as progress_bar

PRIMES = (1, 2654435761, 805459861)


@dataclass(frozen=True)
class FieldConfig:
    """Architecture of the descriptor field (defaults: SplatLoc's decoder)."""

    n_levels: int = 16
    """Resolution levels of the hash grid."""
    features_per_level: int = 2
    """Features stored per table entry."""
    log2_table_size: int | None = 19
    """log2 of the entries per level (T); None sizes the table to the scene's
    fused surface (:meth:`for_surface`)."""
    table_entries_per_m2: float = 3200.0
    """With ``log2_table_size`` None: table entries per level per m2 of surface,
    rounded to a power of two (in [2^12, 2^19]). On the room (40 m2, 3 cm cells)
    3200 gives 2^17 and 400 gives 2^14, a decoder graph smaller than 5000 baked
    fp16 descriptors but a field that self-identifies 95.8 % instead of 98.8 %."""
    base_resolution: int = 16
    """Grid resolution of the coarsest level over the box's longest side."""
    finest_cell: float = 0.06
    """Target cell size in metres of the finest level: R = int(longest side / it)."""
    hidden: int = 128
    """Width of the MLP's hidden layers."""
    n_hidden_layers: int = 3
    """Hidden layers; the MLP has n_hidden_layers + 1 bias-free linear layers."""

    def __post_init__(self) -> None:
        for name in (
            "n_levels",
            "features_per_level",
            "base_resolution",
            "hidden",
            "n_hidden_layers",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"FieldConfig.{name} must be a positive integer")
        if not 2 <= self.n_levels <= 32:
            raise ValueError("FieldConfig.n_levels must be in [2, 32]")
        T = self.log2_table_size
        if T is not None and not (isinstance(T, int) and 4 <= T <= 24):
            raise ValueError("FieldConfig.log2_table_size must be in [4, 24] or None")
        if not self.table_entries_per_m2 > 0:
            raise ValueError("FieldConfig.table_entries_per_m2 must be positive")
        if not (self.finest_cell > 0 and math.isfinite(self.finest_cell)):
            raise ValueError("FieldConfig.finest_cell must be a positive number")

    def for_surface(self, area_m2: float) -> FieldConfig:
        """This config with the table sized to a fused surface of ``area_m2``: the
        hashed levels of a surface need entries in proportion to its area, not to
        its bounding box, and every entry is map bytes in a decoder map."""
        if self.log2_table_size is not None:
            return self
        want = math.log2(max(area_m2, 1e-6) * self.table_entries_per_m2)
        return dataclasses.replace(
            self, log2_table_size=int(np.clip(round(want), 12, 19))
        )


@dataclass(frozen=True)
class GridLevels:
    """Per-level constants of the hash grid, as tcnn derives them."""

    scale: np.ndarray
    """(L,) float32 ``pos = x * scale + 0.5``."""
    resolution: np.ndarray
    """(L,) int64 ``ceil(scale) + 1``."""
    size: np.ndarray
    """(L,) int64 table entries of the level."""
    offset: np.ndarray
    """(L,) int64 first entry of the level in the concatenated table."""
    hashed: np.ndarray
    """(L,) bool: the level's grid does not fit its table, so it is hashed."""

    @classmethod
    def derive(cls, config: FieldConfig, finest_resolution: int) -> GridLevels:
        if config.log2_table_size is None:
            raise ValueError(
                "FieldConfig.log2_table_size is None: size it to the scene with "
                "FieldConfig.for_surface first"
            )
        L, base = config.n_levels, config.base_resolution
        T = 1 << config.log2_table_size
        log2_s = math.log2(max(finest_resolution, base) / base) / (L - 1)
        scale = np.array(
            [np.float32(2.0 ** (lv * log2_s) * base - 1.0) for lv in range(L)],
            np.float32,
        )
        res = np.ceil(scale).astype(np.int64) + 1
        dense = res**3
        size = np.minimum((dense + 7) // 8 * 8, T)
        offset = np.concatenate([[0], np.cumsum(size)[:-1]]).astype(np.int64)
        return cls(scale, res, size.astype(np.int64), offset, dense > T)


class HashGrid(nn.Module):
    """Multi-resolution hash encoding of points in [0, 1]^3 -> (N, L * F)."""

    def __init__(self, config: FieldConfig, finest_resolution: int):
        super().__init__()
        self.levels = GridLevels.derive(config, finest_resolution)
        lv = self.levels
        F_ = config.features_per_level
        self.n_output = config.n_levels * F_
        table = torch.empty(int(lv.size.sum()), F_).uniform_(-1e-4, 1e-4)
        self.table = nn.Parameter(table)
        res = torch.from_numpy(lv.resolution)
        self.register_buffer("scale", torch.from_numpy(lv.scale)[:, None])
        self.register_buffer("strides", torch.stack([res * 0 + 1, res, res * res], 1))
        self.register_buffer("size", torch.from_numpy(lv.size)[:, None])
        self.register_buffer("offset", torch.from_numpy(lv.offset)[:, None])
        self.register_buffer("hashed", torch.from_numpy(lv.hashed.astype(np.int64)))
        self.register_buffer("primes", torch.tensor(PRIMES, dtype=torch.int64))
        corners = [[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)]
        self.register_buffer("corners", torch.tensor(corners, dtype=torch.int64))

    def indices(self, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Table rows (N, L, 8) int64 and trilinear weights (N, L, 8) of ``u``."""
        pos = u[:, None, :] * self.scale[None] + 0.5  # [N, L, 3]
        cell = torch.floor(pos)
        frac = pos - cell
        c = cell.to(torch.int64)[:, :, None, :] + self.corners  # [N, L, 8, 3]
        dense = (c * self.strides[None, :, None, :]).sum(-1)
        p = c * self.primes
        hashed = torch.bitwise_xor(torch.bitwise_xor(p[..., 0], p[..., 1]), p[..., 2])
        h = self.hashed[None, :, None]
        idx = (dense + h * (hashed - dense)) % self.size[None] + self.offset[None]
        w = torch.where(
            self.corners == 1, frac[:, :, None, :], 1.0 - frac[:, :, None, :]
        )
        return idx, w.prod(-1)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        idx, w = self.indices(u)
        n, L = idx.shape[0], idx.shape[1]
        # cast after the gather: an exported fp16 table stays fp16 in the graph
        feats = torch.index_select(self.table, 0, idx.reshape(-1)).float()
        feats = feats.reshape(n, L, 8, -1)
        return (feats * w[..., None]).sum(2).reshape(n, -1)


class DescriptorField(nn.Module):
    """World points (N, 3) float32 -> unit descriptors (N, D) float32."""

    def __init__(
        self,
        box_min: np.ndarray,
        box_max: np.ndarray,
        descriptor_dim: int,
        config: FieldConfig | None = None,
        seed: int = 0,
    ):
        super().__init__()
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            self._build(box_min, box_max, descriptor_dim, config)

    def _build(self, box_min, box_max, descriptor_dim, config) -> None:
        self.config = config or FieldConfig()
        lo = np.asarray(box_min, np.float64)
        hi = np.asarray(box_max, np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite([lo, hi])):
            raise ValueError("box_min and box_max must be finite 3-vectors")
        if np.any(hi <= lo):
            raise ValueError(
                f"box_max must exceed box_min on every axis, got {lo} .. {hi}"
            )
        if not (isinstance(descriptor_dim, int) and descriptor_dim >= 1):
            raise ValueError(
                f"descriptor_dim must be a positive integer, got {descriptor_dim!r}"
            )
        extent = float((hi - lo).max())
        self.finest_resolution = int(extent / self.config.finest_cell)
        self.descriptor_dim = descriptor_dim
        self.register_buffer("box_min", torch.tensor(lo, dtype=torch.float32))
        self.register_buffer("box_max", torch.tensor(hi, dtype=torch.float32))
        self.register_buffer(
            "inv_extent", torch.tensor(1.0 / extent, dtype=torch.float32)
        )
        self.grid = HashGrid(self.config, self.finest_resolution)
        dims = [self.grid.n_output] + [self.config.hidden] * self.config.n_hidden_layers
        layers: list[nn.Module] = []
        for a, b in itertools.pairwise(dims):
            layers += [nn.Linear(a, b, bias=False), nn.ReLU()]
        layers.append(nn.Linear(dims[-1], descriptor_dim, bias=False))
        self.mlp = nn.Sequential(*layers)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """World points -> the grid's [0, 1]^3; points outside the box are clamped
        to it."""
        x = torch.minimum(torch.maximum(x, self.box_min), self.box_max)
        return (x - self.box_min) * self.inv_extent

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.mlp(self.grid(self.normalize(x))), dim=-1)

    @property
    def num_grid_params(self) -> int:
        return self.grid.table.numel()

    @torch.no_grad()
    def touched_rows(self, points: np.ndarray, batch: int = 65536) -> np.ndarray:
        """(rows,) bool: the table rows any of ``points`` interpolates from."""
        p = np.asarray(points, np.float32)
        used = torch.zeros(self.grid.table.shape[0], dtype=torch.bool)
        for s in range(0, len(p), batch):
            idx, _ = self.grid.indices(
                self.normalize(torch.from_numpy(p[s : s + batch]))
            )
            used[idx.reshape(-1)] = True
        return used.numpy()

    @torch.no_grad()
    def predict(self, points: np.ndarray, batch: int = 65536) -> np.ndarray:
        """Descriptors (N, D) float32 for world points (N, 3), in batches."""
        p = np.asarray(points, np.float32)
        if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
            raise ValueError(f"points must be a finite (N, 3) array, got {p.shape}")
        out = [
            self(torch.from_numpy(p[s : s + batch])) for s in range(0, len(p), batch)
        ]
        return (
            torch.cat(out).numpy()
            if out
            else np.zeros((0, self.descriptor_dim), np.float32)
        )


@dataclass(frozen=True)
class DistillConfig:
    """Surface-aware distillation: Adam steps until the loss plateaus.

    Against the reference recipe (the official SplatLoc ``train_decoder.py``: Adam,
    lr 1e-3, batch 256, 41 epochs over the fused surface vertices; on the room's
    152k vertices about 24,000 steps and 6.2 M point visits):

    - loss (1 - cos), optimiser and lr are the reference's; lr 3e-3 took as many
      steps to the same fit on the room (self-identification 96.9 vs 96.6 % with a
      2^14 table, competitors from 6 cm);
    - batch 1024, not 256: on 2 CPU cores a step of 256 points takes 9 ms and one
      of 1024 takes 23 ms (2^14 table), so per point the larger batch costs 2.5x
      less and the schedule needs 4x fewer steps;
    - steps: the plateau rule stops the room at about 5,250 steps, 5.4 M point
      visits, close to the reference's;
    - data: half of every batch are key points (every landmark candidate, with its
      fused descriptor), half surface samples; the reference fits the vertices
      only. A 0.75 key-point share fitted worse (96.0 %).

    Training stops when the mean loss of a window of ``check_every`` steps improves
    by less than ``rel_tol`` on the window before, once ``lr_drops`` such plateaus
    have each been met with a tenfold lr drop; or at ``max_steps``.
    """

    lr: float = 1e-3
    """Adam learning rate for grid and MLP (the reference's)."""
    batch_size: int = 1024
    """Points per step (reference: 256 on a GPU)."""
    max_steps: int = 12_000
    """Upper bound of the schedule."""
    check_every: int = 250
    """Steps per window of the convergence check."""
    rel_tol: float = 0.01
    """A window whose mean loss improves by less than this fraction on the one
    before is a plateau."""
    lr_drops: int = 1
    """Plateaus met with a tenfold lr drop before the next one stops training (on
    the room a second drop ran 250 more steps for the same self-identification,
    98.8 %)."""
    keypoint_share: float = 0.5
    """Share of each batch drawn from the key points (when given)."""
    betas: tuple[float, float] = (0.9, 0.99)
    """Adam betas."""
    grid_eps: float = 1e-15
    """Adam epsilon of the hash table (tiny, as instant-NGP: rare entries move)."""
    mlp_weight_decay: float = 1e-6
    """L2 weight decay of the MLP only."""
    holdout_fraction: float = 0.05
    """Share of the surface samples kept out of training to report the cosine on."""
    seed: int = 0
    """Seed of the hold-out split and the batches."""

    def __post_init__(self) -> None:
        if not (self.lr > 0 and self.grid_eps > 0 and self.mlp_weight_decay >= 0):
            raise ValueError("DistillConfig: lr and grid_eps must be > 0, decay >= 0")
        for name in ("batch_size", "max_steps", "check_every"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"DistillConfig.{name} must be a positive integer")
        if not (isinstance(self.lr_drops, int) and self.lr_drops >= 0):
            raise ValueError("DistillConfig.lr_drops must be a non-negative integer")
        if not self.rel_tol >= 0:
            raise ValueError("DistillConfig.rel_tol must be >= 0")
        if not 0.0 <= self.keypoint_share < 1.0:
            raise ValueError("DistillConfig.keypoint_share must be in [0, 1)")
        if not 0.0 < self.holdout_fraction < 1.0:
            raise ValueError("DistillConfig.holdout_fraction must be in (0, 1)")


@dataclass(frozen=True)
class DistillResult:
    """What a distillation run measured."""

    window_loss: tuple[float, ...]
    """Mean training loss (1 - cos) of each window of ``check_every`` steps."""
    steps: int
    """Adam steps taken."""
    converged: bool
    """Stopped at a plateau rather than at ``max_steps``."""
    holdout_cosine: float
    """Mean cosine between field and fused descriptors on held-out samples."""
    holdout_cosine_p10: float
    """10th percentile of the held-out cosine (the poorly fitted tail)."""
    holdout_cosine_floor: float
    """The held-out cosine of the constant scene-mean descriptor (what a field that
    learnt nothing local scores)."""
    n_train: int
    n_holdout: int
    n_keypoints: int
    seconds: float


def _check_targets(p: np.ndarray, d: np.ndarray, dim: int, what: str) -> None:
    if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
        raise ValueError(f"{what} points must be a finite (N, 3) array, got {p.shape}")
    if d.shape != (len(p), dim) or not np.all(np.isfinite(d)):
        raise ValueError(
            f"{what} descriptors must be finite with shape ({len(p)}, {dim}),"
            f" got {d.shape}"
        )


def distill(
    field: DescriptorField,
    points: np.ndarray,
    descriptors: np.ndarray,
    config: DistillConfig | None = None,
    progress: bool = True,
    keypoints: tuple[np.ndarray, np.ndarray] | None = None,
) -> DistillResult:
    """Fit ``field`` to unit ``descriptors`` at surface ``points`` with loss 1 - cos;
    ``keypoints`` = (points, descriptors) of the landmark candidates, which then
    fill ``keypoint_share`` of every batch."""
    cfg = config or DistillConfig()
    D = field.descriptor_dim
    p = np.asarray(points, np.float32)
    d = np.asarray(descriptors, np.float32)
    _check_targets(p, d, D, "surface")
    if len(p) < 20:
        raise ValueError(f"need at least 20 surface samples to distill, got {len(p)}")
    t0 = time.perf_counter()
    gen = torch.Generator().manual_seed(cfg.seed)
    perm = torch.randperm(len(p), generator=gen)
    n_hold = max(1, round(cfg.holdout_fraction * len(p)))
    hold, train = perm[:n_hold], perm[n_hold:]
    P, Dt = torch.from_numpy(p), F.normalize(torch.from_numpy(d), dim=-1)
    n_kp, n_b_kp = 0, 0
    if keypoints is not None:
        kp = np.asarray(keypoints[0], np.float32)
        kd = np.asarray(keypoints[1], np.float32)
        _check_targets(kp, kd, D, "key point")
        n_kp = len(kp)
        if n_kp:
            KP, KD = torch.from_numpy(kp), F.normalize(torch.from_numpy(kd), dim=-1)
            n_b_kp = round(cfg.keypoint_share * cfg.batch_size)
    n_b_s = cfg.batch_size - n_b_kp
    opt = torch.optim.Adam(
        [
            {"params": [field.grid.table], "eps": cfg.grid_eps},
            {"params": field.mlp.parameters(), "weight_decay": cfg.mlp_weight_decay},
        ],
        lr=cfg.lr,
        betas=cfg.betas,
    )
    windows: list[float] = []
    drops, converged, total, step = 0, False, 0.0, 0
    field.train()
    with progress_bar(
        total=cfg.max_steps, desc="distill field", disable=not progress
    ) as bar:
        for step in range(1, cfg.max_steps + 1):
            b = train[torch.randint(len(train), (n_b_s,), generator=gen)]
            x, y = P[b], Dt[b]
            if n_b_kp:
                k = torch.randint(n_kp, (n_b_kp,), generator=gen)
                x, y = torch.cat([x, KP[k]]), torch.cat([y, KD[k]])
            loss = 1.0 - (field(x) * y).sum(-1).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach())
            bar.update()
            if step % cfg.check_every:
                continue
            windows.append(total / cfg.check_every)
            total = 0.0
            bar.set_postfix(loss=f"{windows[-1]:.4f}")
            if (
                len(windows) >= 2
                and windows[-2] - windows[-1] < cfg.rel_tol * windows[-2]
            ):
                if drops == cfg.lr_drops:
                    converged = True
                    break
                drops += 1
                for g in opt.param_groups:
                    g["lr"] *= 0.1
    field.eval()
    cos = (field.predict(p[hold.numpy()]) * Dt[hold].numpy()).sum(-1)
    mean = F.normalize(Dt[train].mean(0), dim=0).numpy()
    return DistillResult(
        tuple(windows),
        step,
        converged,
        float(cos.mean()),
        float(np.percentile(cos, 10)),
        float((Dt[hold].numpy() @ mean).mean()),
        len(train),
        n_hold,
        n_kp,
        time.perf_counter() - t0,
    )


def self_identification(
    predicted: np.ndarray,
    fused: np.ndarray,
    xyz: np.ndarray,
    min_separation: float,
    radius: float = 0.5,
    queries: int = 2000,
    seed: int = 0,
) -> float:
    """Share of (up to ``queries`` sampled) candidates whose ``predicted`` descriptor
    is closer to their own ``fused`` descriptor than to the fused descriptor of
    every other candidate between ``min_separation`` and ``radius`` metres away:
    whether the field tells neighbouring landmarks apart, which the mean cosine
    does not show. Candidates closer than ``min_separation`` are left out as
    competitors: a few mm apart they share their nearest surface samples, so their
    fused descriptors tie and no descriptor could tell them apart."""
    from scipy.spatial import cKDTree

    xyz = np.asarray(xyz, np.float64)
    if not len(xyz):
        raise ValueError("self_identification needs at least one candidate")
    rng = np.random.default_rng(seed)
    q = np.sort(rng.choice(len(xyz), min(queries, len(xyz)), replace=False))
    hits = 0
    for i, nb in zip(q, cKDTree(xyz).query_ball_point(xyz[q], radius), strict=True):
        nb = np.asarray(nb, np.int64)
        nb = nb[np.linalg.norm(xyz[nb] - xyz[i], axis=1) >= max(min_separation, 1e-9)]
        own = float(fused[i] @ predicted[i])
        hits += not len(nb) or own > float((fused[nb] @ predicted[i]).max())
    return hits / len(q)


def constant_descriptor(fused: np.ndarray) -> np.ndarray:
    """The scene-mean descriptor for every row: the floor of the field metrics."""
    m = np.asarray(fused, np.float64).mean(0)
    m /= max(np.linalg.norm(m), 1e-12)
    return np.broadcast_to(m.astype(np.float32), np.shape(fused))
