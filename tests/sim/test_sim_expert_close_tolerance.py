"""bench/expert_close_tolerance.py measures what it says: with no offset the first grasp holds, and
with the hand 6 cm off (beyond the fingers' reach) it does not."""

from __future__ import annotations

import numpy as np

from bench_support import load_bench


def _bench():
    return load_bench("expert_close_tolerance")


def test_the_offset_expert_holds_on_target_and_misses_far_off() -> None:
    from sim.env import EnvConfig, FrankaEnv

    bench = _bench()
    with FrankaEnv("goal/put_red_cube_in_bowl", EnvConfig(render=False)) as env:
        assert bench.held_at_first_close(env, 0, np.zeros(2))
        assert not bench.held_at_first_close(env, 0, np.array([0.06, 0.0]))
        assert not hasattr(env.world, "__dict__") or "pos" not in vars(env.world)  # the shift is undone


def test_close_xy_tol_closes_low_beside_the_object_within_the_xy_distance_only() -> None:
    """At the expert's own closing height with the cube moved 1 cm aside, the default expert keeps
    descending (3-D rule: 5 mm); close_xy_tol_m=0.015 closes there and 0.005 does not; 2 cm above
    the grasp height it does not close.
    Bad values name the field."""
    import mujoco
    import pytest

    from sim.env import EnvConfig, FrankaEnv
    from sim.expert import ExpertConfig, ScriptedExpert

    with FrankaEnv("goal/put_red_cube_in_bowl", EnvConfig(render=False)) as env:
        env.reset(4)
        expert = ScriptedExpert(env)
        while expert.phase != "close":
            env.step(np.clip(expert.act(), -1.0, 1.0))
        cube = env.world.pos("red_cube")
        env.world.place("red_cube", float(cube[0]) + 0.01, float(cube[1]), env.world.yaw("red_cube"), float(cube[2]))
        mujoco.mj_forward(env.model, env.data)
        descending = (0, "descend", 0, expert.snapshot()[3], 0)
        for tol_m, phase in ((0.0, "descend"), (0.005, "descend"), (0.015, "close")):
            probe = ScriptedExpert(env, ExpertConfig(close_xy_tol_m=tol_m))
            probe.restore(descending)
            probe.act()
            assert probe.phase == phase, tol_m
        ee = probe._ee()
        env.world.place("red_cube", float(ee[0]) + 0.01, float(ee[1]), env.world.yaw("red_cube"), float(ee[2]) - 0.02)
        mujoco.mj_forward(env.model, env.data)
        probe = ScriptedExpert(env, ExpertConfig(close_xy_tol_m=0.015))
        probe.restore(descending)
        probe.act()
        assert probe.phase == "descend"
    with pytest.raises(ValueError, match="close_xy_tol_m"):
        ExpertConfig(close_xy_tol_m=0.05)
