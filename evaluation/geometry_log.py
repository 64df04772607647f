"""A diagnostic env that logs the simulator's ground-truth geometry after every step: the end
effector, the first goal's object and place site, the executed gripper command and the finger
opening.  For the bench/ diagnostics that re-run episodes on the evaluator (bench/trace_episode.py,
bench/hover_counterfactual.py); the policy never sees any of it."""

from __future__ import annotations

from typing import Any

import numpy as np

from evaluation.rollout import CameraEnv

GRIPPER = 6  # action channel: < 0 open, >= 0 close


def geometry_env(log: list[dict[str, Any]]) -> type[CameraEnv]:
    """A CameraEnv class (an `EnvPool` env_factory) appending one entry per step to `log`: `t` (the
    step count after the step, so the state a query at t sees), `ee_m`, `target_m`, `site_m`,
    `grip` (the command just executed) and `fingers_m`."""
    from sim.tasks import goal_site

    class GeometryEnv(CameraEnv):
        def step(self, action: np.ndarray) -> Any:
            out = super().step(action)
            env, goal = self.env, self.env.task.goals[0]
            log.append({"t": env.step_count, "ee_m": env.controller.ee_pose(env.data)[0].tolist(),
                        "target_m": env.world.pos(goal.obj).tolist(),
                        "site_m": env.world.pos(goal_site(goal)).tolist(),
                        "grip": float(action[GRIPPER]), "fingers_m": float(np.sum(env.world.finger_qpos_m()))})
            return out

    return GeometryEnv
