"""A VLASH-like future-state-aware baseline (Tang et al., arXiv 2512.01031, in spirit).

VLASH keeps a single-path VLA but fine-tunes it with random temporal offsets between the image and
the state: the image comes from t − d, the state and the action targets from t, so the model learns
to act for the state at execution time from an older image.  At inference it is given the state
rolled forward to execution time — here the current proprio, which the edge knows exactly.

`train_vlash` fine-tunes every parameter of a stage-1 (`single_path`) checkpoint that way and writes
a normal single-path checkpoint (policy/checkpoint.py format), evaluated as method `vlash`
(mode "chunk", exec_horizon 1, backbone_proprio "current")."""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.errors import EvalConfigError

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class VlashConfig:
    """Offset fine-tuning of a single-path checkpoint."""

    steps: int = 1000  # optimiser steps
    batch_size: int = 64  # samples per step
    lr: float = 3e-4  # AdamW learning rate (constant after warm-up; fine-tuning)
    lr_warmup_steps: int = 50  # linear warm-up
    weight_decay: float = 1e-4  # AdamW weight decay
    max_offset: int = 20  # image offset d ~ U{0, ..., max_offset} steps (W − 1 of the CloudEdge window)
    seed: int = 0  # torch + sampler seed
    log_every: int = 25  # steps between log lines

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "lr", "log_every"):
            if not getattr(self, name) > 0:
                raise EvalConfigError(f"vlash.{name}={getattr(self, name)!r} must be > 0")
        if self.max_offset < 0 or self.lr_warmup_steps < 0:
            raise EvalConfigError("vlash.max_offset and vlash.lr_warmup_steps must be >= 0")


def offset_frames(frames: np.ndarray, steps_in_episode: np.ndarray, max_offset: int,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Image frames t − d, d ~ U{0..max_offset}, clamped to the episode start; returns (frames, d)."""
    d = rng.integers(0, max_offset + 1, size=len(frames))
    return frames - np.minimum(d, steps_in_episode), d


def train_vlash(init_from: Path, demos: Any, out_dir: Path, cfg: VlashConfig, cache_root: Path | None = None,
                progress: bool = True, demos_path: str | None = None) -> dict[str, Any]:
    """Fine-tune `init_from` (a single-path checkpoint) with image/state offsets; save to out_dir."""
    import torch
    from tqdm import tqdm

    from policy.checkpoint import load_checkpoint, read_config, save_checkpoint
    from policy.config import to_dict, train_config_from_dict
    from policy.training import l1, make_batch, prepare_data

    model, base_config = load_checkpoint(Path(init_from))
    if model.cfg.head != "single":
        raise EvalConfigError(f"--init {init_from}: VLASH fine-tunes a single-path checkpoint, this one has "
                              f"head={model.cfg.head!r}")
    base_train = train_config_from_dict(base_config["train"])
    data = prepare_data(demos, [model.cfg], base_train.holdout_every, cache_root, progress=progress)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / "train_log.jsonl"
    recent: list[float] = []
    t0 = time.monotonic()
    bar = tqdm(range(cfg.steps), desc="vlash", unit="step", disable=not progress, dynamic_ncols=True)
    with open(log_path, "w") as log:
        for step in bar:
            model.train()
            for g in opt.param_groups:
                g["lr"] = cfg.lr * min(1.0, (step + 1) / max(1, cfg.lr_warmup_steps))
            frames = rng.choice(data.train_frames, size=cfg.batch_size)
            img_frames, _ = offset_frames(frames, data.index.step[frames], cfg.max_offset, rng)
            batch = make_batch(data, model.cfg, frames, img_frames)
            assert batch.stale_tokens is not None
            # image of t − d; state (proprio) and action targets of t
            h = model.encode(batch.stale_tokens, batch.lang, model.normalize_proprio(batch.proprio),
                             model.keypoints(batch.stale_images))
            loss = l1(model.act(h), model.normalize_actions(batch.target))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 1.0)
            opt.step()
            recent.append(float(loss.detach()))
            del recent[:-100]
            if (step + 1) % cfg.log_every == 0 or step + 1 == cfg.steps:
                bar.set_postfix(loss=f"{np.mean(recent[-cfg.log_every:]):.4f}")
                log.write(json.dumps({"step": step + 1, "loss": float(np.mean(recent[-cfg.log_every:])),
                                      "elapsed_s": round(time.monotonic() - t0, 1)}) + "\n")
                log.flush()
    model.eval()
    train = dataclasses.replace(base_train, name="vlash", steps=cfg.steps, batch_size=cfg.batch_size, lr=cfg.lr,
                                seed=cfg.seed)
    meta = {"train": to_dict(train), "init_from": str(init_from), "vlash": dataclasses.asdict(cfg),
            "summary": {"steps": cfg.steps, "train_time_s": round(time.monotonic() - t0, 1),
                        "final_loss_last100": float(np.mean(recent)), "demos": demos_path,
                        "demos_fingerprint": data.fingerprint,
                        "base_demos_fingerprint": read_config(Path(init_from)).get("summary", {}).get(
                            "demos_fingerprint")}}
    save_checkpoint(out_dir, model, meta)
    return meta
