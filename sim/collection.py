"""Run scripted-expert episodes in worker processes: demo collection and expert success checks."""

from __future__ import annotations

import itertools
import json
import logging
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from common.jpeg import DEFAULT_JPEG_QUALITY, encode_jpeg
from sim.demos import EpisodeRecord, demo_files, episode_path, write_episode
from sim.env import EnvConfig, FrankaEnv
from sim.expert import EXPERT_PHASES, ExpertConfig, ScriptedExpert, expert_chunk, run_expert_episode

logger = logging.getLogger(__name__)


class PerturbationProcess(Protocol):
    """One episode's perturbation: turns each expert action into the executed one."""

    @property
    def perturbed_steps(self) -> int:
        """Steps so far whose executed action the perturbation changed."""
        ...

    def apply(self, action: np.ndarray, phase: str = "",
              obs: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
        """The executed action for the expert's `action`, computed in expert phase `phase` from
        observation `obs` (the env's: camera images and proprio)."""
        ...


class Perturbation(Protocol):
    """A perturbation of the executed expert actions (the recorded labels stay the expert's):
    `ActionNoise`, `DriftBursts`, or one defined above the sim package (evaluation.dagger's
    policy bursts).  Must be picklable: worker processes receive it with every job."""

    @property
    def active(self) -> bool: ...

    def describe(self) -> dict[str, Any]: ...

    def process(self, seed: int, instruction: str = "") -> PerturbationProcess: ...


@dataclass(frozen=True)
class ActionNoise:
    """DART-style perturbation of the executed expert action (Laskey et al. 2017): AR(1)
    Gaussian noise on the translation dims, so the arm drifts off the expert's path and the
    recorded clean labels show the correction.  Rotation and gripper are left alone."""

    sigma: float = 0.0  # stationary std of the noise, in normalised action units (|a| = 1: 15 mm/step)
    rho: float = 0.5  # AR(1) correlation between consecutive steps (0: white)
    dims: tuple[int, ...] = (0, 1, 2)  # action dims perturbed (dx, dy, dz)

    def __post_init__(self) -> None:
        if not 0.0 <= self.sigma <= 1.0:
            raise ValueError(f"action noise sigma={self.sigma} must lie in [0, 1]")
        if not 0.0 <= self.rho < 1.0:
            raise ValueError(f"action noise rho={self.rho} must lie in [0, 1)")

    @property
    def active(self) -> bool:
        return self.sigma > 0

    def describe(self) -> dict[str, Any]:
        return {"kind": "ar1", "sigma": self.sigma, "rho": self.rho, "dims": list(self.dims)}

    def process(self, seed: int, instruction: str = "") -> "_NoiseProcess":
        return _NoiseProcess(self, np.random.default_rng([seed, 0xDA27]))


class _NoiseProcess:
    def __init__(self, cfg: ActionNoise, rng: np.random.Generator) -> None:
        self._cfg, self._rng = cfg, rng
        self._state = np.zeros(len(cfg.dims))
        self.perturbed_steps = 0

    def sample(self) -> np.ndarray:
        c = self._cfg
        eps = self._rng.standard_normal(len(c.dims)) * c.sigma
        self._state = c.rho * self._state + np.sqrt(1.0 - c.rho ** 2) * eps
        out = np.zeros(7)
        out[list(c.dims)] = self._state
        return out

    def apply(self, action: np.ndarray, phase: str = "",
              obs: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
        self.perturbed_steps += 1
        return np.clip(action + self.sample(), -1.0, 1.0)


def check_burst_settings(kind: str, rate: float, steps_min: int, steps_max: int, phases: tuple[str, ...]) -> None:
    """ValueError naming the field when a burst setting (see BurstSchedule) is out of range."""
    if not 0.0 <= rate <= 1.0:
        raise ValueError(f"{kind} rate={rate} must lie in [0, 1]")
    if not 1 <= steps_min <= steps_max:
        raise ValueError(f"{kind} steps {steps_min}..{steps_max}: need 1 <= min <= max")
    unknown = sorted(set(phases) - set(EXPERT_PHASES))
    if unknown:
        raise ValueError(f"{kind} phases {unknown} unknown; valid: {', '.join(EXPERT_PHASES)}")


@dataclass(frozen=True)
class DriftBursts:
    """Off-path excursions of a few centimetres: at each step with probability `rate` (while
    none is running) a burst of `steps_min..steps_max` steps starts, during which the executed
    dx, dy are a constant random direction at `speed` (normalised; 1 = 15 mm/step) in place of
    the expert's; dz, rotation and gripper stay the expert's.  A burst of 6 steps at 0.4 moves
    the EE 3.6 cm sideways, the size of the closed-loop grasp misses (docs/training.md), which
    additive per-step noise does not reach because the expert corrects it every step.
    `phases`: the expert phases (sim.expert.ScriptedExpert.phase) in which bursts run, e.g.
    ("approach", "descend") for the way to a grasp; empty: all.  A burst ends early when the
    expert leaves those phases."""

    rate: float = 0.0  # per-step probability of starting a burst
    steps_min: int = 3
    steps_max: int = 8
    speed: float = 0.4
    phases: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        check_burst_settings("drift bursts", self.rate, self.steps_min, self.steps_max, self.phases)
        if not 0.0 < self.speed <= 1.0:
            raise ValueError(f"drift bursts speed={self.speed} must lie in (0, 1]")

    @property
    def active(self) -> bool:
        return self.rate > 0

    def describe(self) -> dict[str, Any]:
        return {"kind": "bursts", "rate": self.rate, "steps": [self.steps_min, self.steps_max], "speed": self.speed,
                "phases": list(self.phases)}

    def process(self, seed: int, instruction: str = "") -> "_BurstProcess":
        return _BurstProcess(self, np.random.default_rng([seed, 0xB0257]))


class BurstSchedule:
    """When bursts run, for one episode: at each step in one of `phases` (empty: any) with
    probability `rate`, while none is running, a burst of steps_min..steps_max steps starts; a
    running burst ends early when the phase leaves `phases`.  Shared by DriftBursts and the
    policy bursts above this package (evaluation.dagger)."""

    def __init__(self, rng: np.random.Generator, rate: float, steps_min: int, steps_max: int,
                 phases: tuple[str, ...]) -> None:
        self._rng, self._rate, self._steps, self._phases = rng, rate, (steps_min, steps_max), phases
        self._left = 0
        self.started = False  # whether the last step() started a burst
        self.bursts = 0  # bursts started so far
        self.perturbed_steps = 0  # steps inside a burst so far

    @property
    def in_burst(self) -> bool:
        return self._left > 0

    def step(self, phase: str) -> bool:
        """Advance one control step in expert phase `phase`; True when it lies inside a burst."""
        self.started = False
        if self._phases and phase not in self._phases:
            self._left = 0
            return False
        if self._left == 0 and self._rng.random() < self._rate:
            self._left = int(self._rng.integers(self._steps[0], self._steps[1] + 1))
            self.started = True
            self.bursts += 1
        if self._left == 0:
            return False
        self._left -= 1
        self.perturbed_steps += 1
        return True


class ScheduledBurstProcess:
    """Base of a perturbation process whose bursts a BurstSchedule times (`schedule`)."""

    def __init__(self, schedule: BurstSchedule) -> None:
        self.schedule = schedule

    @property
    def in_burst(self) -> bool:
        return self.schedule.in_burst

    @property
    def bursts(self) -> int:
        return self.schedule.bursts

    @property
    def perturbed_steps(self) -> int:
        return self.schedule.perturbed_steps


class _BurstProcess(ScheduledBurstProcess):
    def __init__(self, cfg: DriftBursts, rng: np.random.Generator) -> None:
        super().__init__(BurstSchedule(rng, cfg.rate, cfg.steps_min, cfg.steps_max, cfg.phases))
        self._rng = rng
        self._speed = cfg.speed
        self._velocity = np.zeros(2)

    def apply(self, action: np.ndarray, phase: str = "",
              obs: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
        """The executed action for the expert's `action`, computed in expert phase `phase`."""
        if not self.schedule.step(phase):
            return action
        if self.schedule.started:
            angle = self._rng.uniform(-np.pi, np.pi)
            self._velocity = self._speed * np.array([np.cos(angle), np.sin(angle)])
        out = np.array(action, dtype=np.float64)
        out[:2] = self._velocity
        return out


class EpisodeRunner:
    """One environment per task, built on first use (lives in one worker process)."""

    def __init__(self, render: bool) -> None:
        self.render = render
        self._envs: dict[str, FrankaEnv] = {}

    def env(self, task_id: str) -> FrankaEnv:
        if task_id not in self._envs:
            self._envs[task_id] = FrankaEnv(task_id, EnvConfig(render=self.render))
        return self._envs[task_id]

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()

    def record_episode(self, task_id: str, seed: int, jpeg_quality: int,
                       noise: Perturbation | None = None, chunk_horizon: int = 0,
                       expert_config: ExpertConfig | None = None) -> EpisodeRecord:
        """Run the expert with rendering, keeping JPEG frames, proprio and actions per step.
        With `noise`, the executed action is the expert's perturbed (DART) while the recorded
        label stays the expert's clean action, so the demos show how to recover from errors.
        `chunk_horizon` H > 0 also records, per step, the (H, 7) actions the clean expert would
        take from that state on (`expert_chunk`): a chunk label consistent with the state, where
        the recorded continuation of a perturbed episode holds the expert's reactions to noise
        that has not happened yet.  `expert_config` tunes the expert (and its look-ahead)."""
        if chunk_horizon < 0:
            raise ValueError(f"chunk_horizon must be >= 0, got {chunk_horizon}")
        env = self.env(task_id)
        obs, info = env.reset(seed)
        expert = ScriptedExpert(env, expert_config)
        perturb = noise.process(seed, env.instruction) if noise is not None and noise.active else None
        agentview, wrist, proprio, actions, chunks = [], [], [], [], []
        while True:
            if chunk_horizon:
                chunks.append(expert_chunk(env, expert, chunk_horizon))
            phase = expert.phase  # the phase act() computes this action in
            action = np.clip(expert.act(), -1.0, 1.0)
            agentview.append(encode_jpeg(obs["agentview"], jpeg_quality))
            wrist.append(encode_jpeg(obs["wrist"], jpeg_quality))
            proprio.append(obs["proprio"])
            actions.append(action.astype(np.float32))
            executed = action if perturb is None else perturb.apply(action, phase, obs)
            obs, _, terminated, truncated, info = env.step(executed)
            if terminated or truncated:
                break
        return EpisodeRecord(
            task_id=task_id, instruction=env.instruction, seed=seed, control_hz=env.config.control_hz,
            agentview_jpeg=agentview, wrist_jpeg=wrist, proprio=np.stack(proprio).astype(np.float32),
            actions=np.stack(actions), success=bool(info["success"]), jpeg_quality=jpeg_quality,
            image_size_px=env.config.image_size_px, action_noise=_noise_std(noise),
            perturbation="" if noise is None or not noise.active else json.dumps(noise.describe(), sort_keys=True),
            action_chunks=np.stack(chunks) if chunk_horizon else None,
            perturbed_steps=0 if perturb is None else perturb.perturbed_steps,
            expert_config=_non_defaults(expert.config),
        )


def _changed_fields(config: ExpertConfig) -> dict[str, Any]:
    """The fields of `config` that differ from ExpertConfig()."""
    default = ExpertConfig()
    return {f.name: getattr(config, f.name) for f in fields(config)
            if getattr(config, f.name) != getattr(default, f.name)}


def _non_defaults(config: ExpertConfig) -> str:
    """JSON of the fields of `config` that differ from ExpertConfig(), "" when none do."""
    changed = _changed_fields(config)
    return json.dumps(changed, sort_keys=True) if changed else ""


def _noise_std(noise: Perturbation | None) -> float:
    return noise.sigma if isinstance(noise, ActionNoise) else 0.0


_runner: EpisodeRunner | None = None  # the worker process's runner (set by _init_worker)


def _init_worker(render: bool, log_level: int) -> None:
    global _runner
    logging.basicConfig(level=log_level)
    logging.getLogger("OpenGL").setLevel(logging.WARNING)
    _runner = EpisodeRunner(render)


def _demo_job(job: tuple[str, int, str, int, Perturbation | None, int, ExpertConfig | None]) -> dict[str, Any]:
    task_id, seed, out_dir, jpeg_quality, noise, chunk_horizon, expert_config = job
    assert _runner is not None
    start = time.monotonic()
    record = _runner.record_episode(task_id, seed, jpeg_quality, noise, chunk_horizon, expert_config)
    path = ""
    if record.success:
        path = str(write_episode(episode_path(out_dir, task_id, seed), record))
    return {"task_id": task_id, "seed": seed, "success": record.success, "steps": len(record.actions),
            "perturbed_steps": record.perturbed_steps, "path": path, "wall_s": time.monotonic() - start}


def _expert_job(job: tuple[str, int, ExpertConfig | None]) -> dict[str, Any]:
    task_id, seed, expert_config = job
    assert _runner is not None
    start = time.monotonic()
    result = run_expert_episode(_runner.env(task_id), seed, expert_config)
    result["wall_s"] = time.monotonic() - start
    return result


def _run_jobs(fn: Callable[[Any], dict[str, Any]], jobs: Sequence[Any], workers: int,
              render: bool) -> Iterator[dict[str, Any]]:
    """Yield job results (unordered); `workers` processes, or inline when workers == 1."""
    global _runner
    if workers <= 1:
        previous = _runner
        _runner = EpisodeRunner(render)
        try:
            for job in jobs:
                yield fn(job)
        finally:
            _runner.close()
            _runner = previous
        return
    # spawn: no GL or MuJoCo state is inherited from the parent.
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker, initargs=(render, logging.getLogger().level)) as pool:
        yield from pool.imap_unordered(fn, jobs, chunksize=1)


def _progress(total: int, desc: str, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="ep", disable=not enabled, dynamic_ncols=True)


@dataclass
class TaskDemoSummary:
    """Per task: how many episodes are on disk and what this run did."""

    task_id: str
    kept: int = 0  # successful episodes on disk after the run
    already_present: int = 0  # of which existed before the run
    attempted: int = 0  # episodes run now
    failed_seeds: list[int] = field(default_factory=list)  # expert failures (not written)
    steps: int = 0  # steps written by this run
    perturbed_steps: int = 0  # of which the perturbation changed the executed action


FAILED_SEEDS_FILE = ".failed_seeds.jsonl"  # in a demo dir: one JSON line per expert failure


def _recipe(noise: Perturbation | None, chunk_horizon: int, expert_config: ExpertConfig | None) -> str:
    """What decides whether a seed's episode succeeds: the perturbation, the look-ahead and the expert."""
    return json.dumps({"perturbation": noise.describe() if noise is not None and noise.active else None,
                       "chunk_horizon": chunk_horizon,
                       "expert": _non_defaults(expert_config or ExpertConfig())}, sort_keys=True)


def failed_seeds_on_record(out_dir: str | os.PathLike[str], recipe: str) -> dict[str, set[int]]:
    """Per task, the seeds whose episode failed in an earlier run into `out_dir` with the same
    recipe (a resumed run skips them: the expert is deterministic, so they would fail again).
    A line that does not parse (a run killed mid-write) is skipped with a warning."""
    path = Path(out_dir) / FAILED_SEEDS_FILE
    out: dict[str, set[int]] = {}
    if not path.is_file():
        return out
    for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        try:
            row = json.loads(line)
            task_id, seed, row_recipe = str(row["task_id"]), int(row["seed"]), str(row["recipe"])
        except (ValueError, KeyError, TypeError):
            logger.warning("%s line %d is not a failed-seed record; ignored", path, n)
            continue
        if row_recipe == recipe:
            out.setdefault(task_id, set()).add(seed)
    return out


def _record_failed_seed(out_dir: str | os.PathLike[str], task_id: str, seed: int, recipe: str) -> None:
    path = Path(out_dir) / FAILED_SEEDS_FILE
    torn = False  # a line a killed run left unfinished: start on a fresh line
    if path.is_file() and path.stat().st_size:
        with open(path, "rb") as fh:
            fh.seek(-1, os.SEEK_END)
            torn = fh.read(1) != b"\n"
    with open(path, "a") as fh:
        fh.write(("\n" if torn else "") + json.dumps({"task_id": task_id, "seed": seed, "recipe": recipe},
                                                      sort_keys=True) + "\n")


def existing_seeds(out_dir: str | os.PathLike[str], task_id: str) -> set[int]:
    folder = episode_path(out_dir, task_id, 0).parent
    if not folder.is_dir():
        return set()
    return {int(p.stem.split("_")[1]) for p in demo_files(folder)}


def collect_demos(task_ids: Sequence[str], episodes_per_task: int, out_dir: str | os.PathLike[str], *,
                  workers: int = 2, seed_start: int = 0, jpeg_quality: int = DEFAULT_JPEG_QUALITY,
                  max_attempts_per_task: int | None = None, progress: bool = True,
                  noise: Perturbation | None = None, chunk_horizon: int = 0,
                  expert_config: ExpertConfig | None = None) -> dict[str, Any]:
    """Write `episodes_per_task` successful expert episodes per task under out_dir.
    `noise`: perturb the executed actions (DART); the recorded actions stay the expert's.
    `chunk_horizon` H > 0: also record each step's clean-expert chunk (EpisodeRunner.record_episode).
    `expert_config`: the expert's tuning (default ExpertConfig()).

    Episodes already on disk count (so a larger run extends a smaller one).  Seeds run from
    `seed_start` upward, skipping seeds on disk; a failed expert episode is not written and
    the next unused seed replaces it, up to `max_attempts_per_task` runs (default 2N + 5).
    Failed seeds are noted in OUT/.failed_seeds.jsonl, and a later run with the same
    perturbation, look-ahead and expert skips them too.
    """
    if episodes_per_task < 1:
        raise ValueError(f"episodes_per_task must be >= 1, got {episodes_per_task}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if chunk_horizon < 0:
        raise ValueError(f"chunk_horizon must be >= 0, got {chunk_horizon}")
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    limit = max_attempts_per_task if max_attempts_per_task is not None else 2 * episodes_per_task + 5
    summaries = {t: TaskDemoSummary(t) for t in task_ids}
    recipe = _recipe(noise, chunk_horizon, expert_config)
    failed_before = failed_seeds_on_record(out_dir, recipe)
    used: dict[str, set[int]] = {}
    next_seed: dict[str, int] = {}
    for task_id in task_ids:
        present = existing_seeds(out_dir, task_id)
        summaries[task_id].already_present = summaries[task_id].kept = len(present)
        used[task_id] = set(present) | failed_before.get(task_id, set())
        next_seed[task_id] = seed_start

    def draw(task_id: str) -> int:
        seed = next_seed[task_id]
        while seed in used[task_id]:
            seed += 1
        used[task_id].add(seed)
        next_seed[task_id] = seed + 1
        return seed

    total = sum(max(0, episodes_per_task - s.kept) for s in summaries.values())
    start = time.monotonic()
    with _progress(total, "demos", progress) as bar:
        while True:
            per_task_jobs = []
            for task_id, s in summaries.items():
                count = min(episodes_per_task - s.kept, limit - s.attempted)
                per_task_jobs.append([(task_id, draw(task_id), str(out_dir), jpeg_quality, noise, chunk_horizon,
                                       expert_config) for _ in range(max(0, count))])
            # Interleave tasks round-robin so both workers share every task's load.
            jobs = [j for group in itertools.zip_longest(*per_task_jobs) for j in group if j is not None]
            if not jobs:
                break
            for result in _run_jobs(_demo_job, jobs, workers, render=True):
                s = summaries[result["task_id"]]
                s.attempted += 1
                if result["success"]:
                    s.kept += 1
                    s.steps += result["steps"]
                    s.perturbed_steps += result["perturbed_steps"]
                    bar.update(1)
                else:
                    s.failed_seeds.append(result["seed"])
                    _record_failed_seed(out_dir, result["task_id"], result["seed"], recipe)
                    logger.info("expert failed %s seed %d; not kept", result["task_id"], result["seed"])
    wall_s = time.monotonic() - start
    attempted = sum(s.attempted for s in summaries.values())
    return {
        "out_dir": str(out_dir),
        "episodes_per_task": episodes_per_task,
        "action_noise": None if noise is None else noise.describe(),
        "chunk_horizon": chunk_horizon,
        "workers": workers,
        "wall_s": wall_s,
        "episodes_run": attempted,
        "episodes_written": sum(s.kept - s.already_present for s in summaries.values()),
        "episodes_per_min": (attempted / wall_s * 60.0) if wall_s > 0 and attempted else 0.0,
        "steps_written": sum(s.steps for s in summaries.values()),
        "perturbed_steps_written": sum(s.perturbed_steps for s in summaries.values()),
        "tasks": [vars(s) for s in summaries.values()],
    }


def evaluate_expert(task_ids: Sequence[str], episodes_per_task: int, *, seed_start: int = 0,
                    workers: int = 2, progress: bool = True,
                    expert_config: ExpertConfig | None = None) -> dict[str, Any]:
    """Success rate of the scripted expert over seeds seed_start.. per task (no rendering);
    `expert_config` tunes the expert (default ExpertConfig())."""
    if episodes_per_task < 1:
        raise ValueError(f"episodes_per_task must be >= 1, got {episodes_per_task}")
    jobs = [(t, seed_start + i, expert_config) for i in range(episodes_per_task) for t in task_ids]
    per_task: dict[str, list[dict[str, Any]]] = {t: [] for t in task_ids}
    start = time.monotonic()
    with _progress(len(jobs), "expert", progress) as bar:
        for result in _run_jobs(_expert_job, jobs, workers, render=False):
            per_task[result["task_id"]].append(result)
            bar.update(1)
    wall_s = time.monotonic() - start
    rows = []
    for task_id, results in per_task.items():
        ok = [r for r in results if r["success"]]
        rows.append({
            "task_id": task_id,
            "episodes": len(results),
            "successes": len(ok),
            "success_rate": len(ok) / len(results),
            "mean_steps_success": float(np.mean([r["steps"] for r in ok])) if ok else None,
            "failed_seeds": sorted(r["seed"] for r in results if not r["success"]),
        })
    return {"episodes_per_task": episodes_per_task, "seed_start": seed_start, "workers": workers,
            "expert_config": _changed_fields(expert_config or ExpertConfig()), "wall_s": wall_s, "tasks": rows}
