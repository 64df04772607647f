"""bench/expert_close_tolerance.py measures what it says: with no offset the first grasp holds, and
with the hand 6 cm off (beyond the fingers' reach) it does not."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def _bench():
    spec = importlib.util.spec_from_file_location("expert_close_tolerance", ROOT / "bench" / "expert_close_tolerance.py")
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


def test_the_offset_expert_holds_on_target_and_misses_far_off() -> None:
    from sim.env import EnvConfig, FrankaEnv

    bench = _bench()
    with FrankaEnv("goal/put_red_cube_in_bowl", EnvConfig(render=False)) as env:
        assert bench.held_at_first_close(env, 0, np.zeros(2))
        assert not bench.held_at_first_close(env, 0, np.array([0.06, 0.0]))
        assert not hasattr(env.world, "__dict__") or "pos" not in vars(env.world)  # the shift is undone
