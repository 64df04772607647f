"""Grounding auxiliary: the backbone's h must say where the named object and its place site are.

Training-only (inference never reads it).  `GroundingData` holds the frozen backbone tokens of
rendered reset scenes (`sim.grounding_scenes`, built by the CLI layer, which may import sim) and,
per (scene, task) pair, the world xy of the task's goal object and goal site.  The model's
`grounding_head` (`PolicyModel.ground`) reads the mean of h over the action queries, and
`grounding_loss` is its L1 against those four coordinates in table units (TABLE_CENTRE_M,
TABLE_HALF_EXTENT_M).  Every task's instruction goes with every scene of its group, so a scene
teaches what each instruction names in it: the demos cannot (the object suite's 160 demos hold 40
layouts), and that is where the policy takes the wrong object (docs/training.md, "Grounding scenes").
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from policy.errors import ConfigError, DemoDataError

# The table region objects are placed in (sim.tasks.TABLE_REGION_M: x 0.33–0.68, y −0.26–0.26 m).
TABLE_CENTRE_M = (0.505, 0.0)
TABLE_HALF_EXTENT_M = (0.175, 0.26)
GROUNDING_FORMAT = 1  # version of the cached grounding file


class GroundingScenesLike(Protocol):
    """What `sim.grounding_scenes.GroundingScenes` provides (policy does not import sim)."""

    images: dict[str, np.ndarray]
    proprio: np.ndarray
    seeds: np.ndarray
    candidates_xy_m: np.ndarray
    task_ids: list[str]
    instructions: list[str]
    pair_scene: np.ndarray
    pair_task: np.ndarray
    pair_object_xy_m: np.ndarray
    pair_site_xy_m: np.ndarray
    pair_candidate: np.ndarray


@dataclass(frozen=True)
class GroundingData:
    """Frozen inputs and labels of the grounding pairs; the last `heldout_every`-th scenes of each
    group's seed order are held out (every scene whose index % heldout_every == heldout_every - 1)."""

    tokens: np.ndarray  # (S, n_cam·P, C) fp16 backbone tokens
    proprio: np.ndarray  # (S, 8) float32
    lang: np.ndarray  # (K, 384) float32 instruction embeddings
    candidates_xy_m: np.ndarray  # (S, MAX_CANDIDATES, 2), NaN-padded
    task_ids: list[str]
    pair_scene: np.ndarray  # (M,)
    pair_task: np.ndarray  # (M,)
    target: np.ndarray  # (M, 4) float32 object xy and site xy in table units
    pair_candidate: np.ndarray  # (M,)
    heldout_pair: np.ndarray  # (M,) bool

    @functools.cached_property
    def train_pairs(self) -> np.ndarray:  # drawn from every training step: computed once
        return np.flatnonzero(~self.heldout_pair)

    @functools.cached_property
    def heldout_pairs(self) -> np.ndarray:
        return np.flatnonzero(self.heldout_pair)


def to_table_units(xy_m: np.ndarray) -> np.ndarray:
    """World xy (…, 2) in metres → table units, about [−1, 1] over the placement region."""
    return ((xy_m - np.asarray(TABLE_CENTRE_M)) / np.asarray(TABLE_HALF_EXTENT_M)).astype(np.float32)


def from_table_units(u: np.ndarray) -> np.ndarray:
    return u * np.asarray(TABLE_HALF_EXTENT_M) + np.asarray(TABLE_CENTRE_M)


def cache_path(root: Path, variant: str, cameras: tuple[str, ...], suites: tuple[str, ...],
               scenes_per_group: int, seed_start: int) -> Path:
    """Where the grounding data of these settings is cached (the name carries all of them)."""
    key = json.dumps([GROUNDING_FORMAT, variant, cameras, suites, scenes_per_group, seed_start])
    digest = hashlib.sha256(key.encode()).hexdigest()[:12]
    return root / "grounding" / f"{variant}_{'+'.join(cameras)}_{scenes_per_group}_{digest}.npz"


def encode_scenes(scenes: GroundingScenesLike, variant: str, cameras: tuple[str, ...],
                  heldout_every: int = 10) -> GroundingData:
    """Backbone tokens of the scenes (frozen trunk, fp16 as the feature cache rounds them) and the
    instructions' embeddings (MiniLM)."""
    from policy.efficientnet_lite import encode_images, load_efficientnet_lite
    from policy.minilm import SentenceEncoder

    missing = [c for c in cameras if c not in scenes.images]
    if missing:
        raise DemoDataError(f"grounding scenes: no images of camera(s) {missing}; rendered: {sorted(scenes.images)}")
    model = load_efficientnet_lite(variant)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the feature cache encodes: the bits do not depend on the caller's threads
    try:
        tokens = np.concatenate([encode_images(model, scenes.images[c])[0] for c in cameras], axis=1)
    finally:
        torch.set_num_threads(threads)
    lang = SentenceEncoder().encode(list(scenes.instructions)).astype(np.float32)
    target = np.concatenate([to_table_units(scenes.pair_object_xy_m), to_table_units(scenes.pair_site_xy_m)], axis=1)
    return GroundingData(tokens=tokens.astype(np.float16), proprio=np.asarray(scenes.proprio, np.float32),
                         lang=lang, candidates_xy_m=np.asarray(scenes.candidates_xy_m, np.float32),
                         task_ids=list(scenes.task_ids), pair_scene=np.asarray(scenes.pair_scene),
                         pair_task=np.asarray(scenes.pair_task), target=target,
                         pair_candidate=np.asarray(scenes.pair_candidate),
                         heldout_pair=_heldout(np.asarray(scenes.seeds), np.asarray(scenes.pair_scene), heldout_every))


def _heldout(seeds: np.ndarray, pair_scene: np.ndarray, every: int) -> np.ndarray:
    if every < 2:
        raise ConfigError(f"grounding heldout_every={every} must be >= 2")
    return (seeds[pair_scene] % every) == every - 1


def save_grounding(path: Path, data: GroundingData) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, format=np.int64(GROUNDING_FORMAT), tokens=data.tokens, proprio=data.proprio, lang=data.lang,
             candidates_xy_m=data.candidates_xy_m, task_ids=np.asarray(data.task_ids), pair_scene=data.pair_scene,
             pair_task=data.pair_task, target=data.target, pair_candidate=data.pair_candidate,
             heldout_pair=data.heldout_pair)
    tmp.replace(path)


def load_grounding(path: Path) -> GroundingData:
    try:
        with np.load(path) as f:
            if int(f["format"]) != GROUNDING_FORMAT:
                raise DemoDataError(f"{path}: grounding format {int(f['format'])}, this code reads "
                                    f"{GROUNDING_FORMAT}; delete the file to rebuild it")
            return GroundingData(tokens=f["tokens"], proprio=f["proprio"], lang=f["lang"],
                                 candidates_xy_m=f["candidates_xy_m"], task_ids=[str(t) for t in f["task_ids"]],
                                 pair_scene=f["pair_scene"], pair_task=f["pair_task"], target=f["target"],
                                 pair_candidate=f["pair_candidate"], heldout_pair=f["heldout_pair"])
    except (OSError, KeyError, ValueError) as exc:
        raise DemoDataError(f"{path}: not a readable grounding file ({exc}); delete it to rebuild it") from exc


@dataclass
class GroundingBatch:
    tokens: torch.Tensor  # (B, n_tok, C) float32
    proprio: torch.Tensor  # (B, 8) raw
    lang: torch.Tensor  # (B, 384) raw embeddings
    target: torch.Tensor  # (B, 4) table units
    pairs: np.ndarray  # (B,)


def make_grounding_batch(data: GroundingData, pairs: np.ndarray) -> GroundingBatch:
    s = data.pair_scene[pairs]
    return GroundingBatch(tokens=torch.from_numpy(data.tokens[s].astype(np.float32)),
                          proprio=torch.from_numpy(data.proprio[s]),
                          lang=torch.from_numpy(data.lang[data.pair_task[pairs]]),
                          target=torch.from_numpy(data.target[pairs]), pairs=pairs)


def grounding_predict(model: Any, batch: GroundingBatch,
                      ground: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
    """(B, 4) object and site xy in table units for the batch's scenes and instructions: `ground`
    (default the model's own `ground`) applied to the model's h."""
    h = model.encode(batch.tokens, batch.lang, model.normalize_proprio(batch.proprio))
    return (model.ground if ground is None else ground)(h)


def grounding_loss(model: Any, batch: GroundingBatch) -> torch.Tensor:
    """Mean L1 over the four table-unit coordinates."""
    return (grounding_predict(model, batch) - batch.target).abs().mean()


@torch.no_grad()
def grounding_eval(model: Any, data: GroundingData, pairs: np.ndarray | None = None,
                   batch_size: int = 256, ground: Callable[[torch.Tensor], torch.Tensor] | None = None
                   ) -> dict[str, Any]:
    """On `pairs` (default: the held-out ones): the fraction whose predicted object xy is nearest
    the named object among the scene's movable objects, and the median object / site xy errors, cm;
    also per task.  `ground`: read h with this instead of the model's own output (a probe)."""
    pairs = data.heldout_pairs if pairs is None else np.asarray(pairs)
    if len(pairs) == 0:
        raise ConfigError("grounding_eval: no pairs to score")
    was_training = model.training
    model.eval()
    preds = []
    for i in range(0, len(pairs), batch_size):
        preds.append(grounding_predict(model, make_grounding_batch(data, pairs[i:i + batch_size]), ground).numpy())
    model.train(was_training)
    pred = np.concatenate(preds)
    obj_m, site_m = from_table_units(pred[:, :2]), from_table_units(pred[:, 2:])
    cand = data.candidates_xy_m[data.pair_scene[pairs]]  # (n, C, 2)
    dist = np.linalg.norm(cand - obj_m[:, None], axis=-1)
    nearest = np.argmin(np.where(np.isnan(dist), np.inf, dist), axis=1) == data.pair_candidate[pairs]  # NaN: padding
    target = data.target[pairs]
    err_obj = np.linalg.norm(obj_m - from_table_units(target[:, :2]), axis=1) * 100
    err_site = np.linalg.norm(site_m - from_table_units(target[:, 2:]), axis=1) * 100
    per_task = {}
    for k, task in enumerate(data.task_ids):
        m = data.pair_task[pairs] == k
        if m.any():
            per_task[task] = {"pairs": int(m.sum()), "nearest_named": round(float(nearest[m].mean()), 3),
                              "object_error_cm_median": round(float(np.median(err_obj[m])), 2)}
    return {"pairs": int(len(pairs)), "nearest_named": round(float(nearest.mean()), 3),
            "object_error_cm_median": round(float(np.median(err_obj)), 2),
            "site_error_cm_median": round(float(np.median(err_site)), 2), "per_task": per_task}
