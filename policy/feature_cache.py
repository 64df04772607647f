"""Disk cache of the frozen modules' outputs over a demonstration set.

Everything frozen is computed once per demo set: EfficientNet-Lite last-stage tokens of every
backbone camera frame (N, P, C) fp16, pooled 1280-d embeddings for the edge encoder (N, 1280) fp16,
stride-16 map tokens (N, P16, C16) fp16 for an edge whose z_t reads them ("map16", "map16+32"), and
the MiniLM embedding of every episode's instruction (E, 384).  Training then only runs the small
trainable transformer and heads.  Location: $CLOUDEDGE_CACHE, else data/cache/policy.
Entries are per episode, keyed by a hash of the episode, so a growing demo set only encodes
its new episodes.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from policy.config import EDGE_MAP_STRIDES
from policy.errors import DemoDataError

logger = logging.getLogger(__name__)

#: torch intra-op threads each cache entry is encoded with, whatever the caller's count
#: (build_cache runs one episode per thread instead); recorded in every entry as `encode_threads`.
ENCODE_THREADS = 1


class ImageFrames(Protocol):
    """(N, H, W, 3) uint8 images: an ndarray, or anything indexed like one on its first axis
    (sim.jpeg_frames.JpegFrames, which decodes the indexed frames from JPEG)."""

    @property
    def shape(self) -> tuple[int, ...]: ...

    @property
    def dtype(self) -> Any: ...

    @property
    def ndim(self) -> int: ...

    def __len__(self) -> int: ...

    def __getitem__(self, key: Any) -> np.ndarray: ...


class DemoArraysLike(Protocol):
    """The fields of sim.demos.DemoArrays the policy reads (see the demonstrations contract)."""

    agentview: ImageFrames
    wrist: ImageFrames
    proprio: np.ndarray
    actions: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    task_id: list[str]
    instruction: list[str]
    seed: list[int]
    suite: list[str]
    action_chunks: np.ndarray | None  # (N, H, 7) per-step chunk labels, or None: chunks from `actions`


def default_cache_root() -> Path:
    return Path(os.environ.get("CLOUDEDGE_CACHE", "data/cache/policy"))


def validate_demos(d: DemoArraysLike) -> None:
    """Shapes and dtypes per the contract; raises DemoDataError naming the field."""
    n = len(d.actions)
    if n == 0:
        raise DemoDataError("demo set is empty (0 frames)")
    for name, shape, dtype in (("agentview", (n, None, None, 3), np.uint8), ("wrist", (n, None, None, 3), np.uint8),
                               ("proprio", (n, 8), None), ("actions", (n, 7), None)):
        arr = getattr(d, name)
        if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
            raise DemoDataError(f"{name} has shape {arr.shape}, expected {shape}")
        if dtype is not None and arr.dtype != dtype:
            raise DemoDataError(f"{name} has dtype {arr.dtype}, expected {np.dtype(dtype)}")
    chunks = d.action_chunks
    if chunks is not None and (chunks.ndim != 3 or chunks.shape[0] != n or chunks.shape[2] != 7 or chunks.shape[1] < 1):
        raise DemoDataError(f"action_chunks has shape {chunks.shape}, expected ({n}, H, 7)")
    n_ep = int(np.max(d.episode)) + 1
    for name in ("task_id", "instruction", "seed"):
        if len(getattr(d, name)) < n_ep:
            raise DemoDataError(f"{name} has {len(getattr(d, name))} entries for {n_ep} episodes")


def fingerprint(d: DemoArraysLike) -> str:
    """Hash of the demo set's actions, indices, instructions and a strided sample of its images."""
    h = hashlib.sha256()
    for arr in (d.actions, d.episode, d.step, d.proprio):
        h.update(np.ascontiguousarray(arr).tobytes())
    if d.action_chunks is not None:
        h.update(np.ascontiguousarray(d.action_chunks).tobytes())
    stride = max(1, len(d.actions) // 64)
    h.update(np.ascontiguousarray(d.agentview[::stride]).tobytes())
    h.update(np.ascontiguousarray(d.wrist[::stride]).tobytes())
    h.update(json.dumps([list(d.task_id), list(d.instruction), [int(s) for s in d.seed]]).encode())
    return h.hexdigest()[:20]


def episode_key(d: DemoArraysLike, e: int, frames: np.ndarray) -> str:
    """Cache key of one episode: its identity, actions, proprio and a sample of its images."""
    h = hashlib.sha256()
    h.update(json.dumps([d.task_id[e], int(d.seed[e]), d.suite[e] if len(d.suite) > e else ""]).encode())
    for arr in (d.actions[frames], d.proprio[frames], d.agentview[frames[::8]], d.wrist[frames[::8]]):
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:24]


@dataclass
class FeatureCache:
    """Frozen-module outputs aligned with the demo arrays' flat frame index."""

    tokens: dict[str, np.ndarray]  # "<variant>/<camera>" → (N, P, C) fp16 trunk tokens
    pooled: dict[str, np.ndarray]  # "<variant>/<camera>" → (N, 1280) fp16 pooled embeddings
    lang: np.ndarray  # (E, 384) float32 instruction embeddings per episode
    path: Path
    tokens16: dict[str, np.ndarray] = field(default_factory=dict)  # "<variant>/<camera>" → (N, P16, C16) fp16

    def image_tokens(self, variant: str, cameras: Sequence[str], frames: np.ndarray) -> np.ndarray:
        """(B, n_cam·P, C) float32 backbone image tokens of the given frames."""
        return np.concatenate([self.tokens[f"{variant}/{c}"][frames] for c in cameras], axis=1).astype(np.float32)

    def edge_features(self, variant: str, cameras: Sequence[str], frames: np.ndarray,
                      feature: str = "pooled") -> np.ndarray:
        """(B, n_cam·1280) float32 z_t of the given frames; `feature` "map": each camera's trunk
        tokens flattened, (B, n_cam·P·C); "map16": its stride-16 tokens; "map16+32": both, per camera
        in that order (ModelConfig.edge_feature, policy.config.EDGE_MAP_STRIDES)."""
        strides = EDGE_MAP_STRIDES.get(feature, ())
        if strides:
            tables = {16: self.tokens16, 32: self.tokens}
            missing = [(c, st) for c in cameras for st in strides if f"{variant}/{c}" not in tables[st]]
            if missing:
                raise DemoDataError(f"edge feature {feature!r}: the cache holds no {variant} maps of "
                                    + ", ".join(f"{c} at stride {st}" for c, st in missing))
            return np.concatenate([tables[st][f"{variant}/{c}"][frames].reshape(len(frames), -1)
                                   for c in cameras for st in strides], axis=1).astype(np.float32)
        return np.concatenate([self.pooled[f"{variant}/{c}"][frames] for c in cameras], axis=1).astype(np.float32)


def build_cache(d: DemoArraysLike, token_variants: Sequence[str], pooled_variants: Sequence[str],
                cameras: Sequence[str] = ("agentview", "wrist"), root: Path | None = None,
                progress: bool = True, batch_size: int = 16,
                token_cameras: Sequence[str] | None = None,
                map16_variants: Sequence[str] = (), map16_cameras: Sequence[str] = ()) -> FeatureCache:
    """Load, or compute and store, the frozen features this demo set and these variants need.

    Entries are per episode (`<root>/<variant>_<camera>/<episode key>.npz`), so a growing demo set
    only encodes its new episodes.  Every entry stores both outputs; `token_cameras` (default: all
    `cameras`) limits which cameras' tokens are loaded into memory — an edge-only camera needs just
    its pooled embedding (the wrist tokens of 76.5k frames would be 0.8 GB).  `map16_variants` ×
    `map16_cameras`: also the stride-16 map tokens (folder `<variant>-s16_<camera>`; 1.1 GB per
    camera for 76.5k Lite0 frames), for edge heads whose z_t reads them ("map16", "map16+32")."""
    import torch
    from tqdm import tqdm

    from policy.efficientnet_lite import channels_last, encode_images, encode_map_tokens, load_efficientnet_lite

    validate_demos(d)
    root = root or default_cache_root()
    starts = np.flatnonzero(np.r_[True, d.episode[1:] != d.episode[:-1]])
    bounds = list(zip(starts, np.r_[starts[1:], len(d.episode)]))
    keys = [episode_key(d, int(d.episode[a]), np.arange(a, b)) for a, b in bounds]

    workers = max(1, torch.get_num_threads())

    def fill(folder: Path, variant: str, cam: str, desc: str,
             encode: Callable[[Any, np.ndarray], dict[str, np.ndarray]]) -> None:
        """Encode and store every episode whose entry `folder` lacks (written atomically), one
        episode per thread at one torch thread each: an entry's bits then do not depend on the
        caller's thread count (at two intra-op threads 2–3e-4 of the fp16 entries differed,
        bench/cache_threads.py), and `workers` threads still use the cores."""
        folder.mkdir(parents=True, exist_ok=True)
        todo = [i for i, k in enumerate(keys) if not (folder / f"{k}.npz").exists()]
        if not todo:
            return
        model = channels_last(load_efficientnet_lite(variant))
        images = getattr(d, cam)

        def one(i: int) -> None:
            torch.set_num_threads(ENCODE_THREADS)  # this OS thread's intra-op pool (OpenMP is per thread)
            a, b = bounds[i]
            with torch.inference_mode():
                out = encode(model, images[a:b])
            tmp = folder / f"{keys[i]}.tmp{os.getpid()}-{threading.get_ident()}.npz"
            np.savez(tmp, **out, encode_threads=np.int64(ENCODE_THREADS))
            os.replace(tmp, folder / f"{keys[i]}.npz")

        before = torch.get_num_threads()
        pool = ThreadPoolExecutor(max_workers=workers)
        try:
            for _ in tqdm(pool.map(one, todo), total=len(todo), desc=desc, disable=not progress, unit="episode"):
                pass
        finally:  # on an error or Ctrl-C, the episodes not started are dropped, not encoded first
            pool.shutdown(wait=True, cancel_futures=True)
            torch.set_num_threads(before)
        logger.info("%s: %d new episodes in %s (%d threads at %d torch thread each)",
                    desc, len(todo), folder, workers, ENCODE_THREADS)

    warned: set[Path] = set()

    def load(folder: Path, name: str) -> np.ndarray:
        parts, unpinned = [], 0
        for k in keys:
            with np.load(folder / f"{k}.npz", allow_pickle=False) as z:
                parts.append(z[name])
                unpinned += "encode_threads" not in z.files
        if unpinned and folder not in warned:
            warned.add(folder)
            logger.warning("%s: %d of %d entries were encoded before the cache fixed its torch thread "
                           "count, so a rebuild may differ from them in ~3e-4 of their fp16 values; "
                           "delete the folder to rebuild it", folder, unpinned, len(keys))
        return np.concatenate(parts)

    def tokens_and_pooled(model: Any, images: np.ndarray) -> dict[str, np.ndarray]:
        t, p = encode_images(model, images, batch_size=batch_size)
        return {"tokens": t, "pooled": p}

    def stride16(model: Any, images: np.ndarray) -> dict[str, np.ndarray]:
        return {"tokens": encode_map_tokens(model, images, 16, batch_size=batch_size)}

    tokens: dict[str, np.ndarray] = {}
    pooled: dict[str, np.ndarray] = {}
    for variant in sorted(set(token_variants) | set(pooled_variants)):
        for cam in cameras:
            key, folder = f"{variant}/{cam}", root / f"{variant}_{cam}"
            fill(folder, variant, cam, f"cache {key}", tokens_and_pooled)
            pooled[key] = load(folder, "pooled")
            if variant in token_variants and (token_cameras is None or cam in token_cameras):
                tokens[key] = load(folder, "tokens")
    tokens16: dict[str, np.ndarray] = {}
    for variant in sorted(set(map16_variants)):
        for cam in map16_cameras:
            key, folder = f"{variant}/{cam}", root / f"{variant}-s16_{cam}"
            fill(folder, variant, cam, f"cache {key} stride 16", stride16)
            tokens16[key] = load(folder, "tokens")
    from policy.minilm import SentenceEncoder

    unique = sorted(set(d.instruction))
    emb = SentenceEncoder().encode(unique)
    lang = emb[[unique.index(s) for s in d.instruction]]
    return FeatureCache(tokens, pooled, lang, root, tokens16)
