"""Rendered reset scenes labelled with where each instruction's object and place site are.

The grounding auxiliary of the policy (docs/training.md, "Grounding scenes") needs many more
layouts than the demos hold: the object suite's four tasks share one layout per seed, so its 160
demos show only 40 scenes, and a readout of the frozen image features trained on 36 of them
finds the named object in 35 % of new scenes (chance 25 %), against 95 % with 1000
(`bench/grounding_probe.py`).  A reset costs one render, no expert, so this module renders
`scenes_per_group` reset layouts of every *scene group* (tasks that share objects and a layout
sampler, hence the same layout for a seed) and labels each with, per task of the group, the
world xy of its first goal's object and of that goal's site (`sim.tasks.goal_site`).  A multi-goal
task (the long suite) is labelled with its first goal too: the scripted expert takes the goals in
order, so every demo starts with that object, and the grasp monitor's `target` is the same one.
Its default suites leave the long suite out (the shipped grounding presets were trained without
it); `--grounding-suites spatial,object,goal,long` adds it.

Seeds start at GROUNDING_SEED_START, disjoint from the demo seeds (0, 1, ...) and the evaluation
seeds (1 000 000 + 10 000 · eval seed + episode, `evaluation.delay.env_seed`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sim.errors import SimError
from sim.scene import FIXTURE_KINDS
from sim.tasks import Task, goal_site, suite_tasks

GROUNDING_SEED_START = 3_000_000  # above every evaluation seed (evaluation.delay.env_seed)
MAX_CANDIDATES = 4  # movable objects per scene kept as candidates (every suite has at most four)
GROUNDING_SUITES = ("spatial", "object", "goal")  # the presets' default; long and pilot may be added


@dataclass(frozen=True)
class GroundingScenes:
    """S rendered reset scenes and M (scene, task) labels over them."""

    images: dict[str, np.ndarray]  # camera → (S, H, W, 3) uint8 RGB at reset
    proprio: np.ndarray  # (S, 8) float32 at reset
    seeds: np.ndarray  # (S,) int64 layout seed of each scene
    candidates_xy_m: np.ndarray  # (S, MAX_CANDIDATES, 2) float32 movable objects' world xy, NaN-padded
    task_ids: list[str]  # (K,) the labelled tasks
    instructions: list[str]  # (K,) their instructions
    pair_scene: np.ndarray  # (M,) int64 index into the scenes
    pair_task: np.ndarray  # (M,) int64 index into task_ids
    pair_object_xy_m: np.ndarray  # (M, 2) float32 world xy of the task's goal object in that scene
    pair_site_xy_m: np.ndarray  # (M, 2) float32 world xy of the goal's site
    pair_candidate: np.ndarray  # (M,) int64 index of the goal object among the scene's candidates

    @property
    def num_scenes(self) -> int:
        return len(self.seeds)


def scene_groups(suites: Sequence[str]) -> list[list[Task]]:
    """The tasks of `suites`, grouped by scene (same objects and layout sampler, in suite order);
    raises UnknownSuiteError for a bad suite name."""
    groups: dict[tuple[int, tuple[str, ...]], list[Task]] = {}
    for suite in suites:
        for task in suite_tasks(suite):
            groups.setdefault((id(task.layout), tuple(o.name for o in task.objects)), []).append(task)
    return list(groups.values())


def render_grounding_scenes(suites: Sequence[str] = GROUNDING_SUITES, scenes_per_group: int = 1000,
                            seed_start: int = GROUNDING_SEED_START, cameras: Sequence[str] = ("agentview",),
                            progress: Callable[[int], None] | None = None) -> GroundingScenes:
    """Render `scenes_per_group` reset layouts (seeds seed_start, seed_start + 1, ...) of every
    scene group of `suites` and label them; `progress(n)` is called after each scene."""
    from sim.env import FrankaEnv

    if scenes_per_group < 1:
        raise SimError(f"scenes_per_group={scenes_per_group} must be >= 1")
    groups = scene_groups(suites)
    if not groups:
        raise SimError(f"suites {list(suites)} hold no task to label")
    images: dict[str, list[np.ndarray]] = {c: [] for c in cameras}
    proprio, seeds, cands = [], [], []
    task_ids: list[str] = []
    instructions: list[str] = []
    p_scene, p_task, p_obj, p_site, p_cand = [], [], [], [], []
    for tasks in groups:
        first = len(task_ids)
        task_ids += [t.task_id for t in tasks]
        instructions += [t.instruction for t in tasks]
        names = [o.name for o in tasks[0].objects if o.kind not in FIXTURE_KINDS][:MAX_CANDIDATES]
        with FrankaEnv(tasks[0]) as env:
            for i in range(scenes_per_group):
                seed = seed_start + i
                obs, _ = env.reset(seed)
                s = len(seeds)
                for c in cameras:
                    images[c].append(obs[c] if c in obs else env.render(c))
                proprio.append(obs["proprio"])
                seeds.append(seed)
                xy = np.full((MAX_CANDIDATES, 2), np.nan, np.float32)
                xy[:len(names)] = [env.world.pos(n)[:2] for n in names]
                cands.append(xy)
                for k, task in enumerate(tasks):
                    goal = task.goals[0]  # the first the expert (and every demo) takes
                    p_scene.append(s)
                    p_task.append(first + k)
                    p_obj.append(env.world.pos(goal.obj)[:2])
                    p_site.append(env.world.pos(goal_site(goal))[:2])
                    p_cand.append(names.index(goal.obj))
                if progress is not None:
                    progress(1)
    return GroundingScenes(
        images={c: np.stack(v) for c, v in images.items()},
        proprio=np.asarray(proprio, np.float32), seeds=np.asarray(seeds, np.int64),
        candidates_xy_m=np.stack(cands), task_ids=task_ids, instructions=instructions,
        pair_scene=np.asarray(p_scene, np.int64), pair_task=np.asarray(p_task, np.int64),
        pair_object_xy_m=np.asarray(p_obj, np.float32), pair_site_xy_m=np.asarray(p_site, np.float32),
        pair_candidate=np.asarray(p_cand, np.int64))
