"""ALIKED (Zhao et al., 2023) dense network, in plain torch.

Only the dense part is implemented: the L2-normalised full-resolution descriptor map
and the sigmoid score map. The SDDH sparse head is not used: its descriptors live in a
different space from the dense map that the 3D field distils (0 correct matches between
the two, ``research/features.md``), so keypoint descriptors are sampled from the dense
map (:mod:`.keypoints`). The deformable convolution is written with ``grid_sample``,
so neither torchvision nor an ONNX ``DeformConv`` op is needed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from .keypoints import bilinear, bilinear_sample
from .weights import load_pretrained

PAD_MULTIPLE = 32
"""Input sides are padded (replicate, split evenly) to a multiple of this: the encoder
downsamples by 32."""

UNUSED_PREFIXES = ("desc_head.",)
"""State-dict entries of the unused SDDH head; every other entry must load."""


@dataclass(frozen=True)
class AlikedWidths:
    """Channel widths of one ALIKED variant."""

    c1: int
    """Full-resolution block width."""
    c2: int
    """1/2-resolution block width."""
    c3: int
    """1/8-resolution (deformable) block width."""
    c4: int
    """1/32-resolution (deformable) block width."""
    dim: int
    """Descriptor dimension; each of the 4 scales contributes dim/4 channels."""


VARIANTS = {
    "aliked-t16": AlikedWidths(8, 16, 32, 64, 64),
    "aliked-n16": AlikedWidths(16, 32, 64, 128, 128),
}
"""Supported variants, keyed like :data:`.weights.WEIGHTS`."""


class DeformConv3x3(nn.Module):
    """3x3 deformable convolution (stride 1, padding 1, no modulation mask).

    Same maths as ``torchvision.ops.deform_conv2d`` with the offsets predicted by
    ``offset_conv``: tap ``k`` reads the input bilinearly (zeros outside) at
    ``(y + i - 1 + dy_k, x + j - 1 + dx_k)``; offsets are clamped to a quarter of the
    larger map side, as in ALIKED. All nine taps are sampled with one ``grid_sample``
    and summed with a 1x1 convolution of the reshaped weight.
    """

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.offset_conv = nn.Conv2d(c_in, 18, 3, padding=1, bias=True)
        self.regular_conv = nn.Conv2d(c_in, c_out, 3, padding=1, bias=False)
        taps = torch.arange(3, dtype=torch.float32) - 1.0
        self.register_buffer("tap_y", taps.repeat_interleave(3), persistent=False)
        self.register_buffer("tap_x", taps.repeat(3), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        limit = max(h, w) / 4.0
        offset = self.offset_conv(x).clamp(-limit, limit).view(b, 9, 2, h, w)
        ys = torch.arange(h, dtype=x.dtype, device=x.device).view(1, 1, h, 1)
        xs = torch.arange(w, dtype=x.dtype, device=x.device).view(1, 1, 1, w)
        py = ys + self.tap_y.view(1, 9, 1, 1) + offset[:, :, 0]  # [B, 9, H, W]
        px = xs + self.tap_x.view(1, 9, 1, 1) + offset[:, :, 1]
        # Pixel index -> grid_sample's [-1, 1] (align_corners=False: valid at any size).
        grid = torch.stack(((2 * px + 1) / w - 1, (2 * py + 1) / h - 1), dim=-1)
        taps = F.grid_sample(
            x,
            grid.view(b, 9 * h, w, 2),
            mode="bilinear",
            padding_mode="zeros",
            align_corners=False,
        )  # [B, C, 9H, W]
        weight = self.regular_conv.weight
        return F.conv2d(
            taps.view(b, c * 9, h, w), weight.reshape(len(weight), -1, 1, 1)
        )


def _conv3x3(c_in: int, c_out: int, deform: bool) -> nn.Module:
    return (
        DeformConv3x3(c_in, c_out)
        if deform
        else nn.Conv2d(c_in, c_out, 3, 1, 1, bias=False)
    )


class ConvBlock(nn.Module):
    """Two conv-BN-SELU stages (the full-resolution block)."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv1 = _conv3x3(c_in, c_out, False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = _conv3x3(c_out, c_out, False)
        self.bn2 = nn.BatchNorm2d(c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.selu(self.bn1(self.conv1(x)))
        return F.selu(self.bn2(self.conv2(x)))


class ResBlock(nn.Module):
    """Residual block with a 1x1 projection shortcut; deformable convs when asked."""

    def __init__(self, c_in: int, c_out: int, deform: bool) -> None:
        super().__init__()
        self.conv1 = _conv3x3(c_in, c_out, deform)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = _conv3x3(c_out, c_out, deform)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.downsample = nn.Conv2d(c_in, c_out, 1, bias=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.selu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return F.selu(y + self.downsample(x))


class Aliked(nn.Module):
    """ALIKED encoder, multi-scale aggregation and score head.

    ``forward`` takes float RGB in [0, 1], shape [B, 3, H, W] of any size, and returns
    the descriptor map [B, dim, H, W] (unit L2 norm per pixel) and the score map
    [B, 1, H, W] in (0, 1).
    """

    def __init__(self, name: str = "aliked-n16") -> None:
        super().__init__()
        if name not in VARIANTS:
            raise ValueError(f"name must be one of {sorted(VARIANTS)}, got {name!r}")
        self.name = name
        v = VARIANTS[name]
        self.dim = v.dim
        self.block1 = ConvBlock(3, v.c1)
        self.block2 = ResBlock(v.c1, v.c2, deform=False)
        self.block3 = ResBlock(v.c2, v.c3, deform=True)
        self.block4 = ResBlock(v.c3, v.c4, deform=True)
        q = v.dim // 4
        self.conv1 = nn.Conv2d(v.c1, q, 1, bias=False)
        self.conv2 = nn.Conv2d(v.c2, q, 1, bias=False)
        self.conv3 = nn.Conv2d(v.c3, q, 1, bias=False)
        self.conv4 = nn.Conv2d(v.c4, q, 1, bias=False)
        self.score_head = nn.Sequential(
            nn.Conv2d(v.dim, 8, 1, bias=False),
            nn.SELU(),
            nn.Conv2d(8, 4, 3, 1, 1, bias=False),
            nn.SELU(),
            nn.Conv2d(4, 4, 3, 1, 1, bias=False),
            nn.SELU(),
            nn.Conv2d(4, 1, 3, 1, 1, bias=False),
        )

    @classmethod
    def pretrained(cls, name: str = "aliked-n16", **weights_kwargs) -> Aliked:
        """The network with the verified published weights, in eval mode.

        Every entry of the state dict except the SDDH head (:data:`UNUSED_PREFIXES`)
        must match a parameter or buffer, and every parameter and buffer must be
        loaded (strict load). ``weights_kwargs`` go to :func:`.weights.weights_path`.
        """
        return load_pretrained(cls(name), UNUSED_PREFIXES, **weights_kwargs)

    def encode(self, image: torch.Tensor) -> Encoded:
        """Encoder and per-scale projections of float RGB [B, 3, H, W] in [0, 1]."""
        x, frame = pad_to_multiple(image)
        x1 = self.block1(x)
        x2 = self.block2(F.avg_pool2d(x1, 2))
        x3 = self.block3(F.avg_pool2d(x2, 4))
        x4 = self.block4(F.avg_pool2d(x3, 4))
        convs = (self.conv1, self.conv2, self.conv3, self.conv4)
        maps = tuple(
            F.selu(c(xi)) for c, xi in zip(convs, (x1, x2, x3, x4), strict=True)
        )
        return Encoded(maps, frame)

    def score_map(self, enc: Encoded) -> torch.Tensor:
        """Score map [B, 1, H, W] in (0, 1).

        The head's first layer is a 1x1 conv of the concatenated scales; being linear,
        it commutes with the bilinear upsampling, so each scale is projected to 8
        channels before it is upsampled (same maths, 1/4 of the full-size traffic).
        """
        weight, q = self.score_head[0].weight, self.dim // 4
        full = enc.maps[0].shape[-2:]
        x = F.conv2d(enc.maps[0], weight[:, :q])
        for i, m in enumerate(enc.maps[1:], start=1):
            x = x + _upsample(F.conv2d(m, weight[:, i * q : (i + 1) * q]), full)
        return enc.frame.crop(torch.sigmoid(self.score_head[1:](x)))

    def descriptor_map(self, enc: Encoded) -> torch.Tensor:
        """Dense descriptor map [B, dim, H, W], unit L2 norm per pixel."""
        full = enc.maps[0].shape[-2:]
        maps = [enc.maps[0], *(_upsample(m, full) for m in enc.maps[1:])]
        return enc.frame.crop(F.normalize(torch.cat(maps, dim=1), p=2.0, dim=1))

    def describe(self, enc: Encoded, xy: torch.Tensor) -> torch.Tensor:
        """Descriptors [N, dim] at points ``xy`` [N, 2] of image 0: equal to
        bilinear sampling of :meth:`descriptor_map` followed by re-normalisation,
        but computed at the 4 pixels around each point only, never at full size.
        """
        full_h, full_w = enc.maps[0].shape[-2:]

        def at_pixels(yi: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
            yi, xi = yi + enc.frame.top, xi + enc.frame.left
            first = enc.maps[0].reshape(self.dim // 4, -1)  # batch 1
            parts = [first.index_select(1, yi * full_w + xi).t()]
            for m in enc.maps[1:]:
                h, w = m.shape[-2:]
                # align_corners=True upsampling reads source pixel p * (n-1)/(N-1).
                src = torch.stack(
                    (xi * ((w - 1) / (full_w - 1)), yi * ((h - 1) / (full_h - 1))),
                    dim=1,
                )
                parts.append(bilinear_sample(m, src.to(m.dtype)))
            return F.normalize(torch.cat(parts, dim=1), p=2.0, dim=1)

        d = bilinear(at_pixels, xy, enc.frame.height, enc.frame.width)
        return F.normalize(d, p=2.0, dim=1)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Dense maps of float RGB [B, 3, H, W] in [0, 1]: descriptors
        [B, dim, H, W] and scores [B, 1, H, W]."""
        enc = self.encode(image)
        return self.descriptor_map(enc), self.score_map(enc)


class Frame(NamedTuple):
    """Where an image lies in its padded copy (:func:`pad_to_multiple`)."""

    top: int
    """Padding rows above the image."""
    left: int
    """Padding columns left of the image."""
    height: int
    """Image height."""
    width: int
    """Image width."""

    def crop(self, x: torch.Tensor) -> torch.Tensor:
        """The image's part of a full-resolution padded map."""
        return x[
            ..., self.top : self.top + self.height, self.left : self.left + self.width
        ]


def pad_to_multiple(image: torch.Tensor) -> tuple[torch.Tensor, Frame]:
    """``image`` [B, C, H, W] replicate-padded to sides that are multiples of
    :data:`PAD_MULTIPLE`, the padding split evenly, and where the image lies."""
    h, w = image.shape[-2:]
    pad_h, pad_w = (-h) % PAD_MULTIPLE, (-w) % PAD_MULTIPLE
    top, left = pad_h // 2, pad_w // 2
    # Unconditional pad (zero-size when aligned): keeps an exported graph free of
    # shape-dependent branches.
    x = F.pad(image, (left, pad_w - left, top, pad_h - top), mode="replicate")
    return x, Frame(top, left, int(h), int(w))


class Encoded(NamedTuple):
    """Per-scale projected maps of the padded image, and where the image lies in it."""

    maps: tuple[torch.Tensor, ...]
    """[B, dim/4, H/s, W/s] for s = 1, 2, 8, 32 (padded size)."""
    frame: Frame
    """Where the image lies in the padded maps."""


def _upsample(x: torch.Tensor, size) -> torch.Tensor:
    return F.interpolate(x, size=size, mode="bilinear", align_corners=True)
