"""The torch feature extractor: uint8 RGB image -> keypoints, scores, descriptors.

This module is what mapping calls and what :mod:`splatloc_export.onnx_extractor`
exports, so the ONNX query extractor runs exactly this computation.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from splatloc_rt.extract import Features, check_rgb

from .aliked import Aliked
from .keypoints import KeypointConfig, detect


class AlikedExtractor(nn.Module):
    """ALIKED score map, :func:`.keypoints.detect`, and descriptors of the dense map
    at the keypoints (:meth:`.aliked.Aliked.describe`, never the full map)."""

    def __init__(self, net: Aliked, config: KeypointConfig | None = None) -> None:
        super().__init__()
        self.net = net
        self.config = config or KeypointConfig()
        self.eval().requires_grad_(False)

    @classmethod
    def pretrained(
        cls, name: str = "aliked-n16", config: KeypointConfig | None = None
    ) -> AlikedExtractor:
        """Extractor with the verified published weights of ``name``."""
        return cls(Aliked.pretrained(name), config)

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
        enc = self.net.encode(self._float(image))
        xy, scores = detect(self.net.score_map(enc), self.config)
        return xy, scores, self.net.describe(enc, xy)

    @torch.inference_mode()
    def extract(self, image: np.ndarray) -> Features:
        """Numpy convenience: validated uint8 HxWx3 RGB in, :class:`Features` out."""
        check_rgb(image)
        kpts, scores, desc = self(torch.from_numpy(np.ascontiguousarray(image)))
        return Features(kpts.numpy(), scores.numpy(), desc.numpy())
