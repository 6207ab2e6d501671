"""The torch feature extractor: uint8 RGB image -> keypoints, scores, descriptors.

This module is what mapping calls and what :mod:`splatloc_export.onnx_extractor`
exports, so the ONNX query extractor runs exactly this computation.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from splatloc_rt.extract import Features, check_rgb

from .keypoints import KeypointConfig, detect
from .networks import pretrained

SCALES = (1.0, 0.5, 0.25)
"""Pyramid levels an extractor may use: the image and its 2x2 / 4x4 area averages."""


class TorchExtractor(nn.Module):
    """A network's score map (ALIKED or XFeat, :mod:`.networks`),
    :func:`.keypoints.detect`, and descriptors of the dense map at the keypoints
    (the network's ``describe``, never the full map).

    With ``scales=(1.0, 0.5)`` the image is also processed at half resolution
    (``round(K * s)`` keypoints per level, coordinates mapped back to the full image,
    all sorted by score). ALIKED is not scale invariant: a query 2x closer to a wall
    than the mapping views sees its texture 2x larger, and on the room scene the
    half-resolution level finds 3-10x more correct matches for such close-ups.
    """

    def __init__(
        self,
        net: nn.Module,
        config: KeypointConfig | None = None,
        scales: tuple[float, ...] = (1.0,),
    ) -> None:
        super().__init__()
        self.net = net
        self.config = config or KeypointConfig()
        bad = [s for s in scales if s not in SCALES]
        if not scales or bad or len(set(scales)) != len(scales):
            raise ValueError(
                f"scales must be distinct values of {SCALES}, got {scales}"
            )
        self.scales = tuple(float(s) for s in scales)
        self.eval().requires_grad_(False)

    @classmethod
    def pretrained(
        cls,
        name: str = "aliked-n16",
        config: KeypointConfig | None = None,
        scales: tuple[float, ...] = (1.0,),
    ) -> TorchExtractor:
        """Extractor with the verified published weights of network ``name``."""
        return cls(pretrained(name), config, scales)

    @property
    def max_keypoints(self) -> int:
        """Keypoints returned at most, over all pyramid levels."""
        return sum(max(1, round(self.config.max_keypoints * s)) for s in self.scales)

    @property
    def dim(self) -> int:
        """Descriptor dimension."""
        return self.net.dim

    def dense(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Dense maps of a uint8 [H, W, 3] RGB tensor: descriptors [1, D, H, W] (unit
        norm) and scores [1, 1, H, W]."""
        return self.net(self._float(image))

    @staticmethod
    def _float(image: torch.Tensor) -> torch.Tensor:
        return image.permute(2, 0, 1)[None].to(torch.float32) / 255.0

    def forward(
        self, image: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """uint8 [H, W, 3] RGB -> keypoints [N, 2], scores [N], descriptors [N, D]."""
        return self._sparse(self._float(image))

    def dense_and_sparse(self, image: torch.Tensor):
        """Dense maps (descriptors [1, D, H, W], scores [1, 1, H, W]) and the sparse
        :meth:`forward` output of one uint8 [H, W, 3] image, sharing the
        full-resolution encoding (mapping needs both per keyframe)."""
        x = self._float(image)
        enc = self.net.encode(x)
        score = self.net.score_map(enc)
        return self.net.descriptor_map(enc), score, self._sparse(x, enc, score)

    def _sparse(self, x, enc_full=None, score_full=None):
        parts = []
        for s in self.scales:
            k = round(1.0 / s)
            if k == 1 and enc_full is not None:
                enc, score = enc_full, score_full
            else:
                enc = self.net.encode(F.avg_pool2d(x, k) if k > 1 else x)
                score = self.net.score_map(enc)
            n = max(1, round(self.config.max_keypoints * s))
            xy, sc = detect(score, replace(self.config, max_keypoints=n))
            desc = self.net.describe(enc, xy)
            parts.append(((xy + 0.5) * k - 0.5 if k > 1 else xy, sc, desc))
        if len(parts) == 1:
            return parts[0]
        xy = torch.cat([p[0] for p in parts])
        scores = torch.cat([p[1] for p in parts])
        desc = torch.cat([p[2] for p in parts])
        order = torch.argsort(scores, descending=True)
        return xy[order], scores[order], desc[order]

    @torch.inference_mode()
    def extract(self, image: np.ndarray) -> Features:
        """Numpy convenience: validated uint8 HxWx3 RGB in, :class:`Features` out."""
        check_rgb(image)
        kpts, scores, desc = self(torch.from_numpy(np.ascontiguousarray(image)))
        return Features(kpts.numpy(), scores.numpy(), desc.numpy())
