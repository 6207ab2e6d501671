"""Alpha-blended Gaussian features: the LangSplat / Feature-3DGS baseline.

Each Gaussian of a trained model (geometry frozen) gets a low-dimensional latent;
a pixel's latent is the alpha blend of the latents along its ray, exactly like
colour, and a fixed linear decoder maps latents back to descriptors. The decoder is
the PCA of the keyframes' ALIKED descriptor maps: a linear autoencoder in place of
LangSplat's small MLP one, trained first and frozen as LangSplat does. The latents
are fitted so that the *renders* match the encoded descriptor maps (L1, Adam, as
LangSplat). A 3D landmark's descriptor is then either the decoded latent of its key
Gaussian (:meth:`AlphaFeatures.at`) or the decoded *rendered* latent at its pixel in
the keyframe that spawned it (:meth:`AlphaFeatures.rendered_at`).

The first is what SplatLoc argues against: alpha blending constrains sums of latents
along rays, not each Gaussian's own latent, so a per-Gaussian feature is a biased
estimate of the descriptor at its centre. The benchmarks measure both
(``--baked-from alpha`` / ``alpha-rendered``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from splatloc_rt.camera import Camera
from splatloc_rt.cli_support import progress as progress_bar
from splatloc_rt.geometry import invert_pose, transform_points

from .imaging import downscaled_camera
from .model import GaussianModel, nearest_key_gaussians
from .raster import Backend, rasterize


@dataclass(frozen=True)
class AlphaFeatureConfig:
    """How per-Gaussian latents are fitted to the keyframes' descriptor maps."""

    dim: int = 16
    """Latent size. LangSplat compresses 512-d CLIP features to 3; 16 keeps 62 % of
    ALIKED-n16's descriptor variance on the room (``explained_variance``)."""
    downscale: int = 4
    """Fit at 1/this resolution (descriptor maps are block means, renormalised): on
    the room (160x120, 330k Gaussians) the 600 steps take about 5 minutes."""
    iterations: int = 600
    """Adam steps, one keyframe view each (10 passes over 60 keyframes)."""
    lr: float = 0.01
    """Adam learning rate of the latents."""
    pca_samples: int = 200_000
    """Descriptor-map pixels the PCA decoder is computed from."""
    backend: Backend = "auto"
    """Rasterizer backend."""
    seed: int = 0
    """Seed of the PCA sample and the view order."""

    def __post_init__(self) -> None:
        for name in ("dim", "downscale", "iterations", "pca_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")


@dataclass(frozen=True)
class AlphaFeatures:
    """Fitted latents and their decoder."""

    latent: np.ndarray
    """[N, dim] float32 latent per Gaussian, in the model's row order."""
    mean: np.ndarray
    """[D] float32 mean descriptor (the decoder's offset)."""
    basis: np.ndarray
    """[dim, D] float32 orthonormal rows (the decoder)."""
    explained_variance: float
    """Fraction of the descriptor maps' variance the basis keeps."""
    history: tuple[float, ...] = ()
    """Mean L1 of the latent renders per pass over the views."""
    render_cosine: float = float("nan")
    """Mean cosine between decoded renders and the target descriptors, over the
    views' pixels after fitting: how well the blend reproduces the maps."""
    downscale: int = 1
    """The resolution divisor the latents were fitted at (renders use it too)."""

    def decode(self, latent: np.ndarray) -> np.ndarray:
        """Unit descriptors [M, D] of latents [M, dim]."""
        d = self.mean + np.asarray(latent, np.float32) @ self.basis
        return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)

    def at(self, model: GaussianModel, points: np.ndarray) -> np.ndarray:
        """Descriptors [M, D] of points [M, 3]: the decoded latent of the nearest key
        Gaussian, as a landmark map of this kind would store them."""
        if len(model) != len(self.latent):
            raise ValueError(
                f"the model has {len(model)} Gaussians but the features "
                f"{len(self.latent)}: fit them on this model"
            )
        return self.decode(self.latent[nearest_key_gaussians(model, points)])

    def rendered_at(
        self,
        model: GaussianModel,
        points: np.ndarray,
        view: np.ndarray,
        T_wc: np.ndarray,
        camera: Camera,
        backend: Backend = "auto",
    ) -> np.ndarray:
        """Descriptors [M, D] of points [M, 3] read from rendered latent maps: point
        i is projected into pose ``T_wc[view[i]]`` (its spawning keyframe) and the
        blended latent there is sampled bilinearly — how a rendered feature map is
        queried. ``camera`` is the full-resolution one; points outside their view
        fall back to :meth:`at`."""
        pts = np.asarray(points, np.float64)
        view = np.asarray(view, np.int64)
        if view.shape != (len(pts),) or (
            len(view) and not 0 <= view.min() <= view.max() < len(T_wc)
        ):
            raise ValueError(f"view must be [{len(pts)}] indices into T_wc")
        cam = downscaled_camera(camera, self.downscale)
        out = self.at(model, pts)
        means, quats, scales, opacities, _ = (t.detach() for t in model.render_inputs())
        latent = torch.from_numpy(self.latent)
        for k in np.unique(view):
            sel = np.flatnonzero(view == k)
            cw = invert_pose(np.asarray(T_wc[k], np.float64))
            uv, z = cam.project(transform_points(cw, pts[sel]))
            inside = (
                (z > 0)
                & (uv[:, 0] >= 0)
                & (uv[:, 1] >= 0)
                & (uv[:, 0] <= cam.width - 1)
                & (uv[:, 1] <= cam.height - 1)
            )
            if not inside.any():
                continue
            with torch.no_grad():
                img, _, _, _ = rasterize(
                    means,
                    quats,
                    scales,
                    opacities,
                    latent,
                    cw.astype(np.float32),
                    cam,
                    backend,
                )
            out[sel[inside]] = self.decode(_bilinear(img.numpy(), uv[inside]))
        return out


def pca_decoder(
    descriptors: np.ndarray, dim: int
) -> tuple[np.ndarray, np.ndarray, float]:
    """(mean [D], basis [dim, D], explained variance fraction) of descriptors
    [M, D]: the linear autoencoder whose encoder is ``(d - mean) @ basis.T``."""
    x = np.asarray(descriptors, np.float64)
    if x.ndim != 2 or len(x) < 2 or not np.all(np.isfinite(x)):
        raise ValueError(f"descriptors must be a finite [M>=2, D] array, got {x.shape}")
    if not 1 <= dim <= x.shape[1]:
        raise ValueError(f"dim must be in [1, {x.shape[1]}], got {dim}")
    mean = x.mean(0)
    evals, evecs = np.linalg.eigh(np.cov(x - mean, rowvar=False))
    top = np.argsort(evals)[::-1][:dim]
    kept = float(evals[top].sum() / max(evals.sum(), 1e-30))
    return mean.astype(np.float32), evecs[:, top].T.astype(np.float32), kept


def fit_alpha_features(
    model: GaussianModel,
    camera: Camera,
    views: Sequence[tuple[np.ndarray, np.ndarray]],
    config: AlphaFeatureConfig = AlphaFeatureConfig(),
    *,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> AlphaFeatures:
    """Fit a latent per Gaussian of ``model`` (its geometry untouched) so that the
    alpha-blended latents render the encoded descriptor maps of ``views``.

    ``views`` are (descriptor map [h, w, D] float, T_wc 4x4) pairs; ``camera`` is
    the camera of those maps (already downscaled by the caller).
    """
    if len(model) == 0:
        raise ValueError("the model has no Gaussians: train it first")
    if len(views) == 0:
        raise ValueError("views is empty: pass (descriptor map, T_wc) pairs")
    for i, (d, _) in enumerate(views):
        if np.ndim(d) != 3 or np.shape(d)[:2] != (camera.height, camera.width):
            raise ValueError(
                f"views[{i}] descriptor map must be [{camera.height}, "
                f"{camera.width}, D] like the camera, got {np.shape(d)}"
            )
    cfg = config
    rng = np.random.default_rng(cfg.seed)
    flat = [np.asarray(d, np.float32).reshape(-1, np.shape(d)[2]) for d, _ in views]
    offsets = np.cumsum([0] + [len(f) for f in flat])
    pick = rng.integers(0, offsets[-1], cfg.pca_samples)  # rows of all maps stacked
    view = np.searchsorted(offsets, pick, side="right") - 1
    sample = np.empty((len(pick), flat[0].shape[1]), np.float32)
    for k in np.unique(view):  # gathered per map: no copy of all the maps
        sample[view == k] = flat[k][pick[view == k] - offsets[k]]
    mean, basis, kept = pca_decoder(sample, cfg.dim)
    log(f"alpha features: PCA {basis.shape[1]} -> {cfg.dim} keeps {100 * kept:.1f} %")
    targets = [
        torch.from_numpy(
            ((f - mean) @ basis.T).reshape(camera.height, camera.width, -1)
        )
        for f in flat
    ]
    viewmats = [
        torch.from_numpy(invert_pose(np.asarray(T, np.float64)).astype(np.float32))
        for _, T in views
    ]
    with torch.no_grad():
        means, quats, scales, opacities, _ = (t.detach() for t in model.render_inputs())
    latent = torch.zeros(len(model), cfg.dim, requires_grad=True)
    opt = torch.optim.Adam([latent], lr=cfg.lr)
    order = np.concatenate(
        [rng.permutation(len(views)) for _ in range(-(-cfg.iterations // len(views)))]
    )

    def render(i: int) -> torch.Tensor:
        out, _, _, _ = rasterize(
            means, quats, scales, opacities, latent, viewmats[i], camera, cfg.backend
        )
        return out

    history, window = [], []
    for it in progress_bar(
        range(cfg.iterations), disable=not progress, desc="alpha features", unit="it"
    ):
        i = int(order[it])
        loss = (render(i) - targets[i]).abs().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        window.append(float(loss.detach()))
        if len(window) == len(views) or it == cfg.iterations - 1:
            history.append(float(np.mean(window)))
            window = []
    feats = AlphaFeatures(
        latent=latent.detach().numpy().copy(),
        mean=mean,
        basis=basis,
        explained_variance=kept,
        history=tuple(history),
        downscale=cfg.downscale,
    )
    with torch.no_grad():
        cos = [
            _mean_cosine(feats.decode(render(i).reshape(-1, cfg.dim).numpy()), flat[i])
            for i in range(len(views))
        ]
    log(
        f"alpha features: L1 {history[0]:.4f} -> {history[-1]:.4f}, decoded renders "
        f"vs maps cosine {np.mean(cos):.3f}"
    )
    return dataclasses.replace(feats, render_cosine=float(np.mean(cos)))


def _bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Rows of ``img`` [H, W, C] sampled at pixel positions ``uv`` [M, 2] inside it
    (integer pixel centres)."""
    h, w = img.shape[:2]
    x0 = np.clip(np.floor(uv[:, 0]).astype(np.int64), 0, w - 2)
    y0 = np.clip(np.floor(uv[:, 1]).astype(np.int64), 0, h - 2)
    fx = (uv[:, 0] - x0)[:, None]
    fy = (uv[:, 1] - y0)[:, None]
    top = img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx
    bottom = img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


def _mean_cosine(a: np.ndarray, b: np.ndarray) -> float:
    bn = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-12)
    return float(np.mean(np.sum(a * bn, axis=1)))
