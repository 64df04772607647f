"""Grounding scenes: grouped by shared layout, labelled with the simulator's own positions."""

from __future__ import annotations

import numpy as np
import pytest

from sim.env import FrankaEnv
from sim.errors import SimError, UnknownSuiteError
from sim.expert import ScriptedExpert
from sim.grounding_scenes import GROUNDING_SEED_START, render_grounding_scenes, scene_groups
from sim.tasks import goal_site


def test_groups_hold_the_tasks_that_share_a_layout() -> None:
    groups = scene_groups(("spatial", "object", "goal", "long"))
    ids = [[t.task_id for t in g] for g in groups]
    assert [len(g) for g in ids] == [2, 2, 4, 4, 4]  # spatial left/right, front/behind; object; goal; long
    assert all(t.startswith("long/") for t in ids[4])
    assert ids[2][0] == "object/pick_red_cube_into_basket"
    with pytest.raises(UnknownSuiteError):
        scene_groups(("nonsense",))
    with pytest.raises(SimError, match="no task"):
        render_grounding_scenes((), 1)


def test_labels_are_each_tasks_goal_object_and_site_where_its_own_reset_puts_them() -> None:
    scenes = render_grounding_scenes(("object",), scenes_per_group=2)
    assert scenes.images["agentview"].shape == (2, 128, 128, 3) and scenes.num_scenes == 2
    assert list(scenes.seeds) == [GROUNDING_SEED_START, GROUNDING_SEED_START + 1]
    assert len(scenes.pair_scene) == 8 and sorted(set(scenes.pair_task)) == [0, 1, 2, 3]
    # every task of the group, reset with the scene's seed, has the same image and puts its goal's
    # object and site where the label says: the instruction is the only difference
    for m in range(len(scenes.pair_scene)):
        s, k = scenes.pair_scene[m], scenes.pair_task[m]
        with FrankaEnv(scenes.task_ids[k]) as env:
            obs, _ = env.reset(int(scenes.seeds[s]))
            goal = env.task.goals[0]
            np.testing.assert_array_equal(obs["agentview"], scenes.images["agentview"][s])
            np.testing.assert_allclose(scenes.pair_object_xy_m[m], env.world.pos(goal.obj)[:2], atol=1e-6)
            np.testing.assert_allclose(scenes.pair_site_xy_m[m], env.world.pos(goal_site(goal))[:2], atol=1e-6)
            np.testing.assert_allclose(scenes.candidates_xy_m[s, scenes.pair_candidate[m]],
                                       env.world.pos(goal.obj)[:2], atol=1e-6)
    # four movable objects in the object suite, so no padding there
    assert not np.isnan(scenes.candidates_xy_m).any()


def test_a_multi_goal_task_is_labelled_with_the_object_its_expert_takes_first() -> None:
    scenes = render_grounding_scenes(("long",), scenes_per_group=1)
    assert len(scenes.pair_scene) == 4 and len(set(scenes.task_ids)) == 4
    for m in range(4):
        with FrankaEnv(scenes.task_ids[scenes.pair_task[m]]) as env:
            env.reset(int(scenes.seeds[0]))
            expert, first = ScriptedExpert(env), env.task.goals[0]
            cubes = [o.name for o in env.task.objects if o.kind == "cube"]
            at_reset = {c: env.world.pos(c).copy() for c in cubes}
            z0 = {c: float(at_reset[c][2]) for c in cubes}
            held = None
            for _ in range(env.task.max_steps):  # until the expert lifts a cube 5 cm
                env.step(expert.act())
                lifted = [c for c in cubes if env.world.pos(c)[2] > z0[c] + 0.05]
                if lifted:
                    held = lifted[0]
                    break
            assert held == first.obj, (scenes.task_ids[scenes.pair_task[m]], held)
            # the label is where the cube the expert lifts first stood at reset
            np.testing.assert_allclose(scenes.pair_object_xy_m[m], at_reset[held][:2], atol=1e-6)
            np.testing.assert_allclose(scenes.candidates_xy_m[0, scenes.pair_candidate[m]],
                                       scenes.pair_object_xy_m[m], atol=1e-6)


def test_grounding_seeds_are_disjoint_from_demo_and_evaluation_seeds() -> None:
    from evaluation.delay import env_seed

    # the sweeps use evaluation seeds 0-2 and at most a few hundred episodes per cell
    assert GROUNDING_SEED_START > env_seed(199, 9_999)
