"""Scripted waypoint expert that reads the true state (the learned policy may not).

For each goal in order: approach above the object, descend, close, lift (re-try if the
object did not come up), carry at a safe height, lower, open, retreat; pushing goals go
behind the object at table height with the gripper closed and push it into the zone.
It re-reads object and fixture poses every step, so a fixture displaced mid-episode (the
pilot's dynamic variant) is followed.  Actions are the same normalised 7-D deltas a
policy emits.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from sim.controller import matrix_to_rotvec
from sim.env import FrankaEnv
from sim.predicates import receptacle_inner_half_m
from sim.scene import CUBE_HALF_M, FLOOR_HALF_THICKNESS_M, PLATE_HALF_THICKNESS_M
from sim.tasks import Goal, PlaceIn, PlaceOn, PushTo, StackOn

logger = logging.getLogger(__name__)

OPEN, CLOSE = -1.0, 1.0
# Every phase ScriptedExpert.phase takes (pick and place, then the pushing-only "push", "backoff").
EXPERT_PHASES: tuple[str, ...] = ("approach", "descend", "close", "reopen", "lift", "carry", "lower", "release",
                                  "retreat", "push", "backoff")


@dataclass(frozen=True)
class ExpertConfig:
    """Waypoint expert tuning."""

    carry_z_m: float = 0.17  # EE height while carrying (clears basket and box walls)
    hover_above_m: float = 0.09  # approach height above the grasp point
    position_gain: float = 0.8  # fraction of the remaining error commanded per step
    reach_tol_m: float = 0.012  # waypoint reached (coarse)
    fine_tol_m: float = 0.005  # waypoint reached (grasp / release heights)
    close_steps: int = 7  # control steps the gripper gets to close
    open_steps: int = 5  # control steps the gripper gets to open
    push_speed: float = 0.5  # normalised action magnitude while pushing
    # On the way to a grasp with the EE already below the hover height and within this xy distance
    # of the grasp point (a state a policy reaches, not the expert), descend from there instead of
    # rising to the hover point first.  0 = always rise (the default; every clean and DART set).
    descend_from_below_m: float = 0.0
    # In descend, also close once the EE is at or below grasp height (less than fine_tol_m above it)
    # and within this xy distance of the grasp point: a rule a policy that cannot resolve the last
    # few millimetres can still learn.  The grasp holds at 1.5 cm offsets as reliably as at 0
    # (bench/expert_close_tolerance.py).  0 = close only within fine_tol_m in 3-D (the default;
    # every set before the fourteenth session).
    close_xy_tol_m: float = 0.0

    def __post_init__(self) -> None:
        if not 0 < self.position_gain <= 1:
            raise ValueError("ExpertConfig.position_gain must be in (0, 1]")
        if self.close_steps < 1 or self.open_steps < 1:
            raise ValueError("ExpertConfig.close_steps and open_steps must be >= 1")
        if not 0.0 <= self.descend_from_below_m <= 0.1:
            raise ValueError(f"ExpertConfig.descend_from_below_m={self.descend_from_below_m} must lie in [0, 0.1]")
        if not 0.0 <= self.close_xy_tol_m <= 0.03:
            raise ValueError(f"ExpertConfig.close_xy_tol_m={self.close_xy_tol_m} must lie in [0, 0.03]")


def _grasp_offset_m(kind: str) -> float:
    """EE height above the object's body origin when grasping it."""
    return 0.01 if kind == "bear" else 0.0


def _wrap_quarter(yaw: float) -> float:
    """A cube's yaw folded into [-pi/4, pi/4] (its faces repeat every 90 degrees)."""
    return (yaw + math.pi / 4) % (math.pi / 2) - math.pi / 4


class ScriptedExpert:
    """Produces expert actions for one env; call reset() after env.reset()."""

    def __init__(self, env: FrankaEnv, config: ExpertConfig | None = None) -> None:
        self.env = env
        self.config = config if config is not None else ExpertConfig()
        self.reset()

    def reset(self) -> None:
        self._goal_index = 0
        self._phase = "approach"
        self._phase_steps = 0
        self._grasp_yaw = 0.0
        self._retries = 0

    @property
    def phase(self) -> str:
        return self._phase

    @property
    def retries(self) -> int:
        """Grasp or push attempts restarted so far this episode."""
        return self._retries

    @property
    def done(self) -> bool:
        return self._goal_index >= len(self.env.task.goals)

    def snapshot(self) -> tuple[int, str, int, float, int]:
        """The expert's episode state (goal, phase, step in phase, grasp yaw, retries)."""
        return (self._goal_index, self._phase, self._phase_steps, self._grasp_yaw, self._retries)

    def restore(self, state: tuple[int, str, int, float, int]) -> None:
        self._goal_index, self._phase, self._phase_steps, self._grasp_yaw, self._retries = state

    def _goto(self, name: str) -> None:
        self._phase = name
        self._phase_steps = 0

    def _move(self, target_m: np.ndarray, yaw_rad: float, grip: float, speed: float = 1.0) -> np.ndarray:
        cfg = self.env.controller.config
        pos, rot = self.env.controller.ee_pose(self.env.data)
        v = self.config.position_gain * (np.asarray(target_m) - pos) / cfg.pos_step_m
        peak = float(np.max(np.abs(v)))
        if peak > speed:
            v *= speed / peak
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        r_des = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        w = matrix_to_rotvec(r_des @ rot.T) / cfg.rot_step_rad
        peak_w = float(np.max(np.abs(w)))
        if peak_w > 1.0:
            w /= peak_w
        return np.concatenate([v, w, [grip]])

    def _ee(self) -> np.ndarray:
        return self.env.controller.ee_pose(self.env.data)[0]

    def act(self) -> np.ndarray:
        """The next action (float64, shape (7,))."""
        self._phase_steps += 1
        if self.done:
            pos = self._ee()
            return self._move(pos, self._grasp_yaw, OPEN)
        goal = self.env.task.goals[self._goal_index]
        if isinstance(goal, PushTo):
            return self._push(goal)
        return self._pick_place(goal)

    # -- pick and place -------------------------------------------------------------------
    def _object_yaw(self, name: str) -> float:
        world = self.env.world
        kind = world.kind(name)
        if kind == "cube":
            return _wrap_quarter(world.yaw(name))
        if kind == "bear":
            return world.yaw(name)
        return 0.0

    def _release_point(self, goal: Goal) -> tuple[np.ndarray, float]:
        """Where the EE releases the object, and the yaw to hold."""
        world = self.env.world
        kind = world.kind(goal.obj)
        lift = world.rest_height_m(goal.obj) + _grasp_offset_m(kind)
        if isinstance(goal, PlaceIn):
            centre = world.pos(goal.receptacle)
            yaw = world.yaw(goal.receptacle)
            floor_z = centre[2] + 2 * FLOOR_HALF_THICKNESS_M
            # Pick the candidate spot farthest from other objects already inside.
            inner = receptacle_inner_half_m(world.kind(goal.receptacle))
            offset = min(0.035, inner - 0.04)
            c, s = math.cos(yaw), math.sin(yaw)
            spots = [np.zeros(2)] + [np.array([c * dx - s * dy, s * dx + c * dy]) * offset
                                     for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))]
            others = [world.pos(n)[:2] for n, o in world.objects.items()
                      if o.movable and n != goal.obj]
            near = [p for p in others if np.linalg.norm(p - centre[:2]) < inner]
            best = max(spots, key=lambda d: min((np.linalg.norm(centre[:2] + d - p) for p in near), default=1.0)
                       - (0.001 * np.linalg.norm(d)))
            xy = centre[:2] + best
            return np.array([xy[0], xy[1], floor_z + lift + 0.015]), self._grasp_yaw
        if isinstance(goal, PlaceOn):
            centre = world.pos(goal.plate)
            top_z = centre[2] + 2 * PLATE_HALF_THICKNESS_M
            return np.array([centre[0], centre[1], top_z + lift + 0.012]), self._grasp_yaw
        if isinstance(goal, StackOn):
            base = world.pos(goal.base)
            base_yaw = world.yaw(goal.base)
            # Match the base cube's faces with the held cube (nearest multiple of 90 degrees).
            yaw = self._grasp_yaw + _wrap_quarter(base_yaw - self._grasp_yaw)
            return np.array([base[0], base[1], base[2] + 2 * CUBE_HALF_M + 0.01]), yaw
        raise TypeError(f"not a placing goal: {goal}")

    def _holding(self, name: str) -> bool:
        world = self.env.world
        return world.pos(name)[2] > world.rest_height_m(name) + 0.025 or (
            world.touches_gripper(name) and float(np.sum(world.finger_qpos_m())) > 0.01
        )

    def _pick_place(self, goal: Goal) -> np.ndarray:
        cfg = self.config
        world = self.env.world
        obj = goal.obj
        kind = world.kind(obj)
        ee = self._ee()
        obj_pos = world.pos(obj)
        grasp = obj_pos + np.array([0.0, 0.0, _grasp_offset_m(kind)])
        phase = self._phase
        if phase == "approach":
            self._grasp_yaw = self._object_yaw(obj)
            hover = grasp + np.array([0.0, 0.0, cfg.hover_above_m])
            if ee[2] < hover[2] - 0.03 and np.linalg.norm(grasp[:2] - ee[:2]) < cfg.descend_from_below_m:
                self._goto("descend")
                return self._move(grasp, self._grasp_yaw, OPEN, speed=0.7)
            if ee[2] < hover[2] - 0.03 and np.linalg.norm(ee[:2] - hover[:2]) > 0.02:
                hover = np.array([ee[0], ee[1], hover[2]])  # rise first, then travel
            if (np.linalg.norm(grasp[:2] - ee[:2]) < cfg.reach_tol_m
                    and abs(ee[2] - grasp[2] - cfg.hover_above_m) < 0.03):
                self._goto("descend")
            return self._move(hover, self._grasp_yaw, OPEN)
        if phase == "descend":
            self._grasp_yaw = self._object_yaw(obj)
            low = float(ee[2] - grasp[2]) < cfg.fine_tol_m
            near_xy = float(np.linalg.norm(grasp[:2] - ee[:2])) < cfg.close_xy_tol_m
            if np.linalg.norm(grasp - ee) < cfg.fine_tol_m or (low and near_xy) or self._phase_steps > 25:
                self._goto("close")
            return self._move(grasp, self._grasp_yaw, OPEN, speed=0.7)
        if phase == "close":
            if self._phase_steps >= cfg.close_steps:
                width = float(np.sum(world.finger_qpos_m()))
                self._goto("lift" if width > 0.008 else "reopen")
            return self._move(grasp, self._grasp_yaw, CLOSE)
        if phase == "reopen":
            if self._phase_steps >= cfg.open_steps:
                self._retries += 1
                self._goto("approach")
            return self._move(ee + np.array([0, 0, 0.03]), self._grasp_yaw, OPEN)
        if phase == "lift":
            target = np.array([ee[0], ee[1], cfg.carry_z_m])
            if ee[2] > obj_pos[2] + 0.05 or ee[2] > cfg.carry_z_m - 0.02:
                self._goto("carry" if self._holding(obj) else "reopen")
            return self._move(target, self._grasp_yaw, CLOSE)
        release, yaw = self._release_point(goal)
        if phase == "carry":
            if not self._holding(obj):
                self._goto("reopen")
                return self._move(ee, self._grasp_yaw, OPEN)
            target = np.array([release[0], release[1], cfg.carry_z_m])
            if np.linalg.norm(target[:2] - ee[:2]) < cfg.reach_tol_m * 0.7:
                self._goto("lower")
            return self._move(target, yaw, CLOSE)
        if phase == "lower":
            if np.linalg.norm(release - ee) < cfg.fine_tol_m * 1.5 or self._phase_steps > 30:
                self._goto("release")
            return self._move(release, yaw, CLOSE, speed=0.8)
        if phase == "release":
            if self._phase_steps >= cfg.open_steps:
                self._goto("retreat")
            return self._move(release, yaw, OPEN)
        if phase == "retreat":
            target = np.array([ee[0], ee[1], cfg.carry_z_m])
            if ee[2] > release[2] + 0.06 or ee[2] > cfg.carry_z_m - 0.02:
                self._goal_index += 1
                self._goto("approach")
            return self._move(target, yaw, OPEN)
        raise AssertionError(f"unknown phase {phase}")

    # -- pushing --------------------------------------------------------------------------
    def _push(self, goal: PushTo) -> np.ndarray:
        cfg = self.config
        world = self.env.world
        ee = self._ee()
        obj = world.pos(goal.obj)
        zone = world.pos(goal.zone)
        delta = zone[:2] - obj[:2]
        dist = float(np.linalg.norm(delta))
        direction = delta / max(dist, 1e-9)
        push_z = 0.022
        contact_back_m = CUBE_HALF_M + 0.03  # EE centre this far behind the cube's centre
        behind = obj[:2] - direction * (contact_back_m + 0.03)
        phase = self._phase
        if phase == "approach":
            target = np.array([behind[0], behind[1], 0.09])
            if ee[2] < 0.07 and np.linalg.norm(ee[:2] - behind) > 0.02:
                target = np.array([ee[0], ee[1], 0.1])
            if np.linalg.norm(target - ee) < cfg.reach_tol_m:
                self._goto("descend")
            return self._move(target, 0.0, CLOSE)
        if phase == "descend":
            target = np.array([behind[0], behind[1], push_z])
            if np.linalg.norm(target - ee) < cfg.fine_tol_m * 1.5 or self._phase_steps > 25:
                self._goto("push")
            return self._move(target, 0.0, CLOSE, speed=0.8)
        if phase == "push":
            rel = ee[:2] - obj[:2]
            lateral = abs(rel[0] * direction[1] - rel[1] * direction[0])
            if dist < 0.012:
                self._goto("retreat")
                return self._move(np.array([ee[0], ee[1], ee[2]]), 0.0, CLOSE)
            if lateral > 0.02:
                self._retries += 1
                self._goto("backoff")
                return self._move(ee, 0.0, CLOSE)
            ahead = obj[:2] - direction * contact_back_m + direction * min(dist, 0.03) * 1.5
            target = np.array([ahead[0], ahead[1], push_z])
            return self._move(target, 0.0, CLOSE, speed=cfg.push_speed)
        if phase == "backoff":
            target = np.array([ee[0] - direction[0] * 0.04, ee[1] - direction[1] * 0.04, 0.1])
            if ee[2] > 0.07:
                self._goto("approach")
            return self._move(target, 0.0, CLOSE)
        if phase == "retreat":
            back = ee[:2] - direction * 0.03
            target = np.array([back[0], back[1], 0.12])
            if ee[2] > 0.08:
                self._goal_index += 1
                self._goto("approach")
            return self._move(target, 0.0, CLOSE)
        raise AssertionError(f"unknown phase {phase}")


def expert_chunk(env: FrankaEnv, expert: ScriptedExpert, horizon: int) -> np.ndarray:
    """(horizon, 7) float32: the clean expert's actions from the env's current state on, found by
    running them without noise or rendering and then restoring env and expert, so the episode
    goes on as if this had not run.  Past the episode's end the last action repeats (as
    policy.episodes.EpisodeIndex.chunk_indices pads).  The first row is what expert.act()
    returns next."""
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    env_state, expert_state = env.snapshot(), expert.snapshot()
    out = np.empty((horizon, 7), np.float32)
    try:
        n = 0
        while n < horizon:
            action = np.clip(expert.act(), -1.0, 1.0)  # executed in float64, as a recorded episode does
            out[n] = action
            n += 1
            _, _, terminated, truncated, _ = env.step(action, observe=False)
            if terminated or truncated:
                break
        out[n:] = out[n - 1]
    finally:
        env.restore(env_state)
        expert.restore(expert_state)
    return out


def run_expert_episode(env: FrankaEnv, seed: int, config: ExpertConfig | None = None) -> dict[str, object]:
    """Run one expert episode to success or the step limit; returns a summary dict."""
    env.reset(seed)
    expert = ScriptedExpert(env, config)
    info: dict[str, object] = {}
    steps = 0
    while True:
        _, _, terminated, truncated, info = env.step(expert.act())
        steps += 1
        if terminated or truncated:
            break
    return {"task_id": env.task_id, "seed": seed, "success": bool(info["success"]), "steps": steps,
            "retries": expert.retries}
