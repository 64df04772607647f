"""Where a closed-loop episode's first grasp went: the evaluator's failure diagnostic.

A `GraspMonitor` watches one episode of a FrankaEnv from the simulator's ground truth, which the
policy never sees: the first goal's object, where the end effector was when the policy first
commanded the gripper closed (its distance to that object, and which movable object was nearest:
the fixtures (bowl, plate, basket, box, zone) are not candidates, and the target's offset from the
hand in world x, y: misses that lean one way are a bias, not noise), whether the object was ever
lifted, and how often the gripper was opened after that (a policy that lifts but never lets go
fails differently from one that drops or misplaces).  Until the first close it also keeps the
approach: the nearest the end effector came to the target in xy, its height above the target's
centre there, and the largest gripper command (a policy that hovers over the cube with the command
just short of closing fails differently from one that never got there).  At the first open after
the lift it keeps the release: how far the target was from the goal's place site in xy and how
high above its start (a policy that lets go short of the plate fails differently from one that
drops the cube on the way), and the site's offset from the target (site − target, world x, y: a
release that leans one way is a bias).  While the lifted target is held (gripper commanded
closed) it keeps the carry: the nearest the target came to the place site in xy and its height
above its start there (a policy that brings the cube over the plate and never opens fails in the
release decision; one that never gets there, in the carry).  `classify` turns one episode's
summary into the failure category the report tabulates (docs/results.md, "Where the grasps go")."""

from __future__ import annotations

from typing import Any

import numpy as np

from sim.scene import FIXTURE_KINDS
from sim.tasks import goal_site

# The expert closes with the EE within ~1 cm of the cube's centre; the shipped policy's 20
# successful picks in the 80 gate episodes first closed 0.5-2.5 cm from it.  Farther is a miss.
NEAR_M = 0.025
LIFTED_M = 0.05  # the target rose this far above its initial height: it was picked up

# failure categories, in the order the report prints them
CATEGORIES: tuple[str, ...] = ("success", "no_close", "wrong_object", "missed", "closed_near", "held", "lifted")
CATEGORY_LABELS: dict[str, str] = {
    "success": "success",
    "no_close": "never closed the gripper",
    "wrong_object": "first close nearest another movable object",
    "missed": f"first close > {NEAR_M * 100:.1f} cm from the target",
    "closed_near": "first close near the target, never lifted it",
    "held": "lifted the target, never opened again",
    "lifted": "lifted the target, opened, did not finish",
}


class GraspMonitor:
    """Ground-truth grasp statistics of one episode (reset with the env, fed every executed action)."""

    def __init__(self, env: Any) -> None:
        """`env`: a sim.env.FrankaEnv (its task, world view and controller are read, never changed)."""
        self._env = env
        self._summary: dict[str, Any] = {}
        self._open = True

    def reset(self) -> None:
        env = self._env
        goal = env.task.goals[0]
        self._target = goal.obj
        self._site = goal_site(goal)
        self._z0 = float(env.world.pos(goal.obj)[2])
        self._open = True
        self._summary = {"target": goal.obj, "goal": type(goal).__name__, "closes": 0, "first_close": None,
                         "target_lift_max_m": 0.0, "opens_after_lift": 0, "first_release": None, "carry": None,
                         "approach": {"min_xy_m": None, "dz_m": None, "grip_max": None}}

    def observe(self, action: np.ndarray) -> None:
        """After env.step(action): count close commands (grip ≥ 0 after an open one); at the first,
        note the EE position's xy distance to every object and the target's offset from it
        (`offset_xy_m`, target − EE in world x, y; x points away from the robot's base); track the
        target's height, and count
        open commands (grip < 0 after a close one) once it has been lifted.  Up to the first close,
        keep the approach's nearest xy distance to the target, the EE height above it there, and
        the largest gripper command; at the first open after the lift, the target's xy distance to
        the place site, the site's offset from it and its height above its start; while the lifted
        target is held, its nearest xy distance to the place site."""
        if not self._summary:
            raise RuntimeError("GraspMonitor.observe before reset")
        env, s = self._env, self._summary
        world = env.world
        grip = float(action[6])
        closing = grip >= 0.0
        if s["first_close"] is None:  # the approach, up to and including the first close command
            ee = env.controller.ee_pose(env.data)[0]
            target = world.pos(self._target)
            xy = float(np.linalg.norm(ee[:2] - target[:2]))
            a = s["approach"]
            if a["min_xy_m"] is None or xy < a["min_xy_m"]:
                a["min_xy_m"], a["dz_m"] = round(xy, 4), round(float(ee[2] - target[2]), 4)
            a["grip_max"] = round(grip if a["grip_max"] is None else max(a["grip_max"], grip), 4)
        if closing and self._open:
            s["closes"] += 1
            if s["first_close"] is None:  # ee was read above, for the approach
                dist = {o.name: float(np.linalg.norm(ee[:2] - world.pos(o.name)[:2]))
                        for o in env.task.objects if o.kind not in FIXTURE_KINDS or o.name == self._target}
                s["first_close"] = {"step": int(env.step_count), "ee_m": [round(float(v), 4) for v in ee],
                                    "target_xy_m": round(dist[self._target], 4),
                                    "nearest": min(dist, key=dist.__getitem__),
                                    "offset_xy_m": [round(float(v), 4) for v in target[:2] - ee[:2]]}
        if not closing and not self._open and s["target_lift_max_m"] >= LIFTED_M:
            s["opens_after_lift"] += 1
            if s["first_release"] is None:
                target = world.pos(self._target)
                offset = world.pos(self._site)[:2] - target[:2]
                s["first_release"] = {
                    "step": int(env.step_count),
                    "site_xy_m": round(float(np.linalg.norm(offset)), 4),
                    "offset_xy_m": [round(float(v), 4) for v in offset],
                    "target_dz_m": round(float(target[2]) - self._z0, 4)}
        self._open = not closing
        target = world.pos(self._target)
        lift = float(target[2]) - self._z0
        s["target_lift_max_m"] = round(max(s["target_lift_max_m"], lift), 4)
        if closing and lift >= LIFTED_M:  # carried: how near the held target came to the place site
            xy = float(np.linalg.norm(target[:2] - world.pos(self._site)[:2]))
            if s["carry"] is None or xy < s["carry"]["min_site_xy_m"]:
                s["carry"] = {"min_site_xy_m": round(xy, 4), "step": int(env.step_count),
                              "target_dz_m": round(lift, 4)}

    def summary(self) -> dict[str, Any]:
        s = dict(self._summary)
        for key in ("approach", "first_release", "carry"):
            if s.get(key) is not None:
                s[key] = dict(s[key])
        return s


def first_close_wrong(grasp: dict[str, Any] | None) -> bool:
    """The episode's first gripper close was nearest another movable object than its target,
    whatever happened after.  `classify` calls a *failed*, never-lifted such episode
    "wrong_object"; comparisons that pair every episode count them all with this."""
    first = (grasp or {}).get("first_close")
    return bool(first) and first["nearest"] != grasp["target"]  # type: ignore[index]


def classify(success: bool, grasp: dict[str, Any]) -> str:
    """One of CATEGORIES for an episode record's `success` and `grasp` summary."""
    if success:
        return "success"
    if grasp["target_lift_max_m"] >= LIFTED_M:
        # records written before opens_after_lift existed cannot tell: "lifted"
        return "held" if grasp.get("opens_after_lift", 1) == 0 else "lifted"
    first = grasp["first_close"]
    if first is None:
        return "no_close"
    if first_close_wrong(grasp):
        return "wrong_object"
    if first["target_xy_m"] > NEAR_M:
        return "missed"
    return "closed_near"
