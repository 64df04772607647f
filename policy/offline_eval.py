"""Offline stale-vs-fresh diagnostic (the paper's supplementary protocol, on our held-out demos).

For held-out demonstration states t (step ≥ max d, so every offset is a real delay) and fixed
offsets d, the backbone sees the observation o_{t-d} (images and, by default, proprio of t-d: what
the cloud would have received; `current_proprio=True` keeps proprio current as the paper's probe
does) while the edge head always gets the current z_t.  Reported per model and d, in normalised
action units (the checkpoint's q01/q99 bounds):
  E_demo(d) = E|â(d) − a|   D_a(d) = E|â(d) − â(0)|   D_h(d) = E[1 − cos(h_t, h_{t-d})]   κ = D_a/(D_h+ε)
and E_demo per action dimension, and over the *closing states* only: those whose target chunk
closes the gripper while its first action still holds it open (the states where the head decides
when to grasp; the gripper is the last action dimension, > 0 closes).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policy.checkpoint import load_checkpoint
from policy.training import TrainData, make_batch

logger = logging.getLogger(__name__)

DELAYS: tuple[int, ...] = (0, 1, 3, 5, 8, 10, 15, 20)
EPS = 1e-6


def closing_states(target: torch.Tensor) -> torch.Tensor:
    """Rows of a (N, T, A) env-unit action chunk whose gripper opens the chunk and closes within it."""
    grip = target[:, :, -1]
    return (grip[:, 0] <= 0) & (grip > 0).any(dim=1)


def eval_states(data: TrainData, max_delay: int, max_states: int, seed: int) -> np.ndarray:
    """Held-out frames with step ≥ max_delay, subsampled to at most `max_states` (fixed seed)."""
    frames = data.heldout_frames
    frames = frames[data.index.step[frames] >= max_delay]
    if len(frames) > max_states:
        frames = np.sort(np.random.default_rng(seed).choice(frames, size=max_states, replace=False))
    return frames


@torch.inference_mode()
def evaluate_model(checkpoint_dir: Path, data: TrainData, frames: np.ndarray,
                   delays: Sequence[int] = DELAYS, current_proprio: bool = False,
                   batch_size: int = 256) -> dict[str, Any]:
    """Per-delay metrics of one checkpoint on `frames`."""
    model, config = load_checkpoint(checkpoint_dir)
    cfg = model.cfg
    sums = {d: {"e_demo": 0.0, "d_a": 0.0, "d_h": 0.0} for d in delays}
    per_dim = {d: torch.zeros(cfg.action_dim, dtype=torch.float64) for d in delays}
    closing = {d: 0.0 for d in delays}
    n_closing = 0
    for s in range(0, len(frames), batch_size):
        f = frames[s:s + batch_size]
        fresh = make_batch(data, cfg, f, None)
        target = model.normalize_actions(fresh.target)
        close = closing_states(fresh.target)
        n_closing += int(close.sum())
        p_now = model.normalize_proprio(fresh.proprio)
        h0 = a0 = None
        for d in sorted(delays):
            stale = make_batch(data, cfg, f - d, None)
            p_cloud = p_now if current_proprio else model.normalize_proprio(stale.proprio)
            h = model.encode(stale.tokens, fresh.lang, p_cloud, model.keypoints(stale.images))
            a = model.act(h, model.edge_z(fresh.z, fresh.edge_images), p_now,
                          torch.full((len(f),), int(d)))  # h's age: d (every state has step >= max delay)
            if d == 0:
                h0, a0 = h, a
            assert h0 is not None and a0 is not None, "delays must include 0"
            cos = torch.nn.functional.cosine_similarity(h.flatten(1), h0.flatten(1), dim=1)
            err = (a - target).abs()
            sums[d]["e_demo"] += float(err.mean(dim=(1, 2)).sum())
            per_dim[d] += err.mean(dim=1).sum(dim=0).double()
            closing[d] += float(err[close].mean(dim=(1, 2)).sum())
            sums[d]["d_a"] += float((a - a0).abs().mean(dim=(1, 2)).sum())
            sums[d]["d_h"] += float((1.0 - cos).sum())
    n = len(frames)
    per_delay = {}
    for d in delays:
        m = {k: v / n for k, v in sums[d].items()}
        m["kappa"] = m["d_a"] / (m["d_h"] + EPS) if d else None
        m["e_demo_per_dim"] = [float(v) / n for v in per_dim[d]]
        m["e_demo_closing"] = closing[d] / n_closing if n_closing else None
        per_delay[str(d)] = m
    e0 = per_delay[str(min(delays))]["e_demo"]
    e_max = per_delay[str(max(delays))]["e_demo"]
    return {"checkpoint": str(checkpoint_dir), "head": cfg.head, "name": config.get("train", {}).get("name"),
            "per_delay": per_delay, "ratio_stale_max_over_fresh": e_max / max(e0, EPS),
            "closing_states": n_closing}


def offline_eval(checkpoints: Sequence[Path], data: TrainData, delays: Sequence[int] = DELAYS,
                 max_states: int = 2000, seed: int = 0, current_proprio: bool = False) -> dict[str, Any]:
    """All checkpoints on the same held-out states; `target_met` is the docs' offline criterion
    (CloudEdge E_demo(20) ≤ 2 × E_demo(0)) for every vision-head model."""
    if 0 not in delays:
        raise ValueError("delays must include 0")
    frames = eval_states(data, max(delays), max_states, seed)
    if len(frames) == 0:
        raise ValueError(f"no held-out states with step >= {max(delays)}")
    models = [evaluate_model(Path(c), data, frames, delays, current_proprio) for c in checkpoints]
    return {"states": int(len(frames)), "heldout_episodes": int(data.heldout_episode.sum()),
            "delays": list(delays), "current_proprio": current_proprio, "models": models}
