"""Public inference API for the runtime.

    from policy.inference import load_cloud_backbone, load_edge_policy
    backbone = load_cloud_backbone("checkpoints/cloudedge")      # cloud side
    h = backbone.encode({"agentview": av, "wrist": wr}, ["put the red cube in the bowl"], proprio)
        # av, wr: (B, 128, 128, 3) uint8 RGB; proprio (B, 8) float32 → h (B, 56, D) float32
    edge = load_edge_policy("checkpoints/cloudedge")             # edge side
    chunk = edge.act(h[0], agentview_uint8, wrist_uint8, proprio)  # (T, 7) float32 in [-1, 1]

`CloudBackbone` is the interface a GPU user implements to plug in a real VLA: any object with
`feature_shape`, `model_version` and `encode(...)` returning (B, L, D) features works with the
cloud server; its edge head must then be trained on that VLA's features (docs/training.md).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
import torch

from policy.checkpoint import load_checkpoint
from policy.config import EDGE_MAP_STRIDES, ModelConfig
from policy.efficientnet_lite import EfficientNetLite, trunk_tokens
from policy.errors import ConfigError
from policy.model import PolicyModel

logger = logging.getLogger(__name__)


@runtime_checkable
class CloudBackbone(Protocol):
    """f_θ(o, ℓ) → h: what the cloud server needs from a backbone."""

    feature_shape: tuple[int, int]  # (L, D) of one observation's features
    model_version: str  # identifies the weights (goes on the wire with every feature)

    def encode(self, frames: Mapping[str, np.ndarray], instructions: Sequence[str],
               proprio: np.ndarray) -> np.ndarray:
        """frames: camera name → (B, H, W, 3) uint8 RGB; instructions: B strings; proprio (B, 8)
        float32 → (B, L, D) float32 planning features."""
        ...


def _check_image(name: str, img: np.ndarray, size: int, batched: bool) -> None:
    shape = (size, size, 3)
    ok = img.dtype == np.uint8 and img.shape[-3:] == shape and img.ndim == (4 if batched else 3)
    if not ok:
        want = ("(B, " if batched else "(") + f"{size}, {size}, 3) uint8"
        raise ConfigError(f"{name}: expected {want}, got {img.shape} {img.dtype}")


def model_version(config: dict) -> str:
    """Short id of a checkpoint: config name + demos fingerprint."""
    train = config.get("train", {})
    fp = config.get("summary", {}).get("demos_fingerprint", "none")
    return f"{train.get('name', 'unknown')}-{str(fp)[:8]}"


class TokenCloudBackbone:
    """Our CPU backbone: frozen EfficientNet-Lite trunk tokens (+ the trainable spatial keypoints,
    when the checkpoint has them) + MiniLM instruction embedding + proprio → TokenBackbone
    transformer → h (B, 56, D)."""

    def __init__(self, model: PolicyModel, version: str) -> None:
        from policy.efficientnet_lite import load_efficientnet_lite
        from policy.minilm import SentenceEncoder

        self.model = model.eval()
        self.cfg: ModelConfig = model.cfg
        self.trunk = load_efficientnet_lite(self.cfg.image_trunk)
        self.sentences = SentenceEncoder()
        self._lang_cache: dict[str, np.ndarray] = {}
        self.feature_shape = (self.cfg.n_action_tokens, self.cfg.d_model)
        self.model_version = version

    def _lang(self, instructions: Sequence[str]) -> torch.Tensor:
        missing = sorted({s for s in instructions if s not in self._lang_cache})
        if missing:
            for s, v in zip(missing, self.sentences.encode(missing)):
                self._lang_cache[s] = v
        return torch.from_numpy(np.stack([self._lang_cache[s] for s in instructions]))

    @torch.inference_mode()
    def encode(self, frames: Mapping[str, np.ndarray], instructions: Sequence[str],
               proprio: np.ndarray) -> np.ndarray:
        proprio = np.asarray(proprio, np.float32)
        b = len(instructions)
        if proprio.shape != (b, self.cfg.proprio_dim):
            raise ConfigError(f"proprio: expected ({b}, {self.cfg.proprio_dim}), got {proprio.shape}")
        tokens, raw = [], []
        for cam in self.cfg.backbone_cameras:
            if cam not in frames:
                raise ConfigError(f"frames: camera {cam!r} missing; this backbone needs {list(self.cfg.backbone_cameras)}")
            img = np.ascontiguousarray(frames[cam])
            _check_image(f"frames[{cam!r}]", img, self.cfg.image_size_px, batched=True)
            if len(img) != b:
                raise ConfigError(f"frames[{cam!r}]: batch {len(img)} != {b} instructions")
            t = self.trunk.trunk(self.trunk.preprocess(torch.from_numpy(img)))
            tokens.append(trunk_tokens(t).float())  # fp16 round trip as in the training cache
            raw.append(torch.from_numpy(img))
        p = self.model.normalize_proprio(torch.from_numpy(proprio))
        kp = self.model.keypoints(torch.stack(raw, dim=1)) if self.cfg.spatial_keypoints else None
        h = self.model.encode(torch.cat(tokens, dim=1), self._lang(instructions), p, kp)
        return h.numpy().astype(np.float32)


def edge_trunk_strides(feature: str) -> tuple[int, ...]:
    """Output strides of the trunk maps the edge computes for `feature` (the pooled embedding reads the
    stride-32 map: (32,); ModelConfig.edge_map_strides is () for it, since z_t flattens no map)."""
    return EDGE_MAP_STRIDES.get(feature, (32,))


def edge_embedding(encoder: EfficientNetLite, trunk_maps: Mapping[int, torch.Tensor], feature: str) -> torch.Tensor:
    """z_t rows of one camera's {stride: (N, C, h, w) trunk map} (`edge_trunk_strides(feature)`),
    fp16-rounded as in the training cache: the pooled 1280-d embedding of the stride-32 map, or (the
    map features) each map's (h·w, C) tokens flattened, concatenated in the feature's stride order."""
    for s in edge_trunk_strides(feature):
        if s not in trunk_maps or trunk_maps[s].shape[1] != encoder.stride_channels(s):
            raise ConfigError(f"edge feature {feature!r} reads the stride-{s} map "
                              f"({encoder.stride_channels(s)} channels); given "
                              f"{ {k: v.shape[1] for k, v in trunk_maps.items()} }")
    if feature in EDGE_MAP_STRIDES:
        return torch.cat([trunk_tokens(trunk_maps[s]).float().reshape(len(trunk_maps[s]), -1)
                          for s in edge_trunk_strides(feature)], dim=1)
    return encoder.pooled(trunk_maps[32]).half().float()


class EdgePolicy:
    """Edge side: v_ψ on the current image(s) + g_φ(h, z_t) → denormalised (T, 7) action chunk."""

    def __init__(self, model: PolicyModel) -> None:
        self.model = model.eval()
        self.cfg: ModelConfig = model.cfg
        self.encoder = None
        if self.cfg.uses_edge_vision:
            from policy.efficientnet_lite import load_efficientnet_lite

            self.encoder = load_efficientnet_lite(self.cfg.edge_encoder)

    @property
    def kind(self) -> str:
        """"single" (OFT-style head on h only) or "vision" (Vision-Augmented Action Head)."""
        return self.cfg.head

    def _h(self, h: np.ndarray) -> torch.Tensor:
        h = np.asarray(h)
        want = (self.cfg.n_action_tokens, self.cfg.d_model)
        if h.shape != want:
            raise ConfigError(f"h: expected {want}, got {h.shape}")
        return torch.from_numpy(h.astype(np.float32))[None]

    @torch.inference_mode()
    def act_single(self, h: np.ndarray) -> np.ndarray:
        """Single-path model: (L, D) features → (T, 7) action chunk in the env's [-1, 1] units."""
        if self.cfg.head != "single":
            raise ConfigError(f"act_single: this checkpoint's head is {self.cfg.head!r}; use act()")
        return self.model.output_actions(self.model.act(self._h(h)))[0].numpy()

    @torch.inference_mode()
    def act(self, h: np.ndarray, agentview_uint8: np.ndarray, wrist_uint8: np.ndarray,
            proprio: np.ndarray, age_steps: int = 0) -> np.ndarray:
        """(L, D) features (possibly stale) + current images/proprio → (T, 7) chunk in [-1, 1].
        `age_steps`: how many control steps older h's frame is than the current images (0: the
        synchronous loop), read by a head with model.feature_age_max_steps and ignored otherwise.
        A single-path checkpoint ignores the images and proprio (it is act_single)."""
        if self.cfg.head == "single":
            return self.act_single(h)
        if isinstance(age_steps, bool) or not isinstance(age_steps, (int, np.integer)) or age_steps < 0:
            raise ConfigError(f"age_steps={age_steps!r} must be an int >= 0 (control steps)")
        hz = self._h(h)
        z = None
        if self.encoder is not None:
            images = {"agentview": agentview_uint8, "wrist": wrist_uint8}
            batch = []
            for cam in self.cfg.edge_cameras:
                _check_image(cam, images[cam], self.cfg.image_size_px, batched=False)
                batch.append(images[cam])
            x = self.encoder.preprocess(torch.from_numpy(np.ascontiguousarray(np.stack(batch))))
            maps = self.encoder.trunk_maps(x, edge_trunk_strides(self.cfg.edge_feature))
            # one row per camera → the cameras' z concatenated, as in the cache
            z = edge_embedding(self.encoder, maps, self.cfg.edge_feature).reshape(1, -1)
            kp_images = None
            if self.cfg.edge_keypoints:
                kp_images = torch.from_numpy(np.ascontiguousarray(
                    np.stack([images[c] for c in self.cfg.edge_keypoint_cameras])))[None]
            z = self.model.edge_z(z, kp_images)  # + the head's encoder tail and keypoints, where it has them
        p = None
        if self.cfg.edge_proprio:
            p = self.model.normalize_proprio(torch.from_numpy(np.asarray(proprio, np.float32))[None])
        age = torch.tensor([int(age_steps)]) if self.cfg.feature_age_max_steps else None
        return self.model.output_actions(self.model.act(hz, z, p, age))[0].numpy()


def load_cloud_backbone(checkpoint_dir: str | Path) -> TokenCloudBackbone:
    """The cloud half of a checkpoint (backbone incl. LoRA, frozen trunk, sentence encoder)."""
    model, config = load_checkpoint(Path(checkpoint_dir))
    return TokenCloudBackbone(model, model_version(config))


def load_edge_policy(checkpoint_dir: str | Path) -> EdgePolicy:
    """The edge half of a checkpoint (head, normalisation stats, frozen edge encoder)."""
    model, _ = load_checkpoint(Path(checkpoint_dir))
    return EdgePolicy(model)
