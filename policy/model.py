"""PolicyModel: the trainable backbone + one action head + the normalisation statistics
(stored as buffers, so they travel inside the checkpoint with the weights)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from policy.backbone import TokenBackbone
from policy.config import ModelConfig
from policy.errors import ConfigError
from policy.heads import L1RegressionHead, VisionAugmentedHead
from policy.lora import apply_lora
from policy.minilm import EMBED_DIM as LANG_DIM

STAT_BUFFERS: tuple[str, ...] = ("action_q01", "action_q99", "proprio_mean", "proprio_std", "lang_mean", "lang_whiten")


def whitening(embeddings: np.ndarray, ridge: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Rank-limited ZCA whitening of the rows of `embeddings` (n, dim): returns (mean, W) with
    (x - mean) @ W ≈ unit variance along every direction the rows span and 0 outside it (a new
    instruction is projected onto the training instructions' span, never amplified off it).
    `ridge` (a fraction of the mean variance) keeps nearly-degenerate directions bounded."""
    n, dim = embeddings.shape
    mean = embeddings.mean(0)
    if n < 2:
        return mean, np.zeros((dim, dim))
    _, s, vt = np.linalg.svd(embeddings - mean, full_matrices=False)
    var = s ** 2 / n
    keep = s > 1e-6 * s[0]
    if not keep.any():
        return mean, np.zeros((dim, dim))
    v, var = vt[keep], var[keep]
    scale = 1.0 / np.sqrt(var + ridge * var.mean())
    return mean, (v.T * scale) @ v


class PolicyModel(nn.Module):
    """f_θ (TokenBackbone, optionally LoRA-adapted) and g_φ (single-path or vision-augmented head)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = TokenBackbone(cfg)
        if cfg.lora_rank > 0:
            apply_lora(self.backbone, cfg.lora_rank, cfg.lora_alpha)
        self.head: nn.Module = L1RegressionHead(cfg) if cfg.head == "single" else VisionAugmentedHead(cfg)
        if cfg.grounding_aux:  # training only (policy/grounding.py): object and site xy from mean-pooled h
            d = cfg.d_model
            self.grounding_head = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, cfg.head_hidden), nn.GELU(),
                                                nn.Linear(cfg.head_hidden, 4))
        # Action bounds normalisation (OpenVLA's BOUNDS_Q99): a_norm = 2 (a - q01) / (q99 - q01) - 1.
        self.register_buffer("action_q01", -torch.ones(cfg.action_dim))
        self.register_buffer("action_q99", torch.ones(cfg.action_dim))
        self.register_buffer("proprio_mean", torch.zeros(cfg.proprio_dim))
        self.register_buffer("proprio_std", torch.ones(cfg.proprio_dim))
        # Instruction-embedding whitening: lang_w = (lang - lang_mean) @ lang_whiten (identity: off).
        self.register_buffer("lang_mean", torch.zeros(LANG_DIM))
        self.register_buffer("lang_whiten", torch.eye(LANG_DIM))

    def set_stats(self, actions: np.ndarray, proprio: np.ndarray,
                  instruction_embeddings: np.ndarray | None = None) -> None:
        """Normalisation statistics from training data: per-dim 1st/99th action percentiles, proprio
        mean/std, and (cfg.lang_whitening) the whitening of the distinct training instructions'
        embeddings (one row per distinct instruction)."""
        q01, q99 = np.percentile(actions, [1, 99], axis=0)
        flat = (q99 - q01) < 1e-6  # constant dimensions are left as they are
        q01 = np.where(flat, -1.0, q01)
        q99 = np.where(flat, 1.0, q99)
        self.action_q01.copy_(torch.as_tensor(q01, dtype=torch.float32))
        self.action_q99.copy_(torch.as_tensor(q99, dtype=torch.float32))
        self.proprio_mean.copy_(torch.as_tensor(proprio.mean(0), dtype=torch.float32))
        self.proprio_std.copy_(torch.as_tensor(np.maximum(proprio.std(0), 1e-4), dtype=torch.float32))
        if self.cfg.lang_whitening and instruction_embeddings is not None:
            mean, whiten = whitening(np.asarray(instruction_embeddings, np.float64))
            self.lang_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
            self.lang_whiten.copy_(torch.as_tensor(whiten, dtype=torch.float32))

    def normalize_actions(self, a: torch.Tensor) -> torch.Tensor:
        n = 2.0 * (a - self.action_q01) / (self.action_q99 - self.action_q01) - 1.0
        return n.clamp(-1.0, 1.0)

    def denormalize_actions(self, n: torch.Tensor) -> torch.Tensor:
        return (n.clamp(-1.0, 1.0) + 1.0) * 0.5 * (self.action_q99 - self.action_q01) + self.action_q01

    def output_actions(self, n: torch.Tensor) -> torch.Tensor:
        """Normalised (…, T, A) chunks → what is executed: denormalised, then `execute_gripper`."""
        return self.execute_gripper(self.denormalize_actions(n))

    def execute_gripper(self, a: torch.Tensor) -> torch.Tensor:
        """Denormalised (…, T, A) chunks with `cfg.gripper_output == "binary"`: the gripper entry (the
        last) replaced by its sign, +1 (close) where it is ≥ 0, else −1 (open); "continuous": as is."""
        if self.cfg.gripper_output == "binary":
            a = a.clone()
            a[..., -1] = torch.where(a[..., -1] >= 0.0, 1.0, -1.0)
        return a

    def normalize_proprio(self, p: torch.Tensor) -> torch.Tensor:
        return (p - self.proprio_mean) / self.proprio_std

    def keypoints(self, images_uint8: torch.Tensor | None) -> torch.Tensor | None:
        """The backbone's trainable spatial pathway on (B, n_cam, H, W, 3) uint8 images of its
        cameras → (B, n_cam·K, 2); None when the config has no spatial pathway."""
        if not self.cfg.spatial_keypoints:
            return None
        if images_uint8 is None:
            raise ConfigError("images: this backbone's spatial pathway needs its cameras' raw images")
        return self.backbone.keypoints(images_uint8)

    def edge_z(self, z: torch.Tensor | None, images_uint8: torch.Tensor | None) -> torch.Tensor | None:
        """z_t as the head takes it, from the frozen encoder's columns: (cfg.edge_tail_blocks) through
        the head's copy of the encoder's stride-32 stages, plus (cfg.edge_keypoints) the head's
        trainable keypoints of cfg.edge_keypoint_cameras' current (B, n_cam, H, W, 3) uint8 images.
        Every caller computes it once per z_t (the fresh and the stale path share it)."""
        if z is None:
            return z
        tail = getattr(self.head, "edge_tail", None)
        if tail is not None:
            z = tail(z)
        if not self.cfg.edge_keypoints:
            return z
        if images_uint8 is None:
            raise ConfigError("images: this head's keypoint pathway needs the edge cameras' raw current images")
        return torch.cat([z, self.head.edge_keypoints(images_uint8)], dim=1)

    def encode(self, img_tokens: torch.Tensor, lang: torch.Tensor, proprio_norm: torch.Tensor,
               keypoints: torch.Tensor | None = None) -> torch.Tensor:
        """f_θ on cached/frozen inputs → h (B, L, D).  `lang`: raw sentence embeddings (B, 384);
        `keypoints`: `self.keypoints(images)` when the config has the spatial pathway."""
        return self.backbone(img_tokens, (lang - self.lang_mean) @ self.lang_whiten, proprio_norm, keypoints)

    def ground(self, h: torch.Tensor) -> torch.Tensor:
        """The grounding auxiliary (cfg.grounding_aux): h (B, L, D) → (B, 4) the goal object's and the
        goal site's world xy in table units (policy.grounding)."""
        if not self.cfg.grounding_aux:
            raise ConfigError("ground: this model has no grounding output (model.grounding_aux=False)")
        return self.grounding_head(h.mean(1))

    def act(self, h: torch.Tensor, z: torch.Tensor | None = None,
            proprio_norm: torch.Tensor | None = None, age_steps: torch.Tensor | None = None) -> torch.Tensor:
        """g_φ → normalised action chunk (B, T, A).  `age_steps`: (B,) ages of h in control steps, read
        by a head with cfg.feature_age_max_steps (required there) and ignored otherwise."""
        if self.cfg.head == "single":
            return self.head(h)
        return self.head(h, z, proprio_norm, age_steps if self.cfg.feature_age_max_steps else None)
