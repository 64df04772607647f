"""Trainable spatial-keypoint image pathway of the cloud backbone (off by default).

The frozen EfficientNet-Lite tokens locate a grasp point only to ≈ 2 cm on held-out layouts
(docs/training.md, "What did not move closed-loop success"), which is about the size of the
closed-loop grasp misses.  A real VLA fine-tunes its vision tower; at CPU scale we add a small
convolutional stack trained end to end from the raw camera image, followed by a spatial soft-argmax
(Levine et al. 2016; robomimic's `SpatialSoftmax`): K learned feature maps, each reduced to the
expected image coordinate (x, y) ∈ [−1, 1]² of its softmax.  The backbone turns each keypoint into
one context token.  Training adds a random shift of up to `spatial_shift_px` pixels (DrQ-style
replicate pad + crop), the standard regulariser for this kind of encoder; under stage 2 the conv
is frozen but, in training mode, still sees shifted images, so the LoRA adapters train on the
same augmentation.  In eval mode (every checkpoint load) there is no shift.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from policy.config import ModelConfig


def _conv(c_in: int, c_out: int, k: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, k, stride=stride, padding=k // 2, bias=False),
                         nn.GroupNorm(8, c_out), nn.ReLU(inplace=True))


class SpatialSoftArgmax(nn.Module):
    """(B, K, H, W) maps → (B, K, 2) expected (x, y) of each map's softmax, in [−1, 1]."""

    def __init__(self) -> None:
        super().__init__()
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        b, k, h, w = maps.shape
        attn = torch.softmax(maps.flatten(2) / self.log_temperature.exp(), dim=-1).view(b, k, h, w)
        xs = torch.linspace(-1.0, 1.0, w, dtype=maps.dtype, device=maps.device)
        ys = torch.linspace(-1.0, 1.0, h, dtype=maps.dtype, device=maps.device)
        return torch.stack([(attn.sum(2) * xs).sum(-1), (attn.sum(3) * ys).sum(-1)], dim=-1)


class SpatialKeypointNet(nn.Module):
    """uint8 images (B, H, W, 3) → keypoints (B, K, 2).  Stride-4 map at 128² (32×32 cells, each
    ≈ 4 px; the soft-argmax is sub-cell)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        c = cfg.spatial_channels
        self.shift_px = cfg.spatial_shift_px
        self.convs = nn.Sequential(_conv(3, c // 2, 5, 2), _conv(c // 2, c, 3, 1), _conv(c, c, 3, 2),
                                   _conv(c, c, 3, 1))
        self.to_maps = nn.Conv2d(c, cfg.spatial_keypoints, 1)
        self.argmax = SpatialSoftArgmax()

    def _shift(self, x: torch.Tensor) -> torch.Tensor:
        """Random integer shift of each image by up to ±shift_px (replicate padding)."""
        b, _, h, w = x.shape
        p = self.shift_px
        padded = F.pad(x, (p, p, p, p), mode="replicate")
        ox = torch.randint(0, 2 * p + 1, (b,))
        oy = torch.randint(0, 2 * p + 1, (b,))
        rows = (oy[:, None] + torch.arange(h)[None])[:, None, :, None].expand(b, x.shape[1], h, w + 2 * p)
        out = padded.gather(2, rows)
        cols = (ox[:, None] + torch.arange(w)[None])[:, None, None, :].expand(b, x.shape[1], h, w)
        return out.gather(3, cols)

    def forward(self, images_uint8: torch.Tensor) -> torch.Tensor:
        x = images_uint8.permute(0, 3, 1, 2).float() * (1.0 / 127.5) - 1.0
        if self.training and self.shift_px > 0:
            x = self._shift(x)
        return self.argmax(self.to_maps(self.convs(x)))
