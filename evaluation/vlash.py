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
    ckpt_every: int = 250  # steps between resumable-state saves (also saved on a stop and at the end)

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "lr", "log_every", "ckpt_every"):
            if not getattr(self, name) > 0:
                raise EvalConfigError(f"vlash.{name}={getattr(self, name)!r} must be > 0")
        if self.max_offset < 0 or self.lr_warmup_steps < 0:
            raise EvalConfigError("vlash.max_offset and vlash.lr_warmup_steps must be >= 0")


def offset_frames(frames: np.ndarray, steps_in_episode: np.ndarray, max_offset: int,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Image frames t − d, d ~ U{0..max_offset}, clamped to the episode start; returns (frames, d)."""
    d = rng.integers(0, max_offset + 1, size=len(frames))
    return frames - np.minimum(d, steps_in_episode), d


STATE_TENSORS = "vlash_state.safetensors"  # resumable state in out_dir (weights, optimiser, RNG)
STATE_METADATA_KEY = "cloudedge_vlash_state"  # the state's JSON (step, RNG, config), in its metadata
_RESUME_MAY_CHANGE = ("steps", "log_every", "ckpt_every")  # a resumed run may extend or log differently


class VlashTrainer:
    """One offset fine-tuning run with resumable state in `out_dir` (`save_state` / `load_state`):
    a run stopped by SIGINT/SIGTERM, or resumed after a crash from its last `ckpt_every` save,
    ends with the weights a straight run would have."""

    def __init__(self, init_from: Path, demos: Any, out_dir: Path, cfg: VlashConfig,
                 cache_root: Path | None = None, progress: bool = True) -> None:
        import torch

        from policy.checkpoint import load_checkpoint
        from policy.config import train_config_from_dict
        from policy.training import prepare_data

        self.cfg = cfg
        self.init_from = Path(init_from)
        self.out_dir = Path(out_dir)
        self.model, base_config = load_checkpoint(self.init_from)
        if self.model.cfg.head != "single":
            raise EvalConfigError(f"--init {init_from}: VLASH fine-tunes a single-path checkpoint, this one has "
                                  f"head={self.model.cfg.head!r}")
        self.base_train = train_config_from_dict(base_config["train"])
        self.data = prepare_data(demos, [self.model.cfg], self.base_train.holdout_every, cache_root,
                                 progress=progress)
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.params = [p for p in self.model.parameters() if p.requires_grad]
        self.opt = torch.optim.AdamW(self.params, lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.step = 0
        self.elapsed_s = 0.0
        self.recent: list[float] = []  # losses of the last 100 steps

    # -- resumable state -------------------------------------------------------------------------
    def save_state(self) -> None:
        """Write the state atomically: one file, its JSON in the tensors' metadata."""
        from policy.state_file import pack_training_tensors, write_state_file

        self.out_dir.mkdir(parents=True, exist_ok=True)
        tensors = pack_training_tensors(self.model, self.params, self.opt)
        state = json.dumps({"step": self.step, "elapsed_s": self.elapsed_s, "vlash": dataclasses.asdict(self.cfg),
                            "rng": self.rng.bit_generator.state, "recent": self.recent[-100:],
                            "init_from": str(self.init_from), "fingerprint": self.data.fingerprint})
        write_state_file(self.out_dir / STATE_TENSORS, tensors, state, STATE_METADATA_KEY)

    def load_state(self) -> None:
        """Continue from `out_dir`'s state; it must be this run's (config but `steps`, init, demos)."""
        from safetensors.torch import load_file

        from policy.state_file import read_state_json, unpack_training_tensors

        path = self.out_dir / STATE_TENSORS
        if not path.is_file():
            raise EvalConfigError(f"--resume: no {STATE_TENSORS} in {self.out_dir}")
        text = read_state_json(path, STATE_METADATA_KEY)
        if text is None:
            raise EvalConfigError(f"--resume: {path} holds no VLASH train state")
        state = json.loads(text)
        for name, value in dataclasses.asdict(self.cfg).items():
            if name not in _RESUME_MAY_CHANGE and state["vlash"].get(name) != value:
                raise EvalConfigError(f"--resume: {path} was trained with {name}={state['vlash'].get(name)!r}, "
                                      f"this run has {name}={value!r}")
        if state["init_from"] != str(self.init_from):
            raise EvalConfigError(f"--resume: {path} started from --init {state['init_from']}, this run from "
                                  f"{self.init_from}")
        if state["fingerprint"] != self.data.fingerprint:
            raise EvalConfigError(f"--resume: {path} was trained on a different demo set")
        tensors = load_file(str(path))
        unpack_training_tensors(tensors, self.model, self.params, self.opt)
        self.rng.bit_generator.state = state["rng"]
        self.step = int(state["step"])
        self.elapsed_s = float(state["elapsed_s"])
        self.recent = [float(v) for v in state["recent"]]
        _truncate_log(self.out_dir / "train_log.jsonl", self.step)
        logger.info("resumed %s at step %d", self.out_dir, self.step)

    # -- loop --------------------------------------------------------------------------------------
    def train_step(self) -> float:
        """One optimiser step: image of t − d; state (proprio) and action targets of t."""
        import torch

        from policy.training import l1, make_batch

        cfg, model = self.cfg, self.model
        model.train()
        for g in self.opt.param_groups:
            g["lr"] = cfg.lr * min(1.0, (self.step + 1) / max(1, cfg.lr_warmup_steps))
        frames = self.rng.choice(self.data.train_frames, size=cfg.batch_size)
        img_frames, _ = offset_frames(frames, self.data.index.step[frames], cfg.max_offset, self.rng)
        batch = make_batch(self.data, model.cfg, frames, img_frames)
        assert batch.stale_tokens is not None
        h = model.encode(batch.stale_tokens, batch.lang, model.normalize_proprio(batch.proprio),
                         model.keypoints(batch.stale_images))
        loss = l1(model.act(h), model.normalize_actions(batch.target))
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.params, 1.0)
        self.opt.step()
        self.step += 1
        self.recent.append(float(loss.detach()))
        del self.recent[:-100]
        return self.recent[-1]

    def run(self, progress: bool = True, demos_path: str | None = None) -> dict[str, Any]:
        """Train to `cfg.steps`, saving the state every `ckpt_every` steps; write the checkpoint.
        On SIGINT/SIGTERM: stop at the step's end, save the state, raise TrainingInterrupted."""
        from tqdm import tqdm

        from common.shutdown import stop_requests
        from policy.checkpoint import read_config, save_checkpoint
        from policy.config import to_dict
        from policy.errors import TrainingInterrupted

        cfg = self.cfg
        self.out_dir.mkdir(parents=True, exist_ok=True)
        bar = tqdm(total=cfg.steps, initial=self.step, desc="vlash", unit="step", disable=not progress,
                   dynamic_ncols=True)
        t_last = time.monotonic()
        with open(self.out_dir / "train_log.jsonl", "a" if self.step else "w") as log, stop_requests() as stop:
            while self.step < cfg.steps:
                if stop.requested:  # at a step's end, so the saved state is whole
                    bar.close()
                    self.save_state()
                    logger.warning("vlash: stopped at step %d of %d; resumable state saved in %s",
                                   self.step, cfg.steps, self.out_dir)
                    raise TrainingInterrupted(str(self.out_dir), self.step, cfg.steps, int(stop.signum))
                self.train_step()
                now = time.monotonic()
                self.elapsed_s += now - t_last
                t_last = now
                bar.update(1)
                if self.step % cfg.log_every == 0 or self.step == cfg.steps:
                    mean = float(np.mean(self.recent[-cfg.log_every:]))
                    bar.set_postfix(loss=f"{mean:.4f}")
                    log.write(json.dumps({"step": self.step, "loss": mean,
                                          "elapsed_s": round(self.elapsed_s, 1)}) + "\n")
                    log.flush()
                if self.step % cfg.ckpt_every == 0 and self.step < cfg.steps:
                    self.save_state()
        bar.close()
        self.model.eval()
        train = dataclasses.replace(self.base_train, name="vlash", steps=cfg.steps, batch_size=cfg.batch_size,
                                    lr=cfg.lr, seed=cfg.seed)
        meta = {"train": to_dict(train), "init_from": str(self.init_from), "vlash": dataclasses.asdict(cfg),
                "summary": {"steps": cfg.steps, "train_time_s": round(self.elapsed_s, 1),
                            "final_loss_last100": float(np.mean(self.recent)), "demos": demos_path,
                            "demos_fingerprint": self.data.fingerprint,
                            "base_demos_fingerprint": read_config(self.init_from).get("summary", {}).get(
                                "demos_fingerprint")}}
        save_checkpoint(self.out_dir, self.model, meta)
        self.save_state()  # the finished run's state: `--resume --steps N` extends it
        return meta


def _truncate_log(path: Path, step: int) -> None:
    """Drop the log lines of steps after `step`, and torn ones (a crash after the last state save
    leaves both)."""
    if not path.is_file():
        return
    lines = path.read_text().splitlines()
    kept = []
    for line in lines:
        try:
            if json.loads(line)["step"] <= step:
                kept.append(line)
        except (ValueError, KeyError, TypeError):  # a line torn by the crash
            continue
    if len(kept) != len(lines):
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text("".join(line + "\n" for line in kept))
        tmp.replace(path)


def train_vlash(init_from: Path, demos: Any, out_dir: Path, cfg: VlashConfig, cache_root: Path | None = None,
                progress: bool = True, demos_path: str | None = None, resume: bool = False) -> dict[str, Any]:
    """Fine-tune `init_from` (a single-path checkpoint) with image/state offsets; save to out_dir.
    `resume` continues from the state a stopped or crashed run left in out_dir."""
    trainer = VlashTrainer(init_from, demos, out_dir, cfg, cache_root, progress=progress)
    if resume:
        trainer.load_state()
    return trainer.run(progress=progress, demos_path=demos_path)
