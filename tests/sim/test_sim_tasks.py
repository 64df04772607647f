"""Every task: predicate false at reset, true at the end of an expert episode; suite shape."""

from __future__ import annotations

import numpy as np
import pytest

from sim.env import EnvConfig, FrankaEnv
from sim.expert import ScriptedExpert
from sim.predicates import task_success
from sim.tasks import SUITES, TASKS, suite_tasks


@pytest.mark.parametrize("task_id", sorted(TASKS))
def test_expert_episode_succeeds_and_predicate_false_at_reset(task_id: str) -> None:
    with FrankaEnv(task_id, EnvConfig(render=False)) as env:
        env.reset(1000)
        assert not task_success(env.world, env.task.goals)
        expert = ScriptedExpert(env)
        info = {}
        for _ in range(env.max_steps):
            _, reward, terminated, truncated, info = env.step(expert.act())
            if terminated or truncated:
                break
        assert info["success"] and terminated and reward == 1.0
        assert task_success(env.world, env.task.goals)


def test_suites_have_four_tasks_and_shared_scenes() -> None:
    for suite in SUITES[:4]:
        tasks = suite_tasks(suite)
        assert len(tasks) >= 4
        assert len({t.instruction for t in tasks}) == len(tasks)
    for suite in ("object", "goal", "long"):  # one scene admits several tasks: language decides
        tasks = suite_tasks(suite)
        assert len({t.objects for t in tasks}) == 1 and len({t.layout for t in tasks}) == 1
        assert len({t.goals for t in tasks}) == len(tasks)
    assert [t.task_id for t in suite_tasks("pilot")] == ["pilot/bear_in_box_static", "pilot/bear_in_box_dynamic"]


def test_dynamic_pilot_moves_the_box_during_reaching() -> None:
    with FrankaEnv("pilot/bear_in_box_dynamic", EnvConfig(render=False)) as env:
        moved = []
        for seed in range(5):
            env.reset(seed)
            start = env.world.pos("box")[:2]
            perturbed_at = None
            for step in range(40):
                _, _, _, _, info = env.step(np.zeros(7))
                if info["perturbed"] and perturbed_at is None:
                    perturbed_at = step
            assert perturbed_at is not None and perturbed_at <= 20
            moved.append(float(np.linalg.norm(env.world.pos("box")[:2] - start)))
    assert all(0.045 <= m <= 0.1001 for m in moved), moved
    with FrankaEnv("pilot/bear_in_box_static", EnvConfig(render=False)) as env:
        env.reset(0)
        start = env.world.pos("box")[:2]
        for _ in range(40):
            env.step(np.zeros(7))
        assert np.allclose(env.world.pos("box")[:2], start)


def test_layouts_vary_with_seed() -> None:
    task = TASKS["object/pick_red_cube_into_basket"]
    a = task.layout(np.random.default_rng(0))
    b = task.layout(np.random.default_rng(1))
    assert a["red_cube"] != b["red_cube"]


def test_every_goal_names_a_site_among_its_task_objects() -> None:
    from sim.tasks import PlaceIn, PushTo, goal_site

    for task in TASKS.values():
        names = {o.name for o in task.objects}
        for goal in task.goals:
            assert goal_site(goal) in names and goal_site(goal) != goal.obj, (task.task_id, goal)
    assert goal_site(PlaceIn("cube_a", "bowl")) == "bowl" and goal_site(PushTo("red_cube", "green_zone")) == "green_zone"
    with pytest.raises(TypeError, match="not a goal"):
        goal_site("bowl")  # type: ignore[arg-type]
