"""Grounding scenes: grouped by shared layout, labelled with the simulator's own positions."""

from __future__ import annotations

import numpy as np
import pytest

from sim.env import FrankaEnv
from sim.errors import SimError, UnknownSuiteError
from sim.grounding_scenes import GROUNDING_SEED_START, render_grounding_scenes, scene_groups
from sim.tasks import goal_site


def test_groups_hold_single_goal_tasks_that_share_a_layout() -> None:
    groups = scene_groups(("spatial", "object", "goal", "long"))
    ids = [[t.task_id for t in g] for g in groups]
    assert [len(g) for g in ids] == [2, 2, 4, 4]  # spatial left/right, front/behind; object; goal
    assert not any(t.startswith("long/") for g in ids for t in g)  # multi-goal tasks are not labelled
    assert ids[2][0] == "object/pick_red_cube_into_basket"
    with pytest.raises(UnknownSuiteError):
        scene_groups(("nonsense",))
    with pytest.raises(SimError, match="no single-goal task"):
        render_grounding_scenes(("long",), 1)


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


def test_grounding_seeds_are_disjoint_from_demo_and_evaluation_seeds() -> None:
    from evaluation.delay import env_seed

    # the sweeps use evaluation seeds 0-2 and at most a few hundred episodes per cell
    assert GROUNDING_SEED_START > env_seed(199, 9_999)
