"""Cloud backbone f_θ(o, ℓ) → h ∈ R^{L×D}, L = T×A action-token positions.

`TokenBackbone` is the trainable part: it takes the frozen modules' outputs (image-trunk tokens of
every backbone camera, the instruction's sentence embedding, proprio) and runs a pre-LN
transformer over [context tokens; L learned action queries]; h is the queries' output.  The frozen
image trunk (EfficientNet-Lite) and sentence encoder (MiniLM) run outside it, so training can read
their outputs from a disk cache.  `policy.inference.CloudBackbone` is the interface a runtime (or a
real VLA) implements.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from policy.config import ModelConfig
from policy.errors import ConfigError
from policy.efficientnet_lite import HEAD_CHANNELS  # noqa: F401  (re-exported width of pooled features)
from policy.minilm import EMBED_DIM as LANG_DIM

# Channels of the last MBConv stage per Lite variant (tokens the backbone projects).
TRUNK_CHANNELS: dict[str, int] = {"lite0": 320, "lite1": 320, "lite2": 352}
# Channels of the stride-16 map (the last stage before the final stride-2 one) per Lite variant.
STRIDE16_CHANNELS: dict[str, int] = {"lite0": 112, "lite1": 112, "lite2": 120}


def map_channels(variant: str, stride: int) -> int:
    """Channels of `variant`'s trunk map at output stride 16 or 32 (EfficientNetLite.stride_channels)."""
    table = {32: TRUNK_CHANNELS, 16: STRIDE16_CHANNELS}
    if stride not in table:
        raise ConfigError(f"map stride {stride} unsupported; valid: {sorted(table)}")
    return table[stride][variant]


def tokens_per_camera(cfg: ModelConfig) -> int:
    """Spatial positions of the stride-32 trunk map: (image_size_px / 32)²."""
    return (cfg.image_size_px // 32) ** 2


class Block(nn.Module):
    """Pre-LN transformer block with explicit q/k/v/out Linear layers (so LoRA can wrap them)."""

    def __init__(self, d: int, n_heads: int, mlp_ratio: int) -> None:
        super().__init__()
        self.n_heads = n_heads
        self.ln1 = nn.LayerNorm(d)
        self.q = nn.Linear(d, d)
        self.k = nn.Linear(d, d)
        self.v = nn.Linear(d, d)
        self.out = nn.Linear(d, d)
        self.ln2 = nn.LayerNorm(d)
        self.fc1 = nn.Linear(d, mlp_ratio * d)
        self.fc2 = nn.Linear(mlp_ratio * d, d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        y = self.ln1(x)

        def split(t: torch.Tensor) -> torch.Tensor:
            return t.view(b, n, self.n_heads, d // self.n_heads).transpose(1, 2)

        a = F.scaled_dot_product_attention(split(self.q(y)), split(self.k(y)), split(self.v(y)))
        x = x + self.out(a.transpose(1, 2).reshape(b, n, d))
        return x + self.fc2(F.gelu(self.fc1(self.ln2(x))))


class TokenBackbone(nn.Module):
    """Image tokens (B, n_cam·P, C), sentence embedding (B, 384), normalised proprio (B, 8) and, with
    the spatial pathway on, keypoints (B, n_cam·K, 2) from `keypoints(images)` → h (B, L, D)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.cfg = cfg
        c = TRUNK_CHANNELS[cfg.image_trunk]
        n_img = len(cfg.backbone_cameras) * tokens_per_camera(cfg)
        self.img_norm = nn.LayerNorm(c)
        self.img_proj = nn.Linear(c, d)
        self.n_keypoints = len(cfg.backbone_cameras) * cfg.spatial_keypoints
        if self.n_keypoints:
            from policy.spatial import SpatialKeypointNet

            self.spatial = SpatialKeypointNet(cfg)
            self.kp_proj = nn.Linear(2, d)
            n_img += self.n_keypoints
        self.lang_proj = nn.Linear(LANG_DIM, d)
        self.proprio_proj = nn.Linear(cfg.proprio_dim, d)
        # one learned embedding per context position (camera × spatial cell, keypoint, language, proprio)
        self.ctx_pos = nn.Parameter(torch.randn(n_img + 2, d) * 0.02)
        self.queries = nn.Parameter(torch.randn(cfg.n_action_tokens, d) * 0.02)
        self.blocks = nn.ModuleList(Block(d, cfg.n_heads, cfg.mlp_ratio) for _ in range(cfg.n_layers))
        self.ln_f = nn.LayerNorm(d)

    def keypoints(self, images_uint8: torch.Tensor) -> torch.Tensor:
        """Spatial pathway: (B, n_cam, H, W, 3) uint8 backbone-camera images → (B, n_cam·K, 2)."""
        b, n_cam = images_uint8.shape[:2]
        return self.spatial(images_uint8.flatten(0, 1)).reshape(b, n_cam * self.cfg.spatial_keypoints, 2)

    def forward(self, img_tokens: torch.Tensor, lang: torch.Tensor, proprio: torch.Tensor,
                keypoints: torch.Tensor | None = None) -> torch.Tensor:
        b = img_tokens.shape[0]
        parts = [self.img_proj(self.img_norm(img_tokens))]
        if self.n_keypoints:
            if keypoints is None or keypoints.shape[1:] != (self.n_keypoints, 2):
                got = None if keypoints is None else tuple(keypoints.shape)
                raise ConfigError(f"keypoints: this backbone needs (B, {self.n_keypoints}, 2), got {got}")
            parts.append(self.kp_proj(keypoints))
        ctx = torch.cat([*parts, self.lang_proj(lang)[:, None], self.proprio_proj(proprio)[:, None]], dim=1)
        queries = self.queries.expand(b, -1, -1)
        if self.cfg.lang_to_queries:
            queries = queries + ctx[:, -2:-1]  # the instruction token, on every action query
        x = torch.cat([ctx + self.ctx_pos, queries], dim=1)
        for block in self.blocks:
            x = block(x)
        return self.ln_f(x[:, ctx.shape[1]:])
