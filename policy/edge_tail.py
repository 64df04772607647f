"""A trainable tail of the frozen edge encoder (ModelConfig.edge_tail_blocks).

The frozen EfficientNet-Lite trunk localises the cube only to ≈ 2.5 cm (docs/training.md), the
size of the closed-loop misses; a real VLA fine-tunes its vision tower.  Fine-tuning the whole
trunk on this CPU would mean encoding every training frame at every step.  The stride-32 stages
are different: they run on the 8 × 8 stride-16 map, which the feature cache already stores
(`--map16`), so a copy of those blocks can run with the head, and the edge runs the frozen trunk
to stride 16 as before, then this copy.

`EdgeTail` holds a copy of the encoder's blocks after its last stride-16 stage, initialised from
the pretrained weights (BatchNorm folded into the convolutions, as the frozen trunk runs them), and
maps the z_t columns of edge_feature "map16" (per camera the (h·w, C) tokens of the stride-16 map,
flattened) to the same layout of the stride-32 map, which is what z_t holds under "map".  Only its
last `trainable_blocks` blocks train: a block's backward costs several times its forward on this
CPU (the depthwise convolutions' weight gradients), 1.2 s per step for all five of Lite0's at batch
64 × 2 cameras against 0.36 s for the last alone, with the frozen four's forward (one torch thread;
bench/bench_edge_tail.py).
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from policy.efficientnet_lite import load_efficientnet_lite
from policy.errors import ConfigError

MAP16_STRIDE = 16
MAP32_STRIDE = 32


class EdgeTail(nn.Module):
    """Trainable copy of `variant`'s stride-32 stages: z_t "map16" columns → z_t "map" columns."""

    def __init__(self, variant: str, n_cameras: int, image_size_px: int, trainable_blocks: int) -> None:
        super().__init__()
        encoder = load_efficientnet_lite(variant)  # frozen, BatchNorm folded
        start = encoder._stride_ends[MAP16_STRIDE][0]
        end = encoder._stride_ends[MAP32_STRIDE][0]
        if not 1 <= trainable_blocks <= end - start:
            raise ConfigError(f"edge_tail_blocks={trainable_blocks}: EfficientNet-{variant} has {end - start} "
                              f"blocks after its stride-16 map; valid: 1..{end - start}")
        self.blocks = nn.ModuleList(copy.deepcopy(b) for b in encoder._blocks[start:end])
        self.n_frozen = len(self.blocks) - trainable_blocks
        for i, block in enumerate(self.blocks):
            for p in block.parameters():
                p.requires_grad_(i >= self.n_frozen)
        self.n_cameras = n_cameras
        self.in_channels = encoder.stride_channels(MAP16_STRIDE)
        self.out_channels = encoder.stride_channels(MAP32_STRIDE)
        self.in_side = image_size_px // MAP16_STRIDE
        self.out_side = image_size_px // MAP32_STRIDE

    @property
    def in_features(self) -> int:
        """z_t columns it reads: the cameras' flattened stride-16 maps."""
        return self.n_cameras * self.in_side ** 2 * self.in_channels

    @property
    def out_features(self) -> int:
        """z_t columns it gives: the cameras' flattened stride-32 maps."""
        return self.n_cameras * self.out_side ** 2 * self.out_channels

    def forward(self, z16: torch.Tensor) -> torch.Tensor:
        """(B, in_features) → (B, out_features); per camera the map's (h·w, C) tokens, row-major."""
        b = z16.shape[0]
        if z16.shape[1] != self.in_features:
            raise ValueError(f"z: expected {self.in_features} stride-16 map columns, got {z16.shape[1]}")
        s, c = self.in_side, self.in_channels
        x = z16.reshape(b * self.n_cameras, s, s, c).permute(0, 3, 1, 2).contiguous()
        with torch.no_grad():  # the frozen blocks: no graph to keep (their input needs no gradient)
            for block in self.blocks[:self.n_frozen]:
                x = block(x)
        for block in self.blocks[self.n_frozen:]:
            x = block(x)
        return x.flatten(2).transpose(1, 2).reshape(b, -1)
