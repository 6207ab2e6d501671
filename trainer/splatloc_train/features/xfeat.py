"""XFeat (Potje et al., CVPR 2024) dense network, in plain torch.

A CPU-first extractor: every layer but the first block runs at 1/4 resolution or
coarser, and the descriptors are a 64-d map at 1/8 resolution, so a 640x480 frame
costs a fraction of ALIKED's full-resolution layers. The module offers the same
dense interface as :class:`.aliked.Aliked` (``encode``, ``score_map``,
``descriptor_map``, ``describe``), so mapping, fusion and the exported query graph
treat both families alike.

The maths follows the published model: the image's grey mean, instance-normalised;
the keypoint head reads 8x8 pixel cells (65 logits: 64 positions and a dustbin) and
a reliability head at 1/8 resolution multiplies the keypoint probability; the
descriptors are the L2-normalised 1/8 map, read bicubically at a point and
re-normalised, with XFeat's coordinate convention (``x / (W - 1)`` into
``grid_sample`` with ``align_corners=False``). Two deliberate differences:

- the image is padded (replicate, split evenly) to a multiple of 32 instead of being
  resized to it, so keypoints need no rescaling (no change at 640x480);
- the score map is the keypoint probability times the reliability upsampled
  bilinearly at every pixel, and the shared :func:`.keypoints.detect` runs NMS on
  that product (XFeat runs NMS on the probability and ranks by the product).

The fine-matcher MLP of the weights file (XFeat*'s semi-dense refinement) is not
used.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from .aliked import Frame, pad_to_multiple
from .weights import load_pretrained

DIM = 64
"""Descriptor dimension."""
CELL = 8
"""The keypoint head's cell side and the descriptor map's stride (pixels)."""
UNUSED_PREFIXES = ("fine_matcher.",)
"""State-dict entries of the unused fine matcher; every other entry must load."""


class ConvBnRelu(nn.Module):
    """Conv (no bias) -> BatchNorm without affine -> ReLU: XFeat's basic layer."""

    def __init__(
        self, c_in: int, c_out: int, kernel: int = 3, stride: int = 1, padding: int = 1
    ) -> None:
        super().__init__()
        self.layer = nn.Sequential(
            nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=padding, bias=False),
            nn.BatchNorm2d(c_out, affine=False),
            nn.ReLU(inplace=True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layer(x)


def _pointwise(c_in: int, c_out: int) -> ConvBnRelu:
    return ConvBnRelu(c_in, c_out, kernel=1, padding=0)


class XFeatEncoded(NamedTuple):
    """The network's maps of the padded image, and where the image lies in it."""

    descriptors: torch.Tensor
    """[1, 64, Hp/8, Wp/8], unit L2 norm per cell."""
    logits: torch.Tensor
    """[1, 65, Hp/8, Wp/8] keypoint logits (64 cell positions and a dustbin)."""
    reliability: torch.Tensor
    """[1, 1, Hp/8, Wp/8] in (0, 1)."""
    frame: Frame
    """Where the image lies in the padded maps."""


class XFeat(nn.Module):
    """The XFeat backbone and its keypoint and reliability heads."""

    def __init__(self, name: str = "xfeat") -> None:
        super().__init__()
        if name != "xfeat":
            raise ValueError(f"name must be 'xfeat', got {name!r}")
        self.name = name
        self.dim = DIM
        self.norm = nn.InstanceNorm2d(1)
        self.skip1 = nn.Sequential(nn.AvgPool2d(4, stride=4), nn.Conv2d(1, 24, 1))
        self.block1 = nn.Sequential(
            ConvBnRelu(1, 4),
            ConvBnRelu(4, 8, stride=2),
            ConvBnRelu(8, 8),
            ConvBnRelu(8, 24, stride=2),
        )
        self.block2 = nn.Sequential(ConvBnRelu(24, 24), ConvBnRelu(24, 24))
        self.block3 = nn.Sequential(
            ConvBnRelu(24, 64, stride=2), ConvBnRelu(64, 64), _pointwise(64, 64)
        )
        self.block4 = nn.Sequential(
            ConvBnRelu(64, 64, stride=2), ConvBnRelu(64, 64), ConvBnRelu(64, 64)
        )
        self.block5 = nn.Sequential(
            ConvBnRelu(64, 128, stride=2),
            ConvBnRelu(128, 128),
            ConvBnRelu(128, 128),
            _pointwise(128, 64),
        )
        self.block_fusion = nn.Sequential(
            ConvBnRelu(64, 64), ConvBnRelu(64, 64), nn.Conv2d(64, 64, 1)
        )
        self.heatmap_head = nn.Sequential(
            _pointwise(64, 64), _pointwise(64, 64), nn.Conv2d(64, 1, 1), nn.Sigmoid()
        )
        self.keypoint_head = nn.Sequential(
            _pointwise(CELL * CELL, 64),
            _pointwise(64, 64),
            _pointwise(64, 64),
            nn.Conv2d(64, CELL * CELL + 1, 1),
        )

    @classmethod
    def pretrained(cls, name: str = "xfeat", **weights_kwargs) -> XFeat:
        """The network with the verified published weights, in eval mode (strict
        load of every entry except :data:`UNUSED_PREFIXES`)."""
        return load_pretrained(cls(name), UNUSED_PREFIXES, **weights_kwargs)

    def encode(self, image: torch.Tensor) -> XFeatEncoded:
        """Maps of float RGB [1, 3, H, W] in [0, 1]."""
        x, frame = pad_to_multiple(image)
        # The published model reads 0-255 values; instance norm removes the scale
        # but not its epsilon, so keep the scale.
        x = self.norm(x.mean(dim=1, keepdim=True) * 255.0)
        x1 = self.block1(x)
        x2 = self.block2(x1 + self.skip1(x))
        x3 = self.block3(x2)
        x4 = self.block4(x3)
        x5 = self.block5(x4)
        size = x3.shape[-2:]
        x4 = F.interpolate(x4, size=size, mode="bilinear", align_corners=False)
        x5 = F.interpolate(x5, size=size, mode="bilinear", align_corners=False)
        feats = self.block_fusion(x3 + x4 + x5)
        logits = self.keypoint_head(_cells(x))
        return XFeatEncoded(
            F.normalize(feats, p=2.0, dim=1), logits, self.heatmap_head(feats), frame
        )

    def score_map(self, enc: XFeatEncoded) -> torch.Tensor:
        """Score map [1, 1, H, W] in [0, 1): keypoint probability x reliability."""
        prob = F.pixel_shuffle(torch.softmax(enc.logits, dim=1)[:, :-1], CELL)
        rel = F.interpolate(
            enc.reliability, size=prob.shape[-2:], mode="bilinear", align_corners=False
        )
        return enc.frame.crop(prob * rel)

    def describe(self, enc: XFeatEncoded, xy: torch.Tensor) -> torch.Tensor:
        """Descriptors [N, 64] at image points ``xy`` [N, 2]: bicubic reads of the
        1/8 map, re-normalised."""
        hp, wp = enc.descriptors.shape[-2] * CELL, enc.descriptors.shape[-1] * CELL
        offset = torch.tensor([enc.frame.left, enc.frame.top], dtype=xy.dtype)
        scale = torch.tensor([2.0 / (wp - 1), 2.0 / (hp - 1)], dtype=xy.dtype)
        grid = ((xy + offset) * scale - 1.0).reshape(1, 1, -1, 2)
        d = F.grid_sample(
            enc.descriptors, grid, mode="bicubic", align_corners=False
        )  # [1, 64, 1, N]
        return F.normalize(d.reshape(DIM, -1).t(), p=2.0, dim=1)

    def descriptor_map(self, enc: XFeatEncoded) -> torch.Tensor:
        """Dense descriptor map [1, 64, H, W]: :meth:`describe` at every pixel."""
        h, w = enc.frame.height, enc.frame.width
        ys, xs = torch.meshgrid(
            torch.arange(h, dtype=torch.float32),
            torch.arange(w, dtype=torch.float32),
            indexing="ij",
        )
        d = self.describe(enc, torch.stack((xs, ys), dim=-1).reshape(-1, 2))
        return d.t().reshape(1, DIM, h, w)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Dense maps of float RGB [1, 3, H, W] in [0, 1]: descriptors
        [1, 64, H, W] and scores [1, 1, H, W]."""
        enc = self.encode(image)
        return self.descriptor_map(enc), self.score_map(enc)


def _cells(x: torch.Tensor) -> torch.Tensor:
    """[B, 1, H, W] -> [B, 64, H/8, W/8]: channel ``8 i + j`` holds pixel (i, j) of
    each 8x8 cell (the inverse of ``pixel_shuffle``)."""
    return F.pixel_unshuffle(x, CELL)
