"""Model and training configuration (frozen dataclasses) and the named training presets.

Presets (`cloudedge train --config NAME`):
  single_path            stage 1: backbone + single-path L1 regression head on fresh frames (OFT analogue)
  cloudedge              stage 2: LoRA on the stage-1 backbone + Vision-Augmented Action Head,
                         paired-frame dual-path loss (W = 21, λ ramped 0 → λ_max); the checkpoint
                         is the weight average (ema_decay 0.995), the last step's weights in raw/
  ablate_no_vision       stage 2 without the edge encoder (head sees stale cloud features only)
  ablate_large_encoder   stage 2 with EfficientNet-Lite2 as the edge encoder
  ablate_fresh_only      stage 2 with L = L_fresh (λ ≡ 0)
  ablate_stale_only      stage 2 with L = L_stale (λ ≡ 1)
  ablate_both            stage 2 with both paths: the `cloudedge` recipe under the ablation's name; every
                         ablate_* preset is `cloudedge` with one thing changed, weight average included
                         (Table 2a's rows differ only in what the row names)
  cloudedge_edge_proprio `cloudedge` plus current proprio fed to the edge head (not in the paper)
  cloudedge_tail         `cloudedge` with the edge encoder's last block fine-tuned (not in the paper)
  single_path_ground     `single_path` plus the grounding auxiliary on rendered reset scenes (not in the paper)
  cloudedge_tail_ground  `cloudedge_tail` on a `single_path_ground` backbone, with the auxiliary kept and
                         the paired-frame window widened to W = 41 (the shipped stage 2)
  cloudedge_tail_ground_age
                         `cloudedge_tail_ground` whose head also reads the cloud feature's age in control
                         steps (model.feature_age_max_steps 40; not in the paper)
  cloudedge_tail_ground_age_gripper
                         the same with the age reaching only the gripper entry (model.feature_age_scope
                         "gripper"), so the positions cannot depend on it (not in the paper)
  single_path_spatial    `single_path` plus the trainable spatial-keypoint image pathway (policy/spatial.py)
  cloudedge_spatial      `cloudedge` on a `single_path_spatial` backbone
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from policy.errors import ConfigError

CAMERAS: tuple[str, ...] = ("agentview", "wrist")
ENCODERS: tuple[str, ...] = ("lite0", "lite1", "lite2")
HEADS: tuple[str, ...] = ("single", "vision")
# what z_t keeps of each edge camera's encoder output: the pooled 1280-d head embedding, the
# stride-32 trunk map flattened (Lite0 at 128²: 4×4×320 = 5120-d; keeps where things are), or the
# stride-16 map of the stage before it, flattened ("map16", Lite0: 8×8×112 = 7168-d, a 4× finer grid),
# or both maps ("map16+32", 12 288-d per camera: the fine grid and the last stage's wider channels)
EDGE_FEATURES: tuple[str, ...] = ("pooled", "map", "map16", "map16+32")
# the output strides of the maps each map feature flattens, in z_t's order (per camera)
EDGE_MAP_STRIDES: dict[str, tuple[int, ...]] = {"map": (32,), "map16": (16,), "map16+32": (16, 32)}
# How a predicted chunk's gripper entry is executed: as predicted ("continuous": the actuator's
# opening follows it, so a command that sinks from +1 towards 0 loosens the grip), or by its sign,
# ±1, as the scripted expert's always is ("binary"; docs/training.md, "A binary gripper").
GRIPPER_OUTPUTS: tuple[str, ...] = ("continuous", "binary")
# What the feature's age (ModelConfig.feature_age_max_steps) reaches: the whole head ("head": its embedding
# is concatenated into the MLP's input) or only the gripper entry ("gripper": an additive, zero-initialised
# offset of each chunk step's gripper output, from the age's embedding beside the MLP's input, so the
# position outputs cannot depend on the age; docs/training.md, "The feature's age as a head input")
FEATURE_AGE_SCOPES: tuple[str, ...] = ("head", "gripper")
STAGES: tuple[str, ...] = ("single", "dualpath")
LOSS_PATHS: tuple[str, ...] = ("both", "fresh", "stale")


def _check_choice(name: str, value: object, choices: tuple[object, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"{name}={value!r} is invalid; valid: {list(choices)}")


def _check_positive(name: str, value: float) -> None:
    if not value > 0:
        raise ConfigError(f"{name}={value!r} must be > 0")


@dataclass(frozen=True)
class ModelConfig:
    """Shape of the backbone and the head; stored in every checkpoint and checked on load."""

    chunk_len: int = 8  # T: actions per predicted chunk
    action_dim: int = 7  # A: [dx, dy, dz, drx, dry, drz, grip]
    proprio_dim: int = 8  # ee_pos_m (3), ee_rotvec (3), finger positions m (2)
    image_size_px: int = 128  # square camera images, both cameras
    image_trunk: str = "lite0"  # frozen EfficientNet-Lite whose last-stage map gives the backbone's image tokens
    backbone_cameras: tuple[str, ...] = ("agentview",)  # cameras the cloud backbone sees (wrist: available)
    d_model: int = 128  # D: backbone width = feature width sent to the edge
    n_layers: int = 3  # transformer blocks over [context tokens; action queries]
    n_heads: int = 4  # attention heads per block
    mlp_ratio: int = 4  # transformer MLP width / d_model
    head: str = "single"  # "single": L1 regression head on h; "vision": Vision-Augmented Action Head
    edge_encoder: str = "lite0"  # frozen edge encoder v_psi for the vision head; "none" = no current vision
    edge_cameras: tuple[str, ...] = ("agentview",)  # cameras v_psi encodes each edge step (z_t: concat over them)
    edge_feature: str = "pooled"  # z_t per edge camera: "pooled" embedding or a flattened trunk map (EDGE_FEATURES)
    edge_proprio: bool = False  # also feed current proprio to the vision head (off: paper-faithful)
    head_hidden: int = 256  # residual-MLP width of either head
    head_blocks: int = 2  # residual blocks in the head MLP
    lora_rank: int = 0  # >0: backbone Linear layers carry LoRA adapters of this rank (stage 2)
    lora_alpha: float = 16.0  # LoRA scale numerator (scale = alpha / rank)
    # Language conditioning.  The frozen MiniLM embeddings of one suite's instructions are nearly
    # parallel ("cube left of the bowl" vs "right of": cosine 0.995), and a model fed them raw
    # picked objects regardless of the instruction.  lang_whitening: whiten the embeddings over the
    # training instructions (rank-limited ZCA, stats stored with the model);
    # lang_to_queries: also add the projected instruction to every action query.
    lang_whitening: bool = True
    lang_to_queries: bool = True
    # Trainable spatial-keypoint pathway (policy/spatial.py), off when 0: a small conv stack on each
    # backbone camera's raw image → spatial soft-argmax → this many (x, y) keypoint tokens, trained
    # end to end with the backbone (stage 1; frozen under stage-2 LoRA like the rest of f_θ).
    spatial_keypoints: int = 0
    spatial_channels: int = 32  # conv width (a multiple of 16: GroupNorm(8) on half and full width)
    spatial_shift_px: int = 4  # training-time random shift augmentation, ±pixels
    # Auxiliary waypoint output of the vision head (training only; inference ignores it): a linear
    # map from the projected z_t to the offset of the expert's next waypoint (the EE position where
    # its gripper command next flips) from the current EE position.  Trained with
    # TrainConfig.waypoint_weight so that z_t's projection has to say where the target is.
    waypoint_aux: bool = False
    # Trainable keypoint pathway of the vision head (off when 0): the SpatialKeypointNet of
    # policy/spatial.py (spatial_channels wide, spatial_shift_px augmentation) on the raw current
    # image of each of edge_keypoint_cameras → this many (x, y) keypoints per camera, projected
    # beside z_t.  Trained end to end in stage 2 with the new head; the edge runs it every step.
    edge_keypoints: int = 0
    edge_keypoint_cameras: tuple[str, ...] = ("wrist",)  # a subset of edge_cameras (the close-up view)
    # Inference only (no weights, no effect on training): how the gripper entry of every denormalised
    # chunk is executed (GRIPPER_OUTPUTS; PolicyModel.output_actions, used by the edge and the evaluator)
    gripper_output: str = "continuous"
    # A trainable tail of the edge encoder (off when 0): the head holds a copy of v_ψ's stride-32
    # stages, initialised from the pretrained weights, run on the frozen stride-16 maps (edge_feature
    # "map16": the cache and the edge compute those as before), and fine-tunes the last this-many of
    # its blocks in stage 2; z_t is then the copy's 4×4 stride-32 map of each edge camera
    # (policy/edge_tail.py).
    edge_tail_blocks: int = 0
    # Auxiliary grounding output (training only; inference ignores it): an MLP from the mean of h over
    # the action queries to the world xy of the instruction's goal object and goal site, in table
    # units (policy/grounding.py).  Trained with TrainConfig.grounding_weight on rendered reset scenes.
    grounding_aux: bool = False
    # The cloud feature's age as an input of the vision head (off when 0; not in the paper): the edge
    # knows how many control steps old the frame behind its newest h is (the delay protocol's k; the
    # runtime's frame seq minus the feature's source seq), and the head reads a learned embedding of
    # that age, clamped to this many steps.  Stage 2 trains it with age 0 on the fresh path and the
    # drawn offset d on the stale one, so it needs TrainConfig.window - 1 >= this.
    feature_age_max_steps: int = 0
    # ... and what it reaches (FEATURE_AGE_SCOPES): "head" (the above) or "gripper" only
    feature_age_scope: str = "head"

    def __post_init__(self) -> None:
        for name in ("chunk_len", "action_dim", "proprio_dim", "image_size_px", "d_model", "n_layers",
                     "n_heads", "mlp_ratio", "head_hidden", "head_blocks"):
            _check_positive(name, getattr(self, name))
        if self.image_size_px % 32:
            raise ConfigError(f"image_size_px={self.image_size_px} must be a multiple of 32")
        _check_choice("image_trunk", self.image_trunk, ENCODERS)
        _check_choice("head", self.head, HEADS)
        _check_choice("edge_encoder", self.edge_encoder, ENCODERS + ("none",))
        _check_choice("edge_feature", self.edge_feature, EDGE_FEATURES)
        _check_choice("gripper_output", self.gripper_output, GRIPPER_OUTPUTS)
        if self.d_model % self.n_heads:
            raise ConfigError(f"d_model={self.d_model} must be divisible by n_heads={self.n_heads}")
        if not self.backbone_cameras:
            raise ConfigError("backbone_cameras must name at least one camera")
        for cams_name in ("backbone_cameras", "edge_cameras"):
            for cam in getattr(self, cams_name):
                _check_choice(cams_name, cam, CAMERAS)
        if self.lora_rank < 0:
            raise ConfigError(f"lora_rank={self.lora_rank} must be >= 0")
        if self.spatial_keypoints < 0:
            raise ConfigError(f"spatial_keypoints={self.spatial_keypoints} must be >= 0 (0 = off)")
        if self.spatial_channels <= 0 or self.spatial_channels % 16:
            raise ConfigError(f"spatial_channels={self.spatial_channels} must be a positive multiple of 16")
        if not 0 <= self.spatial_shift_px < self.image_size_px // 2:
            raise ConfigError(f"spatial_shift_px={self.spatial_shift_px} must lie in [0, {self.image_size_px // 2})")
        if self.edge_keypoints < 0:
            raise ConfigError(f"edge_keypoints={self.edge_keypoints} must be >= 0 (0 = off)")
        if self.edge_keypoints and not self.uses_edge_vision:
            raise ConfigError("edge_keypoints > 0 needs the vision head with edge vision (head='vision', an "
                              "edge_encoder and edge_cameras): the keypoints come from the edge cameras' images")
        if self.edge_keypoints:
            for cam in self.edge_keypoint_cameras:
                _check_choice("edge_keypoint_cameras", cam, self.edge_cameras)
            if not self.edge_keypoint_cameras:
                raise ConfigError("edge_keypoint_cameras must name at least one edge camera when edge_keypoints > 0")
        if self.edge_tail_blocks < 0:
            raise ConfigError(f"edge_tail_blocks={self.edge_tail_blocks} must be >= 0 (0 = off)")
        if self.edge_tail_blocks and not (self.uses_edge_vision and self.edge_feature == "map16"):
            raise ConfigError(f"edge_tail_blocks > 0 needs the vision head with edge vision and edge_feature='map16' "
                              f"(the tail runs on the frozen stride-16 maps), got head={self.head!r}, "
                              f"edge_encoder={self.edge_encoder!r}, edge_feature={self.edge_feature!r}")
        if self.feature_age_max_steps < 0:
            raise ConfigError(f"feature_age_max_steps={self.feature_age_max_steps} must be >= 0 (0 = off)")
        _check_choice("feature_age_scope", self.feature_age_scope, FEATURE_AGE_SCOPES)
        if self.feature_age_scope != "head" and not self.feature_age_max_steps:
            raise ConfigError(f"feature_age_scope={self.feature_age_scope!r} needs feature_age_max_steps > 0 "
                              "(the age it would scope is off)")
        if self.feature_age_max_steps and self.head != "vision":
            raise ConfigError(f"feature_age_max_steps > 0 needs head='vision' (the single-path head never sees "
                              f"stale features), got head={self.head!r}")
        if self.waypoint_aux and not self.uses_edge_vision:
            raise ConfigError("waypoint_aux=True needs the vision head with edge vision (head='vision', an "
                              "edge_encoder and edge_cameras): the waypoint is read from z_t")

    @property
    def n_action_tokens(self) -> int:
        """L = T × A action-token positions of h."""
        return self.chunk_len * self.action_dim

    @property
    def uses_edge_vision(self) -> bool:
        return self.head == "vision" and self.edge_encoder != "none" and bool(self.edge_cameras)

    @property
    def edge_map_strides(self) -> tuple[int, ...]:
        """Output strides of the trunk maps z_t flattens per edge camera ((32,) for "map", (16,) for
        "map16", (16, 32) for "map16+32"); () for the pooled embedding."""
        return EDGE_MAP_STRIDES.get(self.edge_feature, ())


@dataclass(frozen=True)
class TrainConfig:
    """One training run (stage 1 or stage 2)."""

    name: str  # preset name, also the default output folder name
    stage: str  # "single": fresh frames, one path; "dualpath": paired-frame dual-path (stage 2)
    model: ModelConfig = field(default_factory=ModelConfig)
    init_from: str | None = None  # stage 2: checkpoint dir of the stage-1 model whose backbone gets LoRA
    steps: int = 3000  # optimiser steps
    batch_size: int = 64  # samples (current frames) per step
    lr: float = 1e-3  # peak AdamW learning rate
    weight_decay: float = 1e-4  # AdamW weight decay
    lr_warmup_steps: int = 100  # linear LR warm-up, then cosine decay to 10%
    window: int = 21  # W: paired-frame window, stale frame o_{t-d} with d ~ U{1, ..., W-1}
    lambda_max: float = 0.5  # λ_max of L = (1-λ) L_fresh + λ L_stale
    lambda_warmup_steps: int = 300  # n_warmup: λ ramps linearly 0 → λ_max over these steps
    loss_paths: str = "both"  # "both": the ramped mix; "fresh": λ ≡ 0; "stale": λ ≡ 1
    holdout_every: int = 10  # per task, episodes sorted by seed: every n-th is held out for offline eval
    seed: int = 0  # seeds torch and the sampler
    log_every: int = 25  # steps between loss log lines / progress-bar updates
    ckpt_every: int = 500  # steps between resumable checkpoints
    # weight of the auxiliary waypoint L1 (model.waypoint_aux; offsets in units of WAYPOINT_SCALE_M)
    # added to the action loss; 0 = off (paper-faithful)
    waypoint_weight: float = 0.0
    # per-step decay of an exponential moving average of the trainable weights (policy.weight_average);
    # the checkpoint then holds the average and <out>/raw the last step's weights; 0 = off
    ema_decay: float = 0.0
    # further averages kept in the same run (to compare decays without retraining), each written as a
    # checkpoint of its own to <out>/ema_<decay>; needs ema_decay > 0
    ema_extra_decays: tuple[float, ...] = ()
    # learning rate of the trainable edge-encoder tail (model.edge_tail_blocks) as a fraction of `lr`: its
    # weights start pretrained, the head's from scratch
    edge_tail_lr_scale: float = 0.1
    # Grounding auxiliary (model.grounding_aux; policy/grounding.py): each step adds grounding_weight ×
    # the L1 of the grounding output on grounding_batch (scene, instruction) pairs drawn from
    # grounding_scenes rendered reset layouts per scene group of grounding_suites (sim.grounding_scenes);
    # 0 = off (paper-faithful)
    grounding_weight: float = 0.0
    grounding_batch: int = 32
    grounding_scenes: int = 1500
    grounding_suites: tuple[str, ...] = ("spatial", "object", "goal")

    def __post_init__(self) -> None:
        _check_choice("stage", self.stage, STAGES)
        _check_choice("loss_paths", self.loss_paths, LOSS_PATHS)
        for name in ("steps", "batch_size", "lr", "log_every", "ckpt_every", "holdout_every", "edge_tail_lr_scale"):
            _check_positive(name, getattr(self, name))
        if self.window < 2:
            raise ConfigError(f"window={self.window} must be >= 2 (d ~ U{{1..W-1}})")
        if not 0.0 <= self.lambda_max <= 1.0:
            raise ConfigError(f"lambda_max={self.lambda_max} must lie in [0, 1]")
        if self.lambda_warmup_steps < 0 or self.lr_warmup_steps < 0:
            raise ConfigError("lambda_warmup_steps and lr_warmup_steps must be >= 0")
        if self.waypoint_weight < 0:
            raise ConfigError(f"waypoint_weight={self.waypoint_weight} must be >= 0")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError(f"ema_decay={self.ema_decay} must lie in [0, 1) (0 = off; e.g. 0.995 averages "
                              f"over about the last 200 steps)")
        for d in self.ema_extra_decays:
            if isinstance(d, bool) or not isinstance(d, (int, float)) or not 0.0 < d < 1.0:
                raise ConfigError(f"ema_extra_decays: {d!r} must lie in (0, 1)")
        if self.ema_extra_decays and self.ema_decay == 0.0:
            raise ConfigError("ema_extra_decays needs ema_decay > 0 (the checkpoint's own average)")
        if len({*self.ema_extra_decays, self.ema_decay}) != len(self.ema_extra_decays) + 1:
            raise ConfigError(f"ema_extra_decays={list(self.ema_extra_decays)}: each decay once, none equal to "
                              f"ema_decay={self.ema_decay}")
        if self.grounding_weight < 0:
            raise ConfigError(f"grounding_weight={self.grounding_weight} must be >= 0")
        if (self.grounding_weight > 0) != self.model.grounding_aux:
            raise ConfigError(f"grounding_weight={self.grounding_weight} needs model.grounding_aux="
                              f"{self.grounding_weight > 0} (got {self.model.grounding_aux}); --grounding-weight "
                              f"sets both")
        for name in ("grounding_batch", "grounding_scenes"):
            _check_positive(name, getattr(self, name))
        if self.grounding_weight > 0 and not self.grounding_suites:
            raise ConfigError("grounding_suites must name at least one suite when grounding_weight > 0")
        if (self.waypoint_weight > 0) != self.model.waypoint_aux:
            raise ConfigError(f"waypoint_weight={self.waypoint_weight} needs model.waypoint_aux="
                              f"{self.waypoint_weight > 0} (got {self.model.waypoint_aux}); --waypoint-weight sets both")
        if self.stage == "single" and self.model.head != "single":
            raise ConfigError(f"stage='single' trains head='single', got model.head={self.model.head!r}")
        if self.model.feature_age_max_steps > self.window - 1:
            raise ConfigError(f"model.feature_age_max_steps={self.model.feature_age_max_steps} exceeds window - 1 = "
                              f"{self.window - 1}: the ages above it would never be trained (d ~ U{{1..W-1}}); "
                              f"use at most {self.window - 1} or a wider --window")
        if self.stage == "dualpath" and self.model.lora_rank <= 0:
            raise ConfigError("stage='dualpath' needs model.lora_rank > 0 (LoRA on the stage-1 backbone)")


# Every preset executes the gripper by its sign, as OpenVLA-OFT's LIBERO evaluation does
# (normalize_gripper_action(binarize=True)) and as the expert's ±1 labels are: a continuous command
# that sinks towards 0 on the carry loosens the grip and drops the cube (docs/training.md, "A binary
# gripper"; the shipped checkpoints were switched with `cloudedge policy gripper-output --set binary`).
_SINGLE = ModelConfig(head="single", gripper_output="binary")
# The edge head sees the current agentview *and* wrist image: the close-up view is what moved
# closed-loop success (docs/training.md "The wrist camera in z_t"), and with the BatchNorm-folded
# encoder both passes fit the 15 ms edge budget.  z_t keeps each camera's 4×4 trunk map (2 × 5120-d)
# rather than its pooled embedding (it keeps the 4×4 spatial layout), and it succeeded in 101 of
# 480 gate episodes against 61 (docs/training.md "z_t from the trunk map").
_CLOUDEDGE = ModelConfig(head="vision", edge_encoder="lite0", lora_rank=8, edge_cameras=("agentview", "wrist"),
                         edge_feature="map", gripper_output="binary")
_SPATIAL = 32  # keypoints of the *_spatial presets
SHIPPED_EMA_DECAY = 0.995  # the `cloudedge` preset's weight average (about the last 200 steps)

GROUNDING_WEIGHT = 0.5  # the *_ground presets' TrainConfig.grounding_weight
# the *_ground presets' suites: without the spatial suite's labels, whose first training lost spatial
# episodes (docs/training.md, "The variant's full sweep"); --grounding-suites spatial,object,goal is
# the first candidate's recipe
SHIPPED_GROUNDING_SUITES = ("object", "goal")
# cloudedge_tail_ground's paired-frame window: d ~ U{1..40}, twice the paper's W = 21 (TrainConfig.window's
# default, which every other preset keeps); the far end of the delay curve is where it gained
SHIPPED_WINDOW = 41
# The stage 1 shipped until the thirty-first session (checkpoints/single_path then): the stage-2 presets
# below start from it, so they reproduce the committed heads trained from it (the ablations' checkpoints/
# ablate_*, checkpoints/previous/cloudedge_s17 and cloudedge_s27)
PREVIOUS_SINGLE_PATH = "checkpoints/previous/single_path_s2"

PRESETS: dict[str, TrainConfig] = {
    "single_path": TrainConfig(name="single_path", stage="single", model=_SINGLE, steps=3000),
    # the weight average: better than the last step's weights in each of five trainings, on 160-240
    # paired gate episodes each (docs/training.md "The shipped head with the weight average")
    "cloudedge": TrainConfig(name="cloudedge", stage="dualpath", model=_CLOUDEDGE,
                             init_from=PREVIOUS_SINGLE_PATH, steps=2000, ema_decay=SHIPPED_EMA_DECAY),
    "ablate_no_vision": TrainConfig(name="ablate_no_vision", stage="dualpath",
                                    model=dataclasses.replace(_CLOUDEDGE, edge_encoder="none"),
                                    init_from=PREVIOUS_SINGLE_PATH, steps=2000, ema_decay=SHIPPED_EMA_DECAY),
    "ablate_large_encoder": TrainConfig(name="ablate_large_encoder", stage="dualpath",
                                        model=dataclasses.replace(_CLOUDEDGE, edge_encoder="lite2"),
                                        init_from=PREVIOUS_SINGLE_PATH, steps=2000, ema_decay=SHIPPED_EMA_DECAY),
    "ablate_fresh_only": TrainConfig(name="ablate_fresh_only", stage="dualpath", model=_CLOUDEDGE,
                                     init_from=PREVIOUS_SINGLE_PATH, steps=2000, loss_paths="fresh",
                                     ema_decay=SHIPPED_EMA_DECAY),
    "ablate_stale_only": TrainConfig(name="ablate_stale_only", stage="dualpath", model=_CLOUDEDGE,
                                     init_from=PREVIOUS_SINGLE_PATH, steps=2000, loss_paths="stale",
                                     ema_decay=SHIPPED_EMA_DECAY),
    "cloudedge_edge_proprio": TrainConfig(name="cloudedge_edge_proprio", stage="dualpath",
                                          model=dataclasses.replace(_CLOUDEDGE, edge_proprio=True),
                                          init_from=PREVIOUS_SINGLE_PATH, steps=2000),
    "ablate_both": TrainConfig(name="ablate_both", stage="dualpath", model=_CLOUDEDGE,
                               init_from=PREVIOUS_SINGLE_PATH, steps=2000, ema_decay=SHIPPED_EMA_DECAY),
    # not in the paper: the edge encoder's last block fine-tuned with the head (model.edge_tail_blocks)
    "cloudedge_tail": TrainConfig(name="cloudedge_tail", stage="dualpath",
                                  model=dataclasses.replace(_CLOUDEDGE, edge_feature="map16", edge_tail_blocks=1),
                                  init_from=PREVIOUS_SINGLE_PATH, steps=2000, ema_decay=SHIPPED_EMA_DECAY),
    # not in the paper: the grounding auxiliary on rendered reset scenes (policy/grounding.py), in stage 1
    # and, from that stage 1, in the edge-tail stage 2.  The shipped recipe since the thirty-second
    # session: single_path_ground → checkpoints/single_path, then cloudedge_tail_ground from it →
    # checkpoints/cloudedge (docs/training.md, "The variant's full sweep").  Since the thirty-fifth
    # session its paired-frame window is W = 41 (d ~ U{1..40}) instead of the paper's 21: 409 against
    # 294 of the full sweep's 1920 paired episodes (docs/training.md, "A wider paired-frame window"; on
    # 480 gate episodes four trainings of this recipe have 155, 111, 124 and 169, and the window's own
    # effect is at d_max 40, where all four beat all four W = 21 trainings, permutation p 0.029: "Where the
    # window acts");
    # the W = 21 head it replaced, checkpoints/previous/cloudedge_s32, is this preset with --window 21
    "single_path_ground": TrainConfig(name="single_path_ground", stage="single",
                                      model=dataclasses.replace(_SINGLE, grounding_aux=True), steps=3000,
                                      grounding_weight=GROUNDING_WEIGHT, grounding_suites=SHIPPED_GROUNDING_SUITES),
    "cloudedge_tail_ground": TrainConfig(name="cloudedge_tail_ground", stage="dualpath",
                                         model=dataclasses.replace(_CLOUDEDGE, edge_feature="map16",
                                                                   edge_tail_blocks=1, grounding_aux=True),
                                         init_from="checkpoints/single_path", steps=2000, window=SHIPPED_WINDOW,
                                         ema_decay=SHIPPED_EMA_DECAY, grounding_weight=GROUNDING_WEIGHT,
                                         grounding_suites=SHIPPED_GROUNDING_SUITES),
    # not in the paper: the shipped recipe with the feature's age fed to the head (model.feature_age_max_steps):
    # at d_max 40 the W = 21 heads opened the gripper on features older than their window while carrying
    # the cube (docs/training.md, "Where the window acts"); the age lets the head learn when the stale
    # plan's gripper phase is not to be trusted
    "cloudedge_tail_ground_age": TrainConfig(name="cloudedge_tail_ground_age", stage="dualpath",
                                             model=dataclasses.replace(_CLOUDEDGE, edge_feature="map16",
                                                                       edge_tail_blocks=1, grounding_aux=True,
                                                                       feature_age_max_steps=SHIPPED_WINDOW - 1),
                                             init_from="checkpoints/single_path", steps=2000, window=SHIPPED_WINDOW,
                                             ema_decay=SHIPPED_EMA_DECAY, grounding_weight=GROUNDING_WEIGHT,
                                             grounding_suites=SHIPPED_GROUNDING_SUITES),
    # not in the paper: the same with the age reaching only the gripper entry (model.feature_age_scope): the
    # age head above (67 of 480 gate episodes) let its positions follow a fresh h and lost the grasp
    # (docs/training.md, "The feature's age as a head input"); here the positions cannot read the age
    "cloudedge_tail_ground_age_gripper": TrainConfig(
        name="cloudedge_tail_ground_age_gripper", stage="dualpath",
        model=dataclasses.replace(_CLOUDEDGE, edge_feature="map16", edge_tail_blocks=1, grounding_aux=True,
                                  feature_age_max_steps=SHIPPED_WINDOW - 1, feature_age_scope="gripper"),
        init_from="checkpoints/single_path", steps=2000, window=SHIPPED_WINDOW, ema_decay=SHIPPED_EMA_DECAY,
        grounding_weight=GROUNDING_WEIGHT, grounding_suites=SHIPPED_GROUNDING_SUITES),
    "single_path_spatial": TrainConfig(name="single_path_spatial", stage="single",
                                       model=dataclasses.replace(_SINGLE, spatial_keypoints=_SPATIAL),
                                       steps=3000),
    "cloudedge_spatial": TrainConfig(name="cloudedge_spatial", stage="dualpath",
                                     model=dataclasses.replace(_CLOUDEDGE, spatial_keypoints=_SPATIAL),
                                     init_from="checkpoints/single_path_spatial", steps=2000),
}


def preset(name: str) -> TrainConfig:
    """The named training configuration."""
    if name not in PRESETS:
        raise ConfigError(f"config {name!r} unknown; valid: {sorted(PRESETS)}")
    return PRESETS[name]


def to_dict(cfg: Any) -> dict[str, Any]:
    """Dataclass → JSON-ready dict (tuples become lists)."""
    return dataclasses.asdict(cfg)


def _coerce(name: str, tp: Any, value: Any) -> Any:
    origin = typing.get_origin(tp)
    if tp is ModelConfig:
        return model_config_from_dict(value)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{name} must be a list, got {type(value).__name__}")
        return tuple(value)
    if origin in (types.UnionType, typing.Union):
        if value is None:
            return None
        tp = next(a for a in typing.get_args(tp) if a is not type(None))
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if tp in (int, float, str, bool) and type(value) is not tp:
        raise ConfigError(f"{name} must be {tp.__name__}, got {type(value).__name__} {value!r}")
    return value


def _from_dict(cls: type, data: dict[str, Any], prefix: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix or cls.__name__} must be a JSON object")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{prefix}{unknown[0]}: unknown field; valid: {sorted(known)}")
    kwargs = {k: _coerce(prefix + k, hints[k], v) for k, v in data.items()}
    return cls(**kwargs)


# ModelConfig fields added after checkpoints were first written, with the behaviour a stored
# config that lacks them had (so an older checkpoint loads as what it was trained as).
LEGACY_MODEL_FIELDS: dict[str, Any] = {"lang_whitening": False, "lang_to_queries": False}


def model_config_from_dict(data: dict[str, Any]) -> ModelConfig:
    """Parse a stored ModelConfig from JSON, naming any bad field; fields it predates take
    their legacy value (LEGACY_MODEL_FIELDS)."""
    if isinstance(data, dict):
        data = {**LEGACY_MODEL_FIELDS, **data}
    return _from_dict(ModelConfig, data, "model.")


def train_config_from_dict(data: dict[str, Any]) -> TrainConfig:
    """Parse a TrainConfig from JSON, naming any bad field."""
    return _from_dict(TrainConfig, data, "")
