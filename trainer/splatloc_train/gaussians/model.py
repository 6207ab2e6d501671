"""The trainable Gaussian map and its initialization from back-projected RGB-D.

Parameters are stored unconstrained (log-scales, opacity and score logits, SH
degree-0 colour as in the INRIA PLY's ``f_dc``) and activated for rendering. Key
Gaussians, spawned at salient pixels, keep their centres: the render path detaches
their means, so no optimizer can move them, while their other attributes train. Each
Gaussian also keeps its ``marker``, the extractor score of its spawning pixel (fixed;
the official code's ``marker``), which sets the key-Gaussian scale regularizer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import transform_points

from .raster import Backend, RasterInfo, rasterize

SH_C0 = 0.28209479177387814
"""Degree-0 real spherical harmonic; colour = SH_C0 * sh0 + 0.5 (INRIA convention)."""


@dataclass(frozen=True)
class GaussianInitConfig:
    """How a keyframe's pixels become Gaussians."""

    sample_fraction: float = 1 / 64
    """Fraction of the valid non-key pixels that spawn a Gaussian (SplatLoc: 1/64)."""
    scale_factor: float = 0.5
    """Initial isotropic scale = factor * pixel footprint (depth / f) * sqrt(pixels
    the Gaussian stands for: 1 for a key pixel, 1 / sample_fraction otherwise)."""
    opacity: float = 0.5
    """Initial opacity of every new Gaussian."""
    score_eps: float = 1e-3
    """Initial landmark scores are clipped to [eps, 1 - eps] before the logit."""
    initial_score: float | None = None
    """Initial learned landmark score: None starts from the spawning pixel's score, a
    number starts every Gaussian there (the official code's ``kp_score`` starts at
    0.5). The marker is the spawning score either way."""

    def __post_init__(self) -> None:
        if not 0 < self.sample_fraction <= 1:
            raise ValueError(
                f"sample_fraction must be in (0, 1], got {self.sample_fraction}"
            )
        if self.scale_factor <= 0:
            raise ValueError(f"scale_factor must be > 0, got {self.scale_factor}")
        if not 0 < self.opacity < 1:
            raise ValueError(f"opacity must be in (0, 1), got {self.opacity}")
        if not 0 < self.score_eps < 0.5:
            raise ValueError(f"score_eps must be in (0, 0.5), got {self.score_eps}")
        if self.initial_score is not None and not 0 < self.initial_score < 1:
            raise ValueError(
                f"initial_score must be None or in (0, 1), got {self.initial_score}"
            )


PARAM_NAMES = ("means", "quats", "log_scales", "opacity_logits", "sh0", "score_logits")
"""The trainable fields, stored unconstrained, in a fixed order."""


class GaussianModel(torch.nn.Module):
    """N Gaussians: position, rotation (w, x, y, z), log-scale, opacity logit, SH0
    colour and landmark-score logit, plus a key flag and a spawning score (marker)
    per Gaussian."""

    def __init__(self) -> None:
        super().__init__()
        self.means = torch.nn.Parameter(torch.zeros(0, 3))
        self.quats = torch.nn.Parameter(torch.zeros(0, 4))
        self.log_scales = torch.nn.Parameter(torch.zeros(0, 3))
        self.opacity_logits = torch.nn.Parameter(torch.zeros(0))
        self.sh0 = torch.nn.Parameter(torch.zeros(0, 3))
        self.score_logits = torch.nn.Parameter(torch.zeros(0))
        self.register_buffer("is_key", torch.zeros(0, dtype=torch.bool))
        self.register_buffer("marker", torch.zeros(0))

    def __len__(self) -> int:
        return self.means.shape[0]

    def add_points(
        self,
        points: np.ndarray,
        colours: np.ndarray,
        scales: np.ndarray,
        scores: np.ndarray,
        is_key: np.ndarray,
        opacity: float,
        score_eps: float = GaussianInitConfig.score_eps,
        initial_score: float | None = None,
    ) -> None:
        """Append isotropic Gaussians: world points [M, 3], colours [M, 3] in [0, 1],
        scales [M] metres, spawning scores [M] in [0, 1] (the markers, and the
        initial learned scores unless ``initial_score`` is given), key flags [M].

        New Parameters replace the old ones: rebuild (or extend) the optimizer.
        """
        m = len(points)
        shapes = {
            "points": (np.shape(points), (m, 3)),
            "colours": (np.shape(colours), (m, 3)),
            "scales": (np.shape(scales), (m,)),
            "scores": (np.shape(scores), (m,)),
            "is_key": (np.shape(is_key), (m,)),
        }
        for name, (got, want) in shapes.items():
            if got != want:
                raise ValueError(f"{name} must have shape {want}, got {got}")
        if m and not np.all(np.asarray(scales) > 0):
            raise ValueError("scales must be > 0 metres")
        f32 = torch.float32
        start = scores if initial_score is None else np.full(m, initial_score)
        score = np.clip(np.asarray(start, np.float64), score_eps, 1 - score_eps)
        new = {
            "means": torch.as_tensor(np.asarray(points), dtype=f32),
            "quats": torch.tensor([1.0, 0.0, 0.0, 0.0]).repeat(m, 1),
            "log_scales": torch.log(torch.as_tensor(np.asarray(scales), dtype=f32))[
                :, None
            ].repeat(1, 3),
            "opacity_logits": torch.full((m,), math.log(opacity / (1 - opacity))),
            "sh0": (torch.as_tensor(np.asarray(colours), dtype=f32) - 0.5) / SH_C0,
            "score_logits": torch.as_tensor(np.log(score / (1 - score)), dtype=f32),
        }
        for name in PARAM_NAMES:
            old = getattr(self, name).detach()
            setattr(self, name, torch.nn.Parameter(torch.cat([old, new[name]])))
        self.is_key = torch.cat([self.is_key, torch.as_tensor(is_key, dtype=bool)])
        self.marker = torch.cat([self.marker, torch.as_tensor(scores, dtype=f32)])

    @classmethod
    def from_tensors(
        cls, is_key: torch.Tensor, marker: torch.Tensor, **params: torch.Tensor
    ) -> GaussianModel:
        """A model from raw (unactivated) parameters named as its fields."""
        if set(params) != set(PARAM_NAMES):
            raise ValueError(
                f"params must be exactly {PARAM_NAMES}, got {sorted(params)}"
            )
        n = len(params["means"])
        model = cls()
        for name in PARAM_NAMES:
            t = torch.as_tensor(params[name], dtype=torch.float32)
            want = getattr(model, name).shape[1:]
            if t.shape[1:] != want or len(t) != n:
                raise ValueError(f"{name} must have shape {(n, *want)}, got {t.shape}")
            setattr(model, name, torch.nn.Parameter(t))
        model.is_key = torch.as_tensor(is_key, dtype=torch.bool).reshape(n)
        model.marker = torch.as_tensor(marker, dtype=torch.float32).reshape(n)
        return model

    def reindex(self, index: torch.Tensor) -> None:
        """Keep, drop or duplicate Gaussians: row i becomes old row ``index[i]``.

        The densification primitive (prune = a subset, clone/split = repeated rows
        that the caller then edits). New Parameters replace the old ones.
        """
        index = torch.as_tensor(index, dtype=torch.int64)
        if index.dim() != 1 or (
            len(index) and not (0 <= int(index.min()) <= int(index.max()) < len(self))
        ):
            raise ValueError(f"index must be a 1-D tensor of rows in [0, {len(self)})")
        for name in PARAM_NAMES:
            setattr(self, name, torch.nn.Parameter(getattr(self, name).detach()[index]))
        self.is_key = self.is_key[index]
        self.marker = self.marker[index]

    def add_frame(
        self,
        rgb: np.ndarray,
        depth: np.ndarray,
        camera: Camera,
        T_wc: np.ndarray,
        score: np.ndarray,
        key_mask: np.ndarray,
        rng: np.random.Generator,
        config: GaussianInitConfig = GaussianInitConfig(),
        spawn_mask: np.ndarray | None = None,
    ) -> tuple[int, int]:
        """Spawn Gaussians from one keyframe; returns (key, other) counts added.

        Every valid-depth pixel of ``key_mask`` becomes a key Gaussian; a random
        ``sample_fraction`` of the other valid pixels become ordinary ones. Colour
        and initial score come from the pixel; ``spawn_mask`` (e.g. rendered alpha
        < 0.5) restricts where anything spawns.
        """
        camera.check_image(rgb, "rgb")
        camera.check_depth(depth)
        for name, arr in (("score", score), ("key_mask", key_mask)) + (
            (("spawn_mask", spawn_mask),) if spawn_mask is not None else ()
        ):
            if np.shape(arr) != (camera.height, camera.width):
                raise ValueError(
                    f"{name} must have shape ({camera.height}, {camera.width}), "
                    f"got {np.shape(arr)}"
                )
        valid = depth > 0
        if spawn_mask is not None:
            valid &= np.asarray(spawn_mask, dtype=bool)
        key = valid & np.asarray(key_mask, dtype=bool)
        others = np.flatnonzero(valid & ~key)
        n_other = round(config.sample_fraction * len(others))
        picked = np.sort(rng.choice(others, size=n_other, replace=False))
        idx = np.concatenate([np.flatnonzero(key), picked])
        v, u = np.divmod(idx, camera.width)
        d = depth.ravel()[idx].astype(np.float64)
        pts_c = camera.backproject(np.stack([u, v], axis=1).astype(np.float64), d)
        footprint = d / math.sqrt(camera.fx * camera.fy)
        n_key = len(idx) - n_other
        represented = np.where(
            np.arange(len(idx)) < n_key, 1.0, 1.0 / config.sample_fraction
        )
        self.add_points(
            transform_points(T_wc, pts_c),
            rgb.reshape(-1, 3)[idx] / 255.0,
            config.scale_factor * footprint * np.sqrt(represented),
            np.asarray(score, np.float64).ravel()[idx],
            np.arange(len(idx)) < n_key,
            config.opacity,
            config.score_eps,
            config.initial_score,
        )
        return n_key, n_other

    def render_inputs(
        self,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Activated (means, quats, scales, opacities, features [N, 4]) for
        :func:`rasterize`; features are colour (3) then landmark score (1)."""
        means = torch.where(self.is_key[:, None], self.means.detach(), self.means)
        colour = (SH_C0 * self.sh0 + 0.5).clamp(min=0.0)
        features = torch.cat([colour, torch.sigmoid(self.score_logits)[:, None]], 1)
        return (
            means,
            self.quats,
            self.log_scales.exp(),
            torch.sigmoid(self.opacity_logits),
            features,
        )

    def render(
        self,
        viewmat: torch.Tensor | np.ndarray,
        camera: Camera,
        backend: Backend = "auto",
    ) -> tuple[dict[str, torch.Tensor], RasterInfo]:
        """Render rgb [H, W, 3], depth, score and alpha (each [H, W, 1])."""
        render, depth, alpha, info = rasterize(
            *self.render_inputs(), viewmat, camera, backend=backend
        )
        out = {"rgb": render[..., :3], "score": render[..., 3:], "depth": depth}
        out["alpha"] = alpha
        return out, info


def nearest_key_gaussians(model: GaussianModel, points: np.ndarray) -> np.ndarray:
    """Row of the key Gaussian nearest to each point [N, 3] (the one spawned there,
    for key points of the same keyframes): how a landmark finds its Gaussian."""
    from scipy.spatial import cKDTree

    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise ValueError(f"points must be a finite [N, 3] array, got {pts.shape}")
    key = np.flatnonzero(model.is_key.numpy())
    if len(key) == 0:
        raise ValueError(
            "the model has no key Gaussians: train it on frames whose "
            "score maps pass key_score_threshold"
        )
    _, nn = cKDTree(model.means.detach().numpy()[key]).query(pts)
    return key[nn]


def learned_scores(model: GaussianModel, points: np.ndarray) -> np.ndarray:
    """Learned landmark score (sigmoid of the score logit, in [0, 1]) of the key
    Gaussian nearest to each point [N, 3]."""
    rows = nearest_key_gaussians(model, points)
    with torch.no_grad():
        return torch.sigmoid(model.score_logits[rows]).numpy().astype(np.float32)
