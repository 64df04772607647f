"""Vectorised closed-loop rollouts under the delay protocol, in one process.

A `PolicyRunner` holds one checkpoint's model, its frozen image trunk / edge encoder and the
instruction embeddings.  `run_episodes` steps up to `n_envs` episodes in lock-step; per step it
batches every frozen-trunk pass and every backbone/head pass across the episodes.  Backbone and
head passes go in blocks of a fixed number of rows (`MODEL_BLOCK_ROWS`), so an episode's actions do
not depend on which episodes share its batch: at one torch thread (each sweep worker's), a re-run
reproduces every episode bit for bit, whatever the sweep plan, worker count or envs per worker.

Per episode a `FrameHistory` keeps the last d_max + 1 observations and, computed lazily and at most
once per frame, the frame's camera images (`CameraFrame`: only frames some query reads are ever
rendered), trunk tokens / edge embedding and (for backbone_proprio="frame") its cloud feature h.
h_{t−k} is then a lookup: what a cloud that received o_{t−k} would have sent.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.machine import cpu_model
from evaluation.delay import DelaySampler, env_seed, episode_rng
from evaluation.errors import EvalConfigError
from evaluation.grasp import GraspMonitor
from evaluation.methods import MethodSpec
from evaluation.weights_id import checkpoint_id
from policy.efficientnet_lite import trunk_tokens
from policy.inference import edge_embedding, edge_trunk_strides
from policy.offline_eval import EPS as DRIFT_EPS  # κ's ε, as the demo-state diagnostics use it
from sim.env import OBS_IMAGE_KEYS  # the camera keys a CameraFrame can render

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class EpisodeJob:
    """One evaluation episode."""

    suite: str
    task: str
    d_max: int
    seed: int  # evaluation seed (method seed)
    episode: int  # index within (task, seed)

    def to_dict(self) -> dict[str, Any]:
        return {"suite": self.suite, "task": self.task, "d_max": self.d_max, "seed": self.seed,
                "episode": self.episode}


def _channels_last(x: torch.Tensor) -> torch.Tensor:
    return x.contiguous(memory_format=torch.channels_last)


# Rows per backbone / head pass.  A GEMM's result for one row depends on how many rows it is computed
# with (≈ 1e-7 between 1 and 6 rows on this CPU's BLAS; not on the other rows' values or order), and a
# borderline episode flips on that.  So these passes always see exactly this many rows, the last
# block padded with copies of its first row.  6 = the sweep's default envs per worker: CloudEdge,
# which queries in every slot at every step, pads nothing.  At one torch thread the frozen trunk's
# convolutions are batch-invariant as they are (tested end to end), so frame features are not
# padded; at two, an image alone splits its work differently and differs by ≈ 1e-7.
MODEL_BLOCK_ROWS = 6


def eval_threads() -> int:
    """Torch threads per rollout process: $CLOUDEDGE_EVAL_THREADS, default 1 (the value the
    bit-for-bit reproducibility above holds at)."""
    import os

    raw = os.environ.get("CLOUDEDGE_EVAL_THREADS", "1")
    if not raw.strip().isdigit() or int(raw) < 1:
        raise EvalConfigError(f"CLOUDEDGE_EVAL_THREADS={raw!r}: expected an integer >= 1")
    return int(raw)


def this_host(torch_threads: int) -> dict[str, Any]:
    """An episode record's `host`: where its bits came from (kernels, and so borderline episodes,
    differ between CPUs and thread counts)."""
    return {"cpu_model": cpu_model(), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "torch_threads": torch_threads}


def in_blocks(fn: Callable[..., torch.Tensor], *batch: torch.Tensor | None,
              rows: int | None = MODEL_BLOCK_ROWS) -> torch.Tensor:
    """`fn(*batch)` computed in blocks of exactly `rows` rows (the last padded with copies of its first
    row, the padding's outputs dropped); `None` arguments pass through; rows=None: one plain pass."""
    if rows is None:
        return fn(*batch)
    if rows < 1:
        raise EvalConfigError(f"rows must be >= 1 or None, got {rows}")
    n = next(b.shape[0] for b in batch if b is not None)
    outs = []
    for lo in range(0, n, rows):
        take = min(rows, n - lo)
        idx = torch.cat([torch.arange(lo, lo + take), torch.full((rows - take,), lo)])
        outs.append(fn(*(None if b is None else b[idx] for b in batch))[:take])
    return torch.cat(outs)


class PolicyRunner:
    """One checkpoint, queried in batches.  Images are (N, H, W, 3) uint8."""

    def __init__(self, spec: MethodSpec, block_rows: int | None = MODEL_BLOCK_ROWS) -> None:
        """`block_rows`: rows per backbone / head pass (`in_blocks`); None = as many as are asked
        (faster for a few queries, but results then depend on the batch's composition)."""
        from policy.checkpoint import load_checkpoint
        from policy.efficientnet_lite import load_efficientnet_lite
        from policy.inference import model_version
        from policy.minilm import SentenceEncoder

        if block_rows is not None and block_rows < 1:
            raise EvalConfigError(f"block_rows must be >= 1 or None, got {block_rows}")
        self.spec = spec
        self.block_rows = block_rows
        self.model, config = load_checkpoint(Path(spec.checkpoint))
        self.cfg = self.model.cfg
        self.version = model_version(config)
        self.weights = checkpoint_id(Path(spec.checkpoint))  # evaluation.weights_id: tensors' and file's digest
        if spec.mode == "vision" and self.cfg.head != "vision":
            raise EvalConfigError(f"method {spec.name}: mode 'vision' needs a vision-head checkpoint, "
                                  f"{spec.checkpoint} has head={self.cfg.head!r}")
        if spec.mode == "chunk" and spec.exec_horizon > self.cfg.chunk_len:
            raise EvalConfigError(f"method {spec.name}: exec_horizon={spec.exec_horizon} > chunk_len "
                                  f"{self.cfg.chunk_len}")
        # channels-last: the fastest layout for the depthwise convs on this CPU (policy/efficientnet_lite.py)
        self.trunk = load_efficientnet_lite(self.cfg.image_trunk).to(memory_format=torch.channels_last)
        self.edge = None
        if self.cfg.uses_edge_vision:
            self.edge = (self.trunk if self.cfg.edge_encoder == self.cfg.image_trunk
                         else load_efficientnet_lite(self.cfg.edge_encoder).to(memory_format=torch.channels_last))
        cams = list(self.cfg.backbone_cameras) + (list(self.cfg.edge_cameras) if self.cfg.uses_edge_vision else [])
        self.cameras: tuple[str, ...] = tuple(dict.fromkeys(cams))  # the cameras the policy reads
        self._sentences = SentenceEncoder()
        self._lang: dict[str, torch.Tensor] = {}

    def lang(self, instruction: str) -> torch.Tensor:
        if instruction not in self._lang:
            self._lang[instruction] = torch.from_numpy(np.asarray(self._sentences.encode([instruction])[0],
                                                                  np.float32))
        return self._lang[instruction]

    @torch.inference_mode()
    def frame_features(self, frames: Sequence[Mapping[str, np.ndarray]]
                       ) -> list[tuple[tuple[np.ndarray, np.ndarray | None], np.ndarray | None]]:
        """Per frame: ((backbone image tokens (n_cam·P, C) float32, spatial keypoints (n_cam·K, 2) or
        None), z = edge embedding or None).  Same arithmetic as policy.inference (fp16 round trip as
        in the training cache)."""
        cams = list(self.cfg.backbone_cameras)
        imgs = np.stack([f[c] for f in frames for c in cams])  # (N·n_cam, H, W, 3)
        n, nc = len(frames), len(cams)
        # z_t per edge camera: reuse the backbone's trunk maps where the encoder and camera are the
        # same (the agentview under the default Lite0); the edge trunk runs only on the other cameras
        ecams = list(self.cfg.edge_cameras) if self.edge is not None else []
        shared = [c for c in ecams if self.edge is self.trunk and c in cams]
        own = [c for c in ecams if c not in shared]
        # the edge's z_t reads the trunk maps at its own strides (16 for "map16"): collect them on the way
        estrides = edge_trunk_strides(self.cfg.edge_feature) if self.edge is not None else ()
        strides = tuple(sorted({32, *estrides})) if self.edge is self.trunk else (32,)
        eimgs = np.stack([f[c] for c in own for f in frames]) if own else None  # camera-major: (n_own·N, H, W, 3)
        # One trunk pass over both cameras' images where the encoder is the same: the frozen trunk is
        # batch-invariant at one thread (a row's bits do not depend on its batch), so this is the two
        # passes' result bit for bit; a CloudEdge env-step ≈ 3 % cheaper (bench/bench_eval.py, docs/results.md).
        merged = eimgs is not None and self.edge is self.trunk
        x = np.concatenate([imgs, eimgs]) if merged else imgs
        all_maps = self.trunk.trunk_maps(_channels_last(self.trunk.preprocess(torch.from_numpy(x))), strides)
        if merged:
            emaps = {st: all_maps[st][n * nc:] for st in estrides}
            all_maps = {st: m[:n * nc] for st, m in all_maps.items()}
        elif eimgs is not None:
            emaps = self.edge.trunk_maps(_channels_last(self.edge.preprocess(torch.from_numpy(eimgs))), estrides)
        maps = all_maps[32]
        tokens = trunk_tokens(maps).float().reshape(n, nc * maps.shape[2] * maps.shape[3], -1)
        kp = self.model.keypoints(torch.from_numpy(imgs).reshape(n, nc, *imgs.shape[1:]))
        z = None
        if self.edge is not None:
            per_cam: dict[str, dict[int, torch.Tensor]] = {
                c: {st: all_maps[st][[i * nc + cams.index(c) for i in range(n)]] for st in estrides} for c in shared}
            if eimgs is not None:
                per_cam.update({c: {st: m[j * n:(j + 1) * n] for st, m in emaps.items()} for j, c in enumerate(own)})
            z = torch.cat([edge_embedding(self.edge, per_cam[c], self.cfg.edge_feature) for c in ecams], dim=1)
            kimgs = None
            if self.cfg.edge_keypoints:  # + the head's trainable keypoints of the current edge images
                kcams = self.cfg.edge_keypoint_cameras
                kimgs = torch.from_numpy(np.stack([np.stack([f[c] for c in kcams]) for f in frames]))
            z = self.model.edge_z(z, kimgs)  # (and the head's encoder tail, where it has one)
        return [((tokens[i].numpy(), None if kp is None else kp[i].numpy()), None if z is None else z[i].numpy())
                for i in range(n)]

    @torch.inference_mode()
    def encode(self, inputs: Sequence[tuple[np.ndarray, np.ndarray | None]], langs: Sequence[torch.Tensor],
               proprio: Sequence[np.ndarray]) -> np.ndarray:
        """Backbone on per-frame (tokens, keypoints) from `frame_features`: (B, L, D) float32 features."""
        p = self.model.normalize_proprio(torch.from_numpy(np.stack(proprio).astype(np.float32)))
        kp = (torch.from_numpy(np.stack([k for _, k in inputs])) if self.cfg.spatial_keypoints else None)
        h = in_blocks(self.model.encode, torch.from_numpy(np.stack([t for t, _ in inputs])), torch.stack(list(langs)),
                      p, kp, rows=self.block_rows)
        return h.numpy()

    @torch.inference_mode()
    def act(self, h: np.ndarray, z: Sequence[np.ndarray] | None, proprio: Sequence[np.ndarray],
            age_steps: Sequence[int] | None = None) -> np.ndarray:
        """Head: (B, T, A) denormalised action chunks in the env's [-1, 1] units."""
        return self.executed(self.head_outputs(h, z, proprio, age_steps))

    @torch.inference_mode()
    def head_outputs(self, h: np.ndarray, z: Sequence[np.ndarray] | None, proprio: Sequence[np.ndarray],
                     age_steps: Sequence[int] | None = None) -> np.ndarray:
        """Head: (B, T, A) chunks in the model's normalised action units (what the L1 losses and the
        offline D_a read); `executed` turns them into `act`'s chunks.  `age_steps`: each h's age in
        steps (t − its source frame), read by a head with model.feature_age_max_steps (which needs it)."""
        ht = torch.from_numpy(np.asarray(h, np.float32))
        if self.cfg.head == "single":
            return in_blocks(self.model.act, ht, rows=self.block_rows).numpy()
        zt = torch.from_numpy(np.stack(z)) if z is not None and self.edge is not None else None
        p = (self.model.normalize_proprio(torch.from_numpy(np.stack(proprio).astype(np.float32)))
             if self.cfg.edge_proprio else None)
        age = None
        if self.cfg.feature_age_max_steps:
            if age_steps is None:
                raise EvalConfigError(f"method {self.spec.name}: its head reads the feature's age "
                                      f"(model.feature_age_max_steps); pass age_steps")
            age = torch.as_tensor(np.asarray(age_steps, np.int64))
        return in_blocks(self.model.act, ht, zt, p, age, rows=self.block_rows).numpy()

    @torch.inference_mode()
    def executed(self, normalised: np.ndarray) -> np.ndarray:
        """Normalised head outputs → the executed chunks (denormalised; the gripper as configured)."""
        return self.model.output_actions(torch.from_numpy(normalised)).numpy()


class FrameHistory:
    """The observations of one episode from t − d_max on, with lazily memoised per-frame features."""

    def __init__(self, d_max: int) -> None:
        self.d_max = d_max
        self.obs: dict[int, Mapping[str, np.ndarray]] = {}
        self.feats: dict[int, tuple[tuple[np.ndarray, np.ndarray | None], np.ndarray | None]] = {}
        self.h: dict[int, np.ndarray] = {}

    def push(self, t: int, obs: Mapping[str, np.ndarray]) -> None:
        self.obs[t] = obs
        oldest = t - self.d_max
        for store in (self.obs, self.feats, self.h):
            for key in [k for k in store if k < oldest]:
                del store[key]


@dataclass
class ReplanStats:
    """How much each new chunk changed the plan: at a re-plan, its first action against the action
    the chunk it replaces had planned for the same step (when that chunk still reached it).  Sums
    over the re-plans of one episode, in the env's [-1, 1] action units; `gripper_flips` counts the
    re-plans whose gripper command has the other sign (open against close) than the old plan's."""

    n: int = 0
    position: float = 0.0  # sum of the L2 change of the translation command (dims 0-2)
    rotation: float = 0.0  # dims 3-5
    gripper: float = 0.0  # sum of |change| of the gripper command (dim 6)
    gripper_flips: int = 0
    command: float = 0.0  # sum of the L2 norm of the new translation command: the scale of `position`

    def add(self, planned: np.ndarray, new: np.ndarray) -> None:
        delta = np.asarray(new, np.float64) - np.asarray(planned, np.float64)
        self.n += 1
        self.position += float(np.linalg.norm(delta[:3]))
        self.command += float(np.linalg.norm(np.asarray(new, np.float64)[:3]))
        self.rotation += float(np.linalg.norm(delta[3:6]))
        self.gripper += abs(float(delta[6]))
        self.gripper_flips += int((planned[6] >= 0) != (new[6] >= 0))

    def summary(self) -> dict[str, Any]:
        """Per re-plan means (None without a re-plan) and the flip count."""
        mean = (lambda v: round(v / self.n, 5)) if self.n else (lambda v: None)
        return {"n": self.n, "position": mean(self.position), "rotation": mean(self.rotation),
                "gripper": mean(self.gripper), "gripper_flips": self.gripper_flips,
                "command": mean(self.command)}


@dataclass
class DriftStats:
    """Closed-loop drift: at each query of a vision-head episode whose cloud feature is stale (source
    frame before t), the stale plan against the plan the head makes from the current frame's feature,
    with the same z_t and proprio. D_h = 1 − cos(h_{t−k}, h_t) and D_a = mean |â_stale − â_fresh| over
    the chunk, in the model's normalised action units: policy.offline_eval's definitions, on the states
    the policy itself visits instead of demo states. Sums over the episode's stale queries."""

    n: int = 0
    d_h: float = 0.0
    d_a: float = 0.0
    d_a_first: float = 0.0  # the first action of the chunk only: the one a vision head executes
    k: int = 0  # sum of the stale queries' offsets

    def add(self, k: int, h_stale: np.ndarray, h_fresh: np.ndarray, a_stale: np.ndarray,
            a_fresh: np.ndarray) -> None:
        u, v = np.asarray(h_stale, np.float64).ravel(), np.asarray(h_fresh, np.float64).ravel()
        cos = float(u @ v / max(np.linalg.norm(u) * np.linalg.norm(v), 1e-12))
        diff = np.abs(np.asarray(a_stale, np.float64) - np.asarray(a_fresh, np.float64))
        self.n += 1
        self.k += int(k)
        self.d_h += 1.0 - cos
        self.d_a += float(diff.mean())
        self.d_a_first += float(diff[0].mean())

    def summary(self) -> dict[str, Any]:
        """Per stale query means (None without one) and κ = D_a / D_h (offline_eval's ratio of means)."""
        if not self.n:
            return {"n": 0, "mean_k": None, "d_h": None, "d_a": None, "d_a_first": None, "kappa": None}
        d_h, d_a = self.d_h / self.n, self.d_a / self.n
        return {"n": self.n, "mean_k": round(self.k / self.n, 4), "d_h": round(d_h, 7), "d_a": round(d_a, 7),
                "d_a_first": round(self.d_a_first / self.n, 7), "kappa": round(d_a / (d_h + DRIFT_EPS), 5)}


@dataclass(eq=False)  # identity semantics: slots are compared with `is`, never by value
class _Slot:
    job: EpisodeJob
    env: Any
    sampler: DelaySampler
    history: FrameHistory
    instruction: str
    max_steps: int
    t: int = 0
    chunk: np.ndarray | None = None
    chunk_pos: int = 0
    ks: list[int] = field(default_factory=list)
    queries: int = 0
    started: float = field(default_factory=time.monotonic)
    trace: list[dict[str, Any]] | None = None
    replan: ReplanStats = field(default_factory=ReplanStats)
    past: list[tuple[int, np.ndarray]] = field(default_factory=list)  # temporal ensembling: (t predicted, chunk)
    drift: DriftStats | None = None  # closed-loop drift (run_episodes(drift=True), vision heads only)


def ensemble_action(past: Sequence[tuple[int, np.ndarray]], t: int, decay: float) -> np.ndarray:
    """Temporal ensembling: the mean of what every chunk still covering step t planned for it, a chunk
    predicted `age` = t - t_pred steps ago weighing decay**age (0**0 = 1: decay 0 is the newest alone)."""
    rows, weights = [], []
    for t_pred, chunk in past:
        age = t - t_pred
        if 0 <= age < len(chunk):
            rows.append(chunk[age])
            weights.append(decay ** age)
    if not rows:
        raise ValueError(f"no chunk covers step {t}")
    w = np.asarray(weights, np.float64)
    return (np.asarray(rows, np.float64) * w[:, None]).sum(0).astype(np.float32) / np.float32(w.sum())


# What mjv_updateScene reads of an MjData for this scene (geoms, cameras, lights, tendons, mocap
# bodies): the kinematics the last mj_step computed.  A frame keeps copies of these few KB; a whole
# MjData copy would keep its 2 MB buffer (and the bit-exact test below would catch a missing field).
RENDER_FIELDS: tuple[str, ...] = ("qpos", "mocap_pos", "mocap_quat", "xpos", "xquat", "xmat", "geom_xpos",
                                  "geom_xmat", "site_xpos", "site_xmat", "cam_xpos", "cam_xmat", "light_xpos",
                                  "light_xdir", "ten_wrapadr", "ten_wrapnum", "wrap_obj", "wrap_xpos")


class CameraFrame(Mapping[str, np.ndarray]):
    """One observation of a CameraEnv: "proprio" at once, each camera image rendered on first access
    from a copy of the simulation's kinematics taken at that step, so it is the image an eager render
    would have given, bit for bit (tested).  Most frames of a delayed rollout are never looked at: a
    chunk policy reads one frame in eight, a re-planning one about two in three at d_max > 0, and
    rendering is the largest cost of a step on a software rasteriser."""

    def __init__(self, env: "CameraEnv", proprio: np.ndarray, kinematics: tuple[np.ndarray, ...]) -> None:
        self._env = env
        self._kinematics = kinematics
        self._proprio = proprio
        self._images: dict[str, np.ndarray] = {}

    def __getitem__(self, key: str) -> np.ndarray:
        if key == "proprio":
            return self._proprio
        image = self._images.get(key)
        if image is None:
            if key not in OBS_IMAGE_KEYS:
                raise KeyError(key)
            image = self._images[key] = self._env.render(self._kinematics, key)
        return image

    def __iter__(self) -> Iterator[str]:
        yield "proprio"
        yield from OBS_IMAGE_KEYS

    def __len__(self) -> int:
        return 1 + len(OBS_IMAGE_KEYS)

    @property
    def rendered(self) -> tuple[str, ...]:
        """The cameras rendered so far."""
        return tuple(self._images)

    def freeze(self) -> dict[str, np.ndarray]:
        """A plain dict of proprio and the images rendered so far (outlives the env)."""
        return {"proprio": self._proprio, **self._images}


class CameraEnv:
    """A FrankaEnv built without its own renderer, plus one renderer that draws a camera only when
    an observation's image is first read (`CameraFrame`).  reset/step return CameraFrames."""

    def __init__(self, task: str) -> None:
        from sim.env import EnvConfig, FrankaEnv
        from sim.mujoco_gl import load_mujoco
        from sim.scene import AGENTVIEW_CAMERA, WRIST_CAMERA

        mujoco = load_mujoco()
        self.task = task
        self._camera_names = {"agentview": AGENTVIEW_CAMERA, "wrist": WRIST_CAMERA}
        self.env = FrankaEnv(task, EnvConfig(render=False))
        size = self.env.config.image_size_px
        self._renderer = mujoco.Renderer(self.env.model, size, size)
        self._scratch = mujoco.MjData(self.env.model)  # kinematics of the frame being drawn
        self.renders = 0  # camera images drawn (for tests and profiling)
        self.grasp = GraspMonitor(self.env)  # ground-truth first-grasp statistics of the current episode

    @property
    def instruction(self) -> str:
        return self.env.instruction

    @property
    def max_steps(self) -> int:
        return self.env.max_steps

    def _frame(self, obs: dict[str, np.ndarray]) -> CameraFrame:
        data = self.env.data
        return CameraFrame(self, obs["proprio"], tuple(getattr(data, f).copy() for f in RENDER_FIELDS))

    def render(self, kinematics: tuple[np.ndarray, ...], camera: str) -> np.ndarray:
        """One (H, W, 3) uint8 image of `camera` in the state whose `RENDER_FIELDS` are `kinematics`."""
        if self._renderer is None:
            raise EvalConfigError("render: this CameraEnv is closed")
        for name, value in zip(RENDER_FIELDS, kinematics):
            getattr(self._scratch, name)[...] = value
        self._renderer.update_scene(self._scratch, camera=self._camera_names[camera])
        self.renders += 1
        return self._renderer.render()

    def reset(self, seed: int) -> tuple[CameraFrame, dict[str, Any]]:
        obs, info = self.env.reset(seed)
        self.grasp.reset()
        return self._frame(obs), info

    def step(self, action: np.ndarray) -> tuple[CameraFrame, float, bool, bool, dict[str, Any]]:
        obs, r, terminated, truncated, info = self.env.step(action)
        self.grasp.observe(action)
        return self._frame(obs), r, terminated, truncated, info

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.env.close()


class EnvPool:
    """Reusable CameraEnvs per task (building one costs a MuJoCo model and a renderer); at most
    `max_idle` idle envs are kept, the least recently used beyond that are closed."""

    def __init__(self, max_idle: int = 12, env_factory: Callable[[str], CameraEnv] | None = None) -> None:
        self.max_idle = max_idle
        self._factory: Callable[[str], CameraEnv] = env_factory if env_factory is not None else CameraEnv
        self._idle: list[tuple[str, CameraEnv]] = []  # least recently used first
        self._all: list[CameraEnv] = []
        self.created = 0

    @property
    def envs(self) -> tuple[CameraEnv, ...]:
        """Every open env, idle or in use."""
        return tuple(self._all)

    def get(self, task: str) -> CameraEnv:
        for i, (k, env) in enumerate(self._idle):
            if k == task:
                del self._idle[i]
                return env
        env = self._factory(task)
        self._all.append(env)
        self.created += 1
        return env

    def put(self, env: CameraEnv) -> None:
        """Return an env `get` gave out; it is reused for its task."""
        self._idle.append((env.task, env))
        while len(self._idle) > self.max_idle:
            _, old = self._idle.pop(0)
            old.close()
            self._all.remove(old)

    def close(self) -> None:
        for env in self._all:
            env.close()
        self._all.clear()
        self._idle.clear()

    def __enter__(self) -> "EnvPool":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def measures_drift(spec: MethodSpec) -> bool:
    """Whether `run_episodes(drift=True)` measures this method's drift: vision heads whose cloud feature
    depends on its frame alone (the feature a fresher frame would have given is then defined)."""
    return spec.mode == "vision" and spec.backbone_proprio == "frame"


def run_episodes(runner: PolicyRunner, jobs: Iterable[EpisodeJob], pool: EnvPool, n_envs: int = 8,
                 max_steps: int | None = None, trace: bool = False, drift: bool = False) -> Iterator[dict[str, Any]]:
    """Roll out `jobs` with `runner`, n_envs at a time; yields one record per finished episode.
    `max_steps` caps every episode below its task's limit (tests, smoke runs).  With `trace`, each
    record carries per-query steps {t, k, src, h, z, proprio, chunk, action (executed), frame, frame_t}
    for verification.  With `drift`, a vision head's records carry `drift` (DriftStats.summary): one more
    head pass per stale query, and the current frame's h computed when it is not yet memoised (the same
    rows the later lookup reads, so with fixed blocks every episode is the one run without it, bit
    for bit); other methods' records are unchanged."""
    spec = runner.spec
    drift = drift and measures_drift(spec)
    pending = iter(jobs)
    slots: list[_Slot] = []

    def start(job: EpisodeJob) -> _Slot:
        env = pool.get(job.task)
        obs, _ = env.reset(env_seed(job.seed, job.episode))
        slot = _Slot(job, env, DelaySampler(job.d_max, episode_rng(job.seed, job.task, job.d_max, job.episode)),
                     FrameHistory(job.d_max), env.instruction,
                     env.max_steps if max_steps is None else min(env.max_steps, max_steps),
                     trace=[] if trace else None, drift=DriftStats() if drift else None)
        slot.history.push(0, obs)
        return slot

    def refill() -> None:
        while len(slots) < n_envs:
            job = next(pending, None)
            if job is None:
                return
            slots.append(start(job))

    refill()
    while slots:
        # 1. which slots query the policy this step, and from which frame
        queries: list[tuple[_Slot, int, int]] = []
        for s in slots:
            if spec.mode == "vision" or s.chunk is None or s.chunk_pos >= spec.exec_horizon:
                k, src = s.sampler.source_frame(s.t)
                queries.append((s, k, src))
        if queries:
            _answer(runner, queries)
        # 2. step every env with its action
        finished: list[tuple[_Slot, dict[str, Any]]] = []
        for s in slots:
            assert s.chunk is not None
            action = (ensemble_action(s.past, s.t, spec.ensemble_decay) if spec.ensemble_decay > 0
                      else s.chunk[s.chunk_pos])
            if s.trace and s.trace[-1]["t"] == s.t:
                s.trace[-1]["action"] = action  # what was executed at this query's step
            s.chunk_pos += 1
            obs, _, terminated, truncated, info = s.env.step(action)
            s.t += 1
            s.history.push(s.t, obs)
            if terminated or truncated or s.t >= s.max_steps:
                finished.append((s, info))
        for s, info in finished:
            slots.remove(s)
            pool.put(s.env)
            rec = {"method": spec.name, **s.job.to_dict(), "success": bool(info["success"]), "steps": s.t,
                   "max_steps": s.max_steps, "env_seed": env_seed(s.job.seed, s.job.episode),
                   "mean_k": float(np.mean(s.ks)) if s.ks else 0.0, "queries": s.queries,
                   "wall_s": round(time.monotonic() - s.started, 3), "checkpoint": spec.checkpoint,
                   "model_version": runner.version, "weights_sha": runner.weights.tensors,
                   "weights_file_sha": runner.weights.file,  # absent before the 17th session (evaluation.weights_id)
                   "block_rows": runner.block_rows,  # absent in records made before fixed blocks existed
                   "host": this_host(torch.get_num_threads()),  # absent before the 11th session
                   "grasp": s.env.grasp.summary(),  # evaluation.grasp; absent in records made before it
                   "replan": s.replan.summary(),  # absent in records made before the 16th session
                   "ensemble_decay": spec.ensemble_decay,  # ditto (absent = 0, no ensembling)
                   "gripper_output": runner.cfg.gripper_output}  # absent before the 19th session = continuous
            if s.drift is not None:
                rec["drift"] = s.drift.summary()
            if s.trace is not None:  # frames as plain dicts of what was read: a trace outlives the env
                frozen: dict[int, dict[str, np.ndarray]] = {}
                originals = [q[key] for q in s.trace for key in ("frame", "frame_t")]  # ids stay unique
                for q in s.trace:
                    for key in ("frame", "frame_t"):
                        q[key] = frozen.setdefault(id(q[key]), q[key].freeze())
                rec["trace"] = s.trace
                del originals
            yield rec
        refill()


def _answer(runner: PolicyRunner, queries: list[tuple[_Slot, int, int]]) -> None:
    """Fill each querying slot's action chunk from features of its source frame (batched)."""
    spec = runner.spec
    vision = spec.mode == "vision"
    # frozen trunk on every frame that is needed and not yet memoised
    need: list[tuple[_Slot, int]] = []
    for s, _, src in queries:
        for f in ((src, s.t) if vision else (src,)):
            if f not in s.history.feats and (s, f) not in need:
                need.append((s, f))
    if need:
        for (s, f), feat in zip(need, runner.frame_features([s.history.obs[f] for s, f in need])):
            s.history.feats[f] = feat
    # backbone: h_{src} (memoised when it depends on the frame alone)
    current = spec.backbone_proprio == "current"
    todo = [(s, src) for s, _, src in queries if current or src not in s.history.h]
    # drift: the current frame's h too (memoised: frame t is a later query's source, looked up then)
    todo += [(s, s.t) for s, _, src in queries
             if s.drift is not None and src != s.t and s.t not in s.history.h]
    fresh: dict[int, np.ndarray] = {}
    if todo:
        hs = runner.encode([s.history.feats[src][0] for s, src in todo], [runner.lang(s.instruction) for s, _ in todo],
                           [s.history.obs[s.t if current else src]["proprio"] for s, src in todo])
        for (s, src), h in zip(todo, hs):
            if current:
                fresh[id(s)] = h
            else:
                s.history.h[src] = h
    h_batch = np.stack([fresh[id(s)] if current else s.history.h[src] for s, _, src in queries])
    z = [s.history.feats[s.t][1] for s, _, _ in queries] if vision else None
    proprio = [s.history.obs[s.t]["proprio"] for s, _, _ in queries]
    ages = [s.t - src for s, _, src in queries]  # the feature's age (k, less near the episode's start)
    outs = runner.head_outputs(h_batch, z, proprio, ages)
    chunks = runner.executed(outs)
    stale = [i for i, (s, _, src) in enumerate(queries) if s.drift is not None and src != s.t]
    if stale:
        assert z is not None
        outs_now = runner.head_outputs(np.stack([queries[i][0].history.h[queries[i][0].t] for i in stale]),
                                       [z[i] for i in stale], [proprio[i] for i in stale], [0] * len(stale))
        for j, i in enumerate(stale):
            s, k, _ = queries[i]
            assert s.drift is not None
            s.drift.add(k, h_batch[i], s.history.h[s.t], outs[i], outs_now[j])
    for i, (s, k, src) in enumerate(queries):
        if s.chunk is not None and s.chunk_pos < len(s.chunk):
            s.replan.add(s.chunk[s.chunk_pos], chunks[i][0])
        s.chunk, s.chunk_pos = chunks[i], 0
        if spec.ensemble_decay > 0:  # keep the chunks that still cover a later step
            s.past = [(tp, c) for tp, c in s.past if s.t - tp < len(c)] + [(s.t, chunks[i])]
        s.ks.append(k)
        s.queries += 1
        if s.trace is not None:
            s.trace.append({"t": s.t, "k": k, "src": src, "h": h_batch[i].copy(),
                            "z": None if z is None else z[i].copy(), "proprio": proprio[i].copy(),
                            "chunk": chunks[i].copy(), "frame": s.history.obs[src], "frame_t": s.history.obs[s.t]})
