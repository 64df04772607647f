"""Action heads: the single-path L1 regression head (OpenVLA-OFT analogue) and the paper's
Vision-Augmented Action Head g_φ(h, z_t).  Both output a normalised (B, T, A) action chunk."""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from policy.backbone import map_channels
from policy.config import ModelConfig
from policy.edge_tail import EdgeTail
from policy.efficientnet_lite import HEAD_CHANNELS
from policy.spatial import SpatialKeypointNet

WAYPOINT_DIMS = 3  # x, y, z offset of the next waypoint from the current EE position
WAYPOINT_SCALE_M = 0.1  # the auxiliary target is the offset divided by this (tabletop offsets: ≲ 3)


class ResidualMLP(nn.Module):
    """in → hidden, n × [LayerNorm → Linear → GELU → Linear, + residual], LayerNorm → out (as OFT's MLPResNet)."""

    def __init__(self, d_in: int, d_hidden: int, d_out: int, n_blocks: int) -> None:
        super().__init__()
        self.fc_in = nn.Linear(d_in, d_hidden)
        self.blocks = nn.ModuleList(
            nn.Sequential(nn.LayerNorm(d_hidden), nn.Linear(d_hidden, d_hidden), nn.GELU(),
                          nn.Linear(d_hidden, d_hidden)) for _ in range(n_blocks))
        self.ln_out = nn.LayerNorm(d_hidden)
        self.fc_out = nn.Linear(d_hidden, d_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.fc_in(x)
        for block in self.blocks:
            x = x + block(x)
        return self.fc_out(self.ln_out(x))


class L1RegressionHead(nn.Module):
    """OFT's head: h (B, T·A, D) → per step the A action tokens concatenated (B, T, A·D) → MLP → (B, T, A)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.mlp = ResidualMLP(cfg.action_dim * cfg.d_model, cfg.head_hidden, cfg.action_dim, cfg.head_blocks)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        b = h.shape[0]
        return self.mlp(h.reshape(b, self.cfg.chunk_len, self.cfg.action_dim * self.cfg.d_model))


def edge_feature_dim(cfg: ModelConfig) -> int:
    """Width of z_t: per edge camera the pooled 1280-d EfficientNet-Lite embedding, or (edge_feature
    "map" / "map16" / "map16+32") its flattened trunk map(s), concatenated over the cameras."""
    if not cfg.uses_edge_vision:
        return 0
    if cfg.edge_map_strides:
        per_cam = sum(map_channels(cfg.edge_encoder, s) * (cfg.image_size_px // s) ** 2 for s in cfg.edge_map_strides)
        return per_cam * len(cfg.edge_cameras)
    return HEAD_CHANNELS * len(cfg.edge_cameras)


def edge_keypoint_dim(cfg: ModelConfig) -> int:
    """Width of the trainable edge keypoints appended to z_t: (x, y) × K per keypoint camera (0: off)."""
    return 2 * cfg.edge_keypoints * len(cfg.edge_keypoint_cameras) if cfg.uses_edge_vision else 0


class VisionAugmentedHead(nn.Module):
    """g_φ(h, z_t): mean-pool h over the action-dimension axis → T per-step planning embeddings (B, T, D);
    project z_t into the same width D; concatenate (broadcast over T); residual MLP → (B, T, A).
    With `edge_proprio`, a projection of the current proprio is concatenated too, with
    `edge_keypoints` a projection of the trainable wrist keypoints that PolicyModel.edge_z appends to
    z_t, and with `feature_age_max_steps` a learned embedding of h's age in control steps (all off by
    default); with `feature_age_scope` "gripper" the age's embedding feeds only an additive offset of
    the gripper entry (the last action dimension), not the MLP."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        dv = edge_feature_dim(cfg)
        # model.edge_tail_blocks: a copy of the encoder's stride-32 stages (the last blocks trainable)
        # turns z_t's stride-16 map columns into stride-32 map columns (PolicyModel.edge_z applies it)
        self.edge_tail = (EdgeTail(cfg.edge_encoder, len(cfg.edge_cameras), cfg.image_size_px, cfg.edge_tail_blocks)
                          if cfg.edge_tail_blocks else None)
        if self.edge_tail is not None:
            dv = self.edge_tail.out_features
        self.z_proj = nn.Sequential(nn.LayerNorm(dv), nn.Linear(dv, d)) if dv else None
        self.proprio_proj = nn.Linear(cfg.proprio_dim, d) if cfg.edge_proprio else None
        self.n_z = dv  # z_t columns from the encoder (through its tail, if any); the rest (edge_keypoints) are keypoints
        nk = edge_keypoint_dim(cfg)
        self.keypoint_net = (SpatialKeypointNet(dataclasses.replace(cfg, spatial_keypoints=cfg.edge_keypoints))
                             if nk else None)
        self.keypoint_proj = nn.Linear(nk, d) if nk else None
        # one row per age 0..feature_age_max_steps (older features share the last row)
        self.age_embed = nn.Embedding(cfg.feature_age_max_steps + 1, d) if cfg.feature_age_max_steps else None
        age_in_mlp = self.age_embed is not None and cfg.feature_age_scope == "head"
        n_in = d * (1 + (dv > 0) + cfg.edge_proprio + (nk > 0))
        self.mlp = ResidualMLP(n_in + d * age_in_mlp, cfg.head_hidden, cfg.action_dim, cfg.head_blocks)
        # feature_age_scope "gripper": the age reaches only the gripper entry, as an offset read from the
        # MLP's input beside the age's embedding; zero-initialised, so training starts from the plain head
        self.age_gripper = None
        if self.age_embed is not None and cfg.feature_age_scope == "gripper":
            self.age_gripper = nn.Sequential(nn.LayerNorm(n_in + d), nn.Linear(n_in + d, d), nn.GELU(),
                                             nn.Linear(d, 1))
            nn.init.zeros_(self.age_gripper[-1].weight)
            nn.init.zeros_(self.age_gripper[-1].bias)
        self.waypoint_proj = nn.Linear(d, WAYPOINT_DIMS) if cfg.waypoint_aux else None

    def edge_keypoints(self, images_uint8: torch.Tensor) -> torch.Tensor:
        """(B, n_cam, H, W, 3) uint8 current images of cfg.edge_keypoint_cameras → (B, n_cam·K·2) keypoints,
        the columns `forward` expects after the encoder's in z."""
        if self.keypoint_net is None:
            raise ValueError("this head has no keypoint pathway (model.edge_keypoints=0)")
        b, n = images_uint8.shape[:2]
        return self.keypoint_net(images_uint8.reshape(b * n, *images_uint8.shape[2:])).reshape(b, -1)

    def waypoint(self, z: torch.Tensor) -> torch.Tensor:
        """Auxiliary output (training only): (B, 3) predicted offset of the next waypoint from the
        current EE position, in units of WAYPOINT_SCALE_M, read linearly from the projected z_t."""
        if self.waypoint_proj is None or self.z_proj is None:
            raise ValueError("this head has no waypoint output (model.waypoint_aux=False)")
        return self.waypoint_proj(self.z_proj(z[:, :self.n_z]))

    def forward(self, h: torch.Tensor, z: torch.Tensor | None = None,
                proprio: torch.Tensor | None = None, age_steps: torch.Tensor | None = None) -> torch.Tensor:
        """`age_steps`: (B,) integer ages of h in control steps (0: from the current frame), required
        by a head with `feature_age_max_steps` and ignored by one without."""
        b, t = h.shape[0], self.cfg.chunk_len
        plan = h.reshape(b, t, self.cfg.action_dim, self.cfg.d_model).mean(dim=2)
        parts = [plan]
        if self.z_proj is not None:
            if z is None:
                raise ValueError("z (edge vision features) is required by this head")
            parts.append(self.z_proj(z[:, :self.n_z])[:, None].expand(b, t, -1))
            if self.keypoint_proj is not None:
                if z.shape[1] != self.n_z + self.keypoint_proj.in_features:
                    raise ValueError(f"z: expected {self.n_z} encoder + {self.keypoint_proj.in_features} keypoint "
                                     f"columns, got {z.shape[1]} (append PolicyModel.edge_z's keypoints)")
                parts.append(self.keypoint_proj(z[:, self.n_z:])[:, None].expand(b, t, -1))
        if self.proprio_proj is not None:
            if proprio is None:
                raise ValueError("proprio is required by this head (edge_proprio=True)")
            parts.append(self.proprio_proj(proprio)[:, None].expand(b, t, -1))
        if self.age_embed is not None:
            if age_steps is None:
                raise ValueError("age_steps (the cloud feature's age in control steps) is required by this head "
                                 f"(feature_age_max_steps={self.cfg.feature_age_max_steps})")
            if age_steps.shape != (b,):
                raise ValueError(f"age_steps: expected shape ({b},), got {tuple(age_steps.shape)}")
            if bool((age_steps < 0).any()):
                raise ValueError("age_steps: ages must be >= 0 (0: the current frame's feature)")
            age = self.age_embed(age_steps.to(torch.long).clamp(max=self.cfg.feature_age_max_steps))[:, None]
            if self.age_gripper is not None:
                x = torch.cat(parts, dim=-1)
                out = self.mlp(x)
                offset = self.age_gripper(torch.cat([x, age.expand(b, t, -1)], dim=-1))
                return torch.cat([out[..., :-1], out[..., -1:] + offset], dim=-1)
            parts.append(age.expand(b, t, -1))
        return self.mlp(torch.cat(parts, dim=-1))
