"""Training: stage 1 (single-path, fresh frames) and stage 2 (paired-frame dual-path, paper §3.4).

Stage 2, per sample: current frame o_t and delayed frame o_{t-d}, d ~ U{1, ..., W-1}, from the same
episode; both go through the backbone (one batched pass, the stale half is *not* detached); both
feature sets are fused with the same z_t = v_ψ(o_t); loss L = (1-λ) L_fresh + λ L_stale with L1
losses against the same normalised action chunk a_t..a_{t+T-1}; λ ramps linearly 0 → λ_max over
`lambda_warmup_steps`.  Frozen modules' outputs come from the feature cache.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.progress_log import ProgressLog
from common.shutdown import stop_requests
from policy.backbone import TokenBackbone
from policy.checkpoint import load_checkpoint, save_checkpoint
from policy.config import ModelConfig, TrainConfig, to_dict, train_config_from_dict
from policy.episodes import EpisodeIndex, holdout_episodes
from policy.errors import CheckpointError, CheckpointMismatchError, ConfigError, TrainingInterrupted
from policy.feature_cache import DemoArraysLike, FeatureCache, build_cache, fingerprint
from policy.grounding import GroundingData, grounding_eval, grounding_loss, make_grounding_batch
from policy.heads import WAYPOINT_SCALE_M
from policy.lora import apply_lora, freeze_all_but_lora
from policy.model import STAT_BUFFERS, PolicyModel
from policy.state_file import pack_training_tensors, read_state_json, unpack_training_tensors, write_state_file
from policy.weight_average import WeightAverage

logger = logging.getLogger(__name__)

# ModelConfig fields that define the backbone; stage 2 must match its stage-1 checkpoint on these.
BACKBONE_FIELDS: tuple[str, ...] = ("chunk_len", "action_dim", "proprio_dim", "image_size_px", "image_trunk",
                                    "backbone_cameras", "d_model", "n_layers", "n_heads", "mlp_ratio",
                                    "lang_whitening", "lang_to_queries", "spatial_keypoints",
                                    "spatial_channels", "spatial_shift_px")
STATE_TENSORS = "train_state.safetensors"
STATE_JSON = "train_state.json"
STATE_METADATA_KEY = "cloudedge_train_state"  # the train state's JSON, in STATE_TENSORS' metadata
RAW_SUBDIR = "raw"  # with ema_decay > 0: the last step's weights, a checkpoint of their own


def extra_average_dir(out_dir: Path, decay: float) -> Path:
    """Where the average of one of `ema_extra_decays` is written: <out>/ema_<decay>."""
    return Path(out_dir) / f"ema_{decay!r}"  # repr: exact, so two decays never share a dir


def lambda_at(step: int, cfg: TrainConfig) -> float:
    """λ at optimiser step `step` (0-based): linear ramp 0 → λ_max over n_warmup, then λ_max."""
    if cfg.loss_paths == "fresh":
        return 0.0
    if cfg.loss_paths == "stale":
        return 1.0
    if cfg.lambda_warmup_steps == 0:
        return cfg.lambda_max
    return cfg.lambda_max * min(1.0, step / cfg.lambda_warmup_steps)


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up, then cosine decay from lr to 0.1·lr at the last step."""
    if step < cfg.lr_warmup_steps:
        return cfg.lr * (step + 1) / cfg.lr_warmup_steps
    span = max(1, cfg.steps - cfg.lr_warmup_steps)
    progress = min(1.0, (step - cfg.lr_warmup_steps) / span)
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * progress)))


def l1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """‖â − a‖₁ as OFT computes it: mean absolute error over batch, chunk steps and action dims."""
    return (pred - target).abs().mean()


def dual_path_loss(pred_fresh: torch.Tensor, pred_stale: torch.Tensor, target: torch.Tensor,
                   lam: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """L = (1-λ) L_fresh + λ L_stale; returns (L, L_fresh, L_stale)."""
    l_fresh = l1(pred_fresh, target)
    l_stale = l1(pred_stale, target)
    return (1.0 - lam) * l_fresh + lam * l_stale, l_fresh, l_stale


@dataclass
class TrainData:
    """Demo arrays + frozen-feature cache + the episode split."""

    demos: DemoArraysLike
    index: EpisodeIndex
    cache: FeatureCache
    heldout_episode: np.ndarray  # (E,) bool
    train_frames: np.ndarray  # flat indices of frames in training episodes
    fingerprint: str

    @property
    def heldout_frames(self) -> np.ndarray:
        return np.flatnonzero(self.heldout_episode[self.index.episode])

    @functools.cached_property
    def waypoint_frames(self) -> np.ndarray:
        """(N,) per frame, the frame of the expert's next waypoint (EpisodeIndex.next_switch_indices)."""
        return self.index.next_switch_indices(np.asarray(self.demos.actions[:, 6]))


def prepare_data(demos: DemoArraysLike, model_cfgs: list[ModelConfig], holdout_every: int,
                 cache_root: Path | None = None, progress: bool = True,
                 release_images: bool = False) -> TrainData:
    """Index the demos, split episodes, build/load the cache for every model config listed.
    `release_images`: the returned TrainData holds a copy of `demos` whose agentview / wrist are
    empty (except the backbone cameras of a config with the trainable spatial pathway, which reads
    raw images) — training otherwise reads only the cache, and the decoded images are most of the memory (720
    demos ≈ 7.5 GB); a caller that then drops its own reference frees them, so two trainings fit
    side by side."""
    index = EpisodeIndex.from_arrays(demos.episode, demos.step)
    edge_map_cfgs = [m for m in model_cfgs if m.uses_edge_vision and 32 in m.edge_map_strides]  # z_t from tokens
    token_variants = sorted({m.image_trunk for m in model_cfgs} | {m.edge_encoder for m in edge_map_cfgs})
    pooled_variants = sorted({m.edge_encoder for m in model_cfgs if m.uses_edge_vision})
    cameras = sorted({c for m in model_cfgs for c in m.backbone_cameras}
                     | {c for m in model_cfgs if m.uses_edge_vision for c in m.edge_cameras})
    map16_cfgs = [m for m in model_cfgs if m.uses_edge_vision and 16 in m.edge_map_strides]
    cache = build_cache(demos, token_variants, pooled_variants, cameras=cameras, root=cache_root,
                        progress=progress, token_cameras=sorted({c for m in model_cfgs for c in m.backbone_cameras}
                                                                | {c for m in edge_map_cfgs for c in m.edge_cameras}),
                        map16_variants=sorted({m.edge_encoder for m in map16_cfgs}),
                        map16_cameras=sorted({c for m in map16_cfgs for c in m.edge_cameras}))
    n_ep = len(index.start)
    held = holdout_episodes(list(demos.task_id)[:n_ep], [int(s) for s in demos.seed][:n_ep], holdout_every)
    train_frames = np.flatnonzero(~held[index.episode])
    if len(train_frames) == 0:
        raise ConfigError(f"holdout_every={holdout_every} leaves no training frames")
    fp = fingerprint(demos)
    if release_images:
        keep = ({c for m in model_cfgs if m.spatial_keypoints for c in m.backbone_cameras}
                | {c for m in model_cfgs if m.edge_keypoints for c in m.edge_keypoint_cameras})
        demos = dataclasses.replace(demos, **{name: np.empty((0, *getattr(demos, name).shape[1:]), np.uint8)  # type: ignore[type-var]
                                              for name in ("agentview", "wrist") if name not in keep})
    return TrainData(demos, index, cache, held, train_frames, fp)


@dataclass
class Batch:
    tokens: torch.Tensor  # (B, n_tok, C) backbone image tokens of o_t
    proprio: torch.Tensor  # (B, 8) raw proprio of o_t
    lang: torch.Tensor  # (B, 384)
    target: torch.Tensor  # (B, T, A) raw actions a_t..a_{t+T-1}
    z: torch.Tensor | None  # (B, Dv) z_t = v_ψ(o_t), if the head uses edge vision
    stale_tokens: torch.Tensor | None  # (B, n_tok, C) tokens of o_{t-d}
    stale_proprio: torch.Tensor | None  # (B, 8) proprio of o_{t-d}
    frames: np.ndarray  # (B,) flat index of t
    stale_frames: np.ndarray | None  # (B,) flat index of t-d
    images: torch.Tensor | None = None  # (B, n_cam, H, W, 3) uint8 backbone cameras of o_t (spatial pathway)
    stale_images: torch.Tensor | None = None  # the same for o_{t-d}
    waypoint_m: torch.Tensor | None = None  # (B, 3) next waypoint − current EE position, metres (waypoint_aux)
    edge_images: torch.Tensor | None = None  # (B, n_cam, H, W, 3) uint8 edge_keypoint_cameras of o_t (edge_keypoints)


def make_batch(data: TrainData, cfg: ModelConfig, frames: np.ndarray, stale_frames: np.ndarray | None) -> Batch:
    """Gather a batch from the cache; `stale_frames` None for single-path training."""
    d = data.demos

    def tok(f: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(data.cache.image_tokens(cfg.image_trunk, cfg.backbone_cameras, f))

    def raw(f: np.ndarray | None, on: bool, cameras: tuple[str, ...], what: str) -> torch.Tensor | None:
        """(B, n_cam, H, W, 3) uint8 images of `cameras` at frames f, for a pathway that reads raw pixels."""
        if not on or f is None:
            return None
        for c in cameras:
            if len(getattr(d, c)) == 0:
                raise ConfigError(f"{what}: the {c} images were released (prepare_data was not given this config)")
        return torch.from_numpy(np.stack([getattr(d, c)[f] for c in cameras], axis=1))

    def waypoint(f: np.ndarray) -> torch.Tensor | None:
        if not cfg.waypoint_aux:
            return None
        offset = np.asarray(d.proprio[data.waypoint_frames[f], :3]) - np.asarray(d.proprio[f, :3])
        return torch.from_numpy(offset.astype(np.float32))

    if d.action_chunks is not None:  # per-step chunk labels (chunk-consistent DART demos)
        if d.action_chunks.shape[1] < cfg.chunk_len:
            raise ConfigError(f"the demos' chunk labels cover {d.action_chunks.shape[1]} steps, "
                              f"fewer than chunk_len={cfg.chunk_len}")
        target = np.asarray(d.action_chunks[frames, :cfg.chunk_len], np.float32)
    else:
        target = np.asarray(d.actions[data.index.chunk_indices(frames, cfg.chunk_len)], np.float32)
    z = (torch.from_numpy(data.cache.edge_features(cfg.edge_encoder, cfg.edge_cameras, frames, cfg.edge_feature))
         if cfg.uses_edge_vision else None)
    return Batch(
        tokens=tok(frames),
        proprio=torch.from_numpy(np.asarray(d.proprio[frames], np.float32)),
        lang=torch.from_numpy(data.cache.lang[data.index.episode[frames]].astype(np.float32)),
        target=torch.from_numpy(target),
        z=z,
        stale_tokens=tok(stale_frames) if stale_frames is not None else None,
        stale_proprio=(torch.from_numpy(np.asarray(d.proprio[stale_frames], np.float32))
                       if stale_frames is not None else None),
        frames=frames, stale_frames=stale_frames,
        images=raw(frames, bool(cfg.spatial_keypoints), cfg.backbone_cameras, "spatial_keypoints"),
        stale_images=raw(stale_frames, bool(cfg.spatial_keypoints), cfg.backbone_cameras, "spatial_keypoints"),
        waypoint_m=waypoint(frames),
        edge_images=raw(frames, bool(cfg.edge_keypoints), cfg.edge_keypoint_cameras, "edge_keypoints"))


def waypoint_loss(model: PolicyModel, batch: Batch, z: torch.Tensor | None = None) -> torch.Tensor:
    """L1 of the vision head's auxiliary waypoint output against the batch's offsets, both in units
    of WAYPOINT_SCALE_M; `z`: the batch's `model.edge_z` where the caller has it already."""
    if batch.waypoint_m is None or batch.z is None:
        raise ConfigError("waypoint_loss: the batch carries no waypoint offsets (model.waypoint_aux=False)")
    if z is None:
        z = model.edge_z(batch.z, batch.edge_images)
    return l1(model.head.waypoint(z), batch.waypoint_m / WAYPOINT_SCALE_M)


def forward_losses(model: PolicyModel, batch: Batch, lam: float, waypoint_weight: float = 0.0,
                   extras: dict[str, float] | None = None) -> tuple[torch.Tensor, float, float]:
    """Total loss and (L_fresh, L_stale) floats; single path if the batch has no stale frames.
    With `waypoint_weight` > 0 the total adds that times `waypoint_loss` (dual path only), whose
    value goes to `extras["l_waypoint"]` when a dict is given."""
    target = model.normalize_actions(batch.target)
    p_now = model.normalize_proprio(batch.proprio)
    if batch.stale_tokens is None:
        kp = model.keypoints(batch.images)
        loss = l1(model.act(model.encode(batch.tokens, batch.lang, p_now, kp)), target)
        return loss, float(loss.detach()), float("nan")
    assert batch.stale_proprio is not None
    kp = model.keypoints(None if batch.images is None or batch.stale_images is None
                         else torch.cat([batch.images, batch.stale_images]))
    # One backbone pass over [fresh; stale]: both halves stay in the graph (stale is not detached).
    h = model.encode(torch.cat([batch.tokens, batch.stale_tokens]), torch.cat([batch.lang, batch.lang]),
                     torch.cat([p_now, model.normalize_proprio(batch.stale_proprio)]), kp)
    h_fresh, h_stale = h.chunk(2)
    z = model.edge_z(batch.z, batch.edge_images)  # + the head's trainable keypoints (edge_keypoints)
    # h's age in steps (model.feature_age_max_steps): 0 on the fresh path, the drawn offset on the stale
    # one (less than d near an episode's start, where the delayed frame is its first)
    age_fresh = age_stale = None
    if model.cfg.feature_age_max_steps:
        assert batch.frames is not None and batch.stale_frames is not None
        age_stale = torch.from_numpy(np.asarray(batch.frames - batch.stale_frames, np.int64))
        age_fresh = torch.zeros_like(age_stale)
    pred_fresh = model.act(h_fresh, z, p_now, age_fresh)
    pred_stale = model.act(h_stale, z, p_now, age_stale)  # the same current z_t (and proprio) for both paths
    loss, l_f, l_s = dual_path_loss(pred_fresh, pred_stale, target, lam)
    if waypoint_weight > 0:
        l_w = waypoint_loss(model, batch, z)
        loss = loss + waypoint_weight * l_w
        if extras is not None:
            extras["l_waypoint"] = float(l_w.detach())
    return loss, float(l_f.detach()), float(l_s.detach())


def build_model(cfg: TrainConfig, data: TrainData, init_from: Path | None) -> PolicyModel:
    """Stage 1: fresh model with stats from the training split.  Stage 2: stage-1 backbone + LoRA + new head."""
    model = PolicyModel(cfg.model)
    if cfg.stage == "single":
        d = data.demos
        train_episodes = np.unique(data.index.episode[data.train_frames])
        model.set_stats(np.asarray(d.actions[data.train_frames]), np.asarray(d.proprio[data.train_frames]),
                        np.unique(data.cache.lang[train_episodes], axis=0))
        return model
    if init_from is None:
        raise ConfigError("init_from: stage 'dualpath' needs the stage-1 checkpoint dir (--init)")
    base, _ = load_checkpoint(init_from)
    for name in BACKBONE_FIELDS:
        a, b = getattr(base.cfg, name), getattr(cfg.model, name)
        if a != b:
            raise CheckpointMismatchError(f"model.{name}", f"stage-1 checkpoint {init_from} has {a!r}, "
                                          f"this config {b!r}")
    if base.cfg.lora_rank:
        raise CheckpointMismatchError("model.lora_rank", f"init_from {init_from} already carries LoRA")
    backbone = TokenBackbone(cfg.model)
    backbone.load_state_dict(base.backbone.state_dict(), strict=True)
    apply_lora(backbone, cfg.model.lora_rank, cfg.model.lora_alpha)
    model.backbone = backbone
    if cfg.model.grounding_aux and base.cfg.grounding_aux:  # keep what stage 1 learned to read from h
        model.grounding_head.load_state_dict(base.grounding_head.state_dict(), strict=True)
    for name in STAT_BUFFERS:
        getattr(model, name).copy_(getattr(base, name))
    return model


def trainable_parameters(model: PolicyModel, stage: str) -> list[torch.nn.Parameter]:
    """Stage 1: everything.  Stage 2: LoRA adapters of the backbone + the whole new head."""
    if stage == "dualpath":
        freeze_all_but_lora(model.backbone)
    return [p for p in model.parameters() if p.requires_grad]


def param_groups(model: PolicyModel, params: list[torch.nn.Parameter], cfg: TrainConfig) -> list[dict[str, Any]]:
    """Optimiser groups over `params`, each with the factor `lr_scale` on the scheduled LR: the
    trainable edge-encoder tail (model.edge_tail; pretrained weights) at cfg.edge_tail_lr_scale,
    everything else at 1."""
    tail = getattr(model.head, "edge_tail", None)
    tail_ids = {id(p) for p in tail.parameters()} if tail is not None else set()
    groups = [{"params": [p for p in params if id(p) not in tail_ids], "lr_scale": 1.0}]
    if tail_ids:
        groups.append({"params": [p for p in params if id(p) in tail_ids], "lr_scale": cfg.edge_tail_lr_scale})
    return groups


def _column_means(rows: list[tuple[float, float, float]]) -> list[float]:
    """Mean of each column ignoring NaN (L_stale is NaN in single-path runs); NaN if none."""
    arr = np.array(rows, dtype=float).reshape(-1, 3)
    out = []
    for col in arr.T:
        ok = col[~np.isnan(col)]
        out.append(float(ok.mean()) if len(ok) else float("nan"))
    return out


class Trainer:
    """One training run with resumable state in `out_dir`."""

    def __init__(self, cfg: TrainConfig, data: TrainData, out_dir: Path, init_from: Path | None = None,
                 demos_path: str | None = None, grounding: GroundingData | None = None) -> None:
        if cfg.grounding_weight > 0 and grounding is None:
            raise ConfigError(f"{cfg.name}: grounding_weight={cfg.grounding_weight} needs the grounding scenes "
                              f"(policy.grounding.GroundingData)")
        self.cfg = cfg
        self.data = data
        self.grounding = grounding if cfg.grounding_weight > 0 else None
        self.out_dir = Path(out_dir)
        self.demos_path = demos_path
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.model = build_model(cfg, data, init_from)
        self.init_from = str(init_from) if init_from is not None else None
        self.params = trainable_parameters(self.model, cfg.stage)
        self.opt = torch.optim.AdamW(param_groups(self.model, self.params, cfg), lr=cfg.lr,
                                     weight_decay=cfg.weight_decay)
        self.ema = WeightAverage(self.params, cfg.ema_decay) if cfg.ema_decay > 0 else None
        self.extra_emas = [WeightAverage(self.params, d) for d in cfg.ema_extra_decays]
        self.step = 0
        self.elapsed_s = 0.0
        self.recent: list[tuple[float, float, float]] = []  # (loss, L_fresh, L_stale) of recent steps
        self.recent_waypoint: list[float] = []  # auxiliary waypoint L1 of recent steps (waypoint_weight > 0)
        self.recent_ground: list[float] = []  # grounding L1 of recent steps (grounding_weight > 0)

    # -- resumable state -------------------------------------------------------------------------
    def save_state(self) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        tensors = pack_training_tensors(self.model, self.params, self.opt)
        if self.ema is not None:
            tensors.update(self.ema.state_tensors("ema."))
        for i, extra in enumerate(self.extra_emas):
            tensors.update(extra.state_tensors(f"ema_extra{i}."))
        state = json.dumps({"step": self.step, "elapsed_s": self.elapsed_s, "train": to_dict(self.cfg),
                            "rng": self.rng.bit_generator.state, "recent": self.recent[-100:],
                            "recent_waypoint": self.recent_waypoint[-100:],
                            "recent_ground": self.recent_ground[-100:],
                            "fingerprint": self.data.fingerprint, "init_from": self.init_from})
        # the step, RNG and config go inside the tensors file (policy/state_file.py); train_state.json
        # is the same text, for people.
        write_state_file(self.out_dir / STATE_TENSORS, tensors, state, STATE_METADATA_KEY)
        tmp = self.out_dir / (STATE_JSON + ".tmp")
        tmp.write_text(state)
        tmp.replace(self.out_dir / STATE_JSON)

    def load_state(self) -> None:
        from safetensors.torch import load_file

        path = self.out_dir / STATE_TENSORS
        if not path.is_file():
            raise CheckpointError(f"--resume: no {STATE_TENSORS} in {self.out_dir}")
        text = read_state_json(path, STATE_METADATA_KEY)
        if text is None:  # saved before the state went inside the tensors file
            if not (self.out_dir / STATE_JSON).is_file():
                raise CheckpointError(f"--resume: no {STATE_JSON} in {self.out_dir}")
            text = (self.out_dir / STATE_JSON).read_text()
        state = json.loads(text)
        stored = train_config_from_dict(state["train"])
        for f in dataclasses.fields(TrainConfig):
            if f.name == "steps":
                continue  # resuming may extend the run
            if getattr(stored, f.name) != getattr(self.cfg, f.name):
                raise CheckpointMismatchError(f.name, f"resume state has {getattr(stored, f.name)!r}, "
                                              f"this run {getattr(self.cfg, f.name)!r}")
        if state["fingerprint"] != self.data.fingerprint:
            raise CheckpointMismatchError("demos", "the resume state was trained on a different demo set")
        tensors = load_file(str(path))
        unpack_training_tensors(tensors, self.model, self.params, self.opt)
        averages = [(self.ema, "ema.")] if self.ema is not None else []
        averages += [(x, f"ema_extra{i}.") for i, x in enumerate(self.extra_emas)]
        try:
            for avg, prefix in averages:
                avg.load_state_tensors(tensors, prefix)
        except (KeyError, ValueError) as exc:
            raise CheckpointError(f"--resume: the weight average in {self.out_dir / STATE_TENSORS} does not "
                                  f"match this run ({exc})") from exc
        self.rng.bit_generator.state = state["rng"]
        self.step = int(state["step"])
        self.elapsed_s = float(state["elapsed_s"])
        self.recent = [tuple(r) for r in state["recent"]]
        self.recent_waypoint = [float(v) for v in state.get("recent_waypoint", [])]
        self.recent_ground = [float(v) for v in state.get("recent_ground", [])]
        logger.info("resumed %s at step %d", self.out_dir, self.step)

    # -- loop --------------------------------------------------------------------------------------
    def sample(self) -> Batch:
        frames = self.rng.choice(self.data.train_frames, size=self.cfg.batch_size)
        stale = None
        if self.cfg.stage == "dualpath":
            stale, _ = self.data.index.stale_indices(frames, self.cfg.window, self.rng)
        return make_batch(self.data, self.cfg.model, frames, stale)

    def train_step(self) -> tuple[float, float, float]:
        self.model.train()
        lam = lambda_at(self.step, self.cfg)
        for group in self.opt.param_groups:
            group["lr"] = lr_at(self.step, self.cfg) * group["lr_scale"]
        batch = self.sample()
        extras: dict[str, float] = {}
        loss, l_f, l_s = forward_losses(self.model, batch, lam, self.cfg.waypoint_weight, extras)
        if "l_waypoint" in extras:
            self.recent_waypoint.append(extras["l_waypoint"])
            del self.recent_waypoint[:-100]
        if self.grounding is not None:
            pairs = self.rng.choice(self.grounding.train_pairs, size=self.cfg.grounding_batch)
            l_g = grounding_loss(self.model, make_grounding_batch(self.grounding, pairs))
            loss = loss + self.cfg.grounding_weight * l_g
            self.recent_ground.append(float(l_g.detach()))
            del self.recent_ground[:-100]
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.params, 1.0)
        self.opt.step()
        if self.ema is not None:
            self.ema.update()
        for extra in self.extra_emas:
            extra.update()
        self.step += 1
        self.recent.append((float(loss.detach()), l_f, l_s))
        del self.recent[:-100]
        return float(loss.detach()), l_f, l_s

    def run(self, progress: bool = True) -> dict[str, Any]:
        from tqdm import tqdm

        log_path = self.out_dir / "train_log.jsonl"
        self.out_dir.mkdir(parents=True, exist_ok=True)
        bar = tqdm(total=self.cfg.steps, initial=self.step, desc=self.cfg.name, disable=not progress,
                   unit="step", dynamic_ncols=True)
        lines = None if progress else ProgressLog(logger, f"{self.cfg.name} steps", self.cfg.steps, self.step)
        t_last = time.monotonic()
        with open(log_path, "a") as log, stop_requests() as stop:
            while self.step < self.cfg.steps:
                if stop.requested:  # SIGINT/SIGTERM: at a step's end, so the saved state is whole
                    bar.close()
                    self.save_state()
                    logger.warning("%s: stopped at step %d of %d; resumable state saved in %s",
                                   self.cfg.name, self.step, self.cfg.steps, self.out_dir)
                    raise TrainingInterrupted(str(self.out_dir), self.step, self.cfg.steps, int(stop.signum))
                loss, l_f, l_s = self.train_step()
                now = time.monotonic()
                self.elapsed_s += now - t_last
                t_last = now
                bar.update(1)
                if lines is not None:
                    lines.update()
                if self.step % self.cfg.log_every == 0 or self.step == self.cfg.steps:
                    mean = _column_means(self.recent[-self.cfg.log_every:])
                    dual = self.cfg.stage == "dualpath"
                    lam = lambda_at(self.step - 1, self.cfg) if dual else None
                    post = {"loss": f"{mean[0]:.4f}"}
                    if dual:
                        post.update(fresh=f"{mean[1]:.4f}", stale=f"{mean[2]:.4f}", lam=f"{lam:.2f}")
                    l_w = (float(np.mean(self.recent_waypoint[-self.cfg.log_every:]))
                           if self.recent_waypoint else None)
                    if l_w is not None:
                        post["waypoint"] = f"{l_w:.3f}"
                    l_g = float(np.mean(self.recent_ground[-self.cfg.log_every:])) if self.recent_ground else None
                    if l_g is not None:
                        post["ground"] = f"{l_g:.3f}"
                    bar.set_postfix(post)
                    log.write(json.dumps({"step": self.step, "loss": mean[0], "l_fresh": mean[1],
                                          "l_stale": None if math.isnan(mean[2]) else mean[2],
                                          **({"l_waypoint": l_w} if l_w is not None else {}),
                                          **({"l_ground": l_g} if l_g is not None else {}),
                                          "lambda": lam,
                                          "lr": lr_at(self.step - 1, self.cfg),
                                          "elapsed_s": round(self.elapsed_s, 1)}) + "\n")
                    log.flush()
                if self.step % self.cfg.ckpt_every == 0 and self.step < self.cfg.steps:
                    self.save_state()
        bar.close()
        self.save_state()
        summary = self.summary()
        self._add_grounding_eval(summary)
        if self.ema is None:
            save_checkpoint(self.out_dir, self.model, summary)
            return summary
        raw = {**summary, "summary": {**summary["summary"], "weights": "last step"}}
        save_checkpoint(self.out_dir / RAW_SUBDIR, self.model, raw)
        summary["summary"].update(weights="ema", ema_updates=self.ema.updates)
        for extra in self.extra_emas:
            with extra.swapped_in():
                extra_summary = {**summary, "summary": {**summary["summary"], "weights": f"ema {extra.decay:g}",
                                                        "ema_updates": extra.updates}}
                self._add_grounding_eval(extra_summary)
                save_checkpoint(extra_average_dir(self.out_dir, extra.decay), self.model, extra_summary)
        with self.ema.swapped_in():
            summary = {**summary, "summary": dict(summary["summary"])}
            self._add_grounding_eval(summary)
            save_checkpoint(self.out_dir, self.model, summary)
        logger.info("%s: weight average in %s, last step's weights in %s", self.cfg.name, self.out_dir,
                    self.out_dir / RAW_SUBDIR)
        return summary

    def _add_grounding_eval(self, summary: dict[str, Any]) -> None:
        """Score the weights now in the model on the held-out grounding pairs (grounding runs only)."""
        if self.grounding is not None:
            summary["summary"]["grounding_heldout"] = grounding_eval(self.model, self.grounding)

    def summary(self) -> dict[str, Any]:
        final = _column_means(self.recent)
        d = self.data
        return {
            "train": to_dict(self.cfg),
            "init_from": self.init_from,
            "summary": {
                "steps": self.step, "train_time_s": round(self.elapsed_s, 1),
                "final_loss_last100": float(final[0]), "final_l_fresh_last100": float(final[1]),
                "final_l_stale_last100": None if math.isnan(final[2]) else float(final[2]),
                **({"final_l_waypoint_last100": float(np.mean(self.recent_waypoint))} if self.recent_waypoint else {}),
                **({"final_l_ground_last100": float(np.mean(self.recent_ground))} if self.recent_ground else {}),
                "frames_total": int(len(d.index.episode)), "frames_train": int(len(d.train_frames)),
                "episodes_total": int(len(d.heldout_episode)), "episodes_heldout": int(d.heldout_episode.sum()),
                "trainable_params": int(sum(p.numel() for p in self.params)),
                "demos": self.demos_path, "demos_fingerprint": d.fingerprint,
            },
        }
