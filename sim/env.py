"""The Gymnasium-style Franka task environment: `reset(seed)` / `step(action)` at 20 Hz."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.controller import ControllerConfig, DeltaEEController, matrix_to_rotvec
from sim.errors import ActionShapeError, EpisodeStateError, NonFiniteActionError
from sim.mujoco_gl import load_mujoco
from sim.predicates import task_success
from sim.scene import (
    AGENTVIEW_CAMERA,
    ARM_JOINTS,
    HOME_QPOS,
    IMAGE_SIZE_PX,
    PHYSICS_TIMESTEP_S,
    WRIST_CAMERA,
    build_model,
)
from sim.tasks import Task, get_task, min_gap_m
from sim.world import WorldView

logger = logging.getLogger(__name__)

ACTION_DIM = 7
PROPRIO_DIM = 8
OBS_IMAGE_KEYS = ("agentview", "wrist")


@dataclass(frozen=True)
class EnvSnapshot:
    """Everything a FrankaEnv carries between steps, copied (`FrankaEnv.snapshot`): restoring it
    and stepping again repeats the original continuation exactly."""

    data: Any  # a private MjData copy (mj_copyData: state, controls, mocap and derived quantities)
    controller: tuple[np.ndarray, ...]
    step: int
    done: bool
    clipped: int
    env_id: int  # id() of the env it came from: a snapshot restores only into that env


@dataclass(frozen=True)
class EnvConfig:
    """Environment options."""

    control_hz: float = 20.0  # control steps per simulated second
    render: bool = True  # render camera images (False: observations carry proprio only)
    image_size_px: int = IMAGE_SIZE_PX  # square camera images, pixels per side
    settle_s: float = 0.3  # simulated time objects settle after reset, before the first observation
    init_joint_noise_rad: float = 0.03  # uniform noise on the home posture at reset
    controller: ControllerConfig = ControllerConfig()  # action scaling and IK settings

    def __post_init__(self) -> None:
        substeps = 1.0 / (self.control_hz * PHYSICS_TIMESTEP_S)
        if self.control_hz <= 0 or abs(substeps - round(substeps)) > 1e-6:
            raise ValueError(
                f"EnvConfig.control_hz must divide {1 / PHYSICS_TIMESTEP_S:.0f} Hz physics, got {self.control_hz}"
            )
        if self.image_size_px < 16:
            raise ValueError(f"EnvConfig.image_size_px must be >= 16, got {self.image_size_px}")
        if self.settle_s < 0 or self.init_joint_noise_rad < 0:
            raise ValueError("EnvConfig.settle_s and init_joint_noise_rad must be >= 0")

    @property
    def substeps(self) -> int:
        return int(round(1.0 / (self.control_hz * PHYSICS_TIMESTEP_S)))


def validate_action(action: Any) -> np.ndarray:
    """A float64 (7,) copy of `action`; typed errors for a wrong shape or NaN/Inf.

    Finite values outside [-1, 1] are clipped (documented, counted in info).
    """
    try:
        arr = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ActionShapeError(f"action must be a numeric array of shape ({ACTION_DIM},): {exc}") from exc
    if arr.shape != (ACTION_DIM,):
        raise ActionShapeError(f"action must have shape ({ACTION_DIM},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise NonFiniteActionError(f"action contains NaN or Inf: {arr.tolist()}")
    return arr


class FrankaEnv:
    """One task's environment.

    obs = {"agentview": uint8 (128,128,3), "wrist": uint8 (128,128,3), "proprio": float32 (8,)}
    (image keys only when `config.render`).  proprio = [ee_pos_m (3, world), ee_rotvec (3,
    world, axis-angle of the EE frame, which is world-aligned with the gripper pointing
    down and fingers along y), finger_pos_m (2)].
    """

    def __init__(self, task: str | Task, config: EnvConfig | None = None) -> None:
        mujoco = load_mujoco()
        self.task: Task = get_task(task) if isinstance(task, str) else task
        self.config = config if config is not None else EnvConfig()
        self.model = build_model(self.task.objects)
        self.data = mujoco.MjData(self.model)
        self.world = WorldView(self.model, self.data, self.task.objects)
        self.controller = DeltaEEController(self.model, self.config.controller)
        self._renderer: Any = None
        if self.config.render:
            size = self.config.image_size_px
            self._renderer = mujoco.Renderer(self.model, size, size)
        self._arm_qpos_adr = np.array([self.model.jnt_qposadr[self.model.joint(j).id] for j in ARM_JOINTS])
        self._step = -1
        self._done = True
        self._seed: int | None = None
        self._perturb_start = -1
        self._perturb_from = np.zeros(2)
        self._perturb_to = np.zeros(2)
        self._clipped = 0

    # -- properties ---------------------------------------------------------------------
    @property
    def task_id(self) -> str:
        return self.task.task_id

    @property
    def instruction(self) -> str:
        return self.task.instruction

    @property
    def max_steps(self) -> int:
        return self.task.max_steps

    @property
    def control_period_s(self) -> float:
        return 1.0 / self.config.control_hz

    @property
    def step_count(self) -> int:
        return self._step

    # -- lifecycle ----------------------------------------------------------------------
    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> FrankaEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- episode ------------------------------------------------------------------------
    def reset(self, seed: int) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode; the same seed gives the same initial state and perturbation."""
        mujoco = load_mujoco()
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f"seed must be a non-negative int, got {seed!r}")
        seed = int(seed)
        rng = np.random.default_rng(seed)
        mujoco.mj_resetData(self.model, self.data)
        q0 = np.array(HOME_QPOS) + rng.uniform(-1, 1, len(HOME_QPOS)) * self.config.init_joint_noise_rad
        self.data.qpos[self._arm_qpos_adr] = q0
        self.world.open_fingers()
        layout = self.task.layout(rng)
        for name, (x, y, yaw) in layout.items():
            self.world.place(name, x, y, yaw)
        self._plan_perturbation(rng, layout)
        mujoco.mj_forward(self.model, self.data)
        self.controller.reset(self.data)
        self.data.ctrl[self.controller.gripper_actuator_id] = 1.0  # open
        for _ in range(int(round(self.config.settle_s / PHYSICS_TIMESTEP_S))):
            mujoco.mj_step(self.model, self.data)
        self.controller.reset(self.data)
        self._step = 0
        self._done = False
        self._seed = seed
        self._clipped = 0
        return self._observe(), self._info(success=False)

    def _plan_perturbation(self, rng: np.random.Generator, layout: dict[str, tuple[float, float, float]]) -> None:
        """Draw when and where the perturbed fixture slides (dynamic pilot only)."""
        p = self.task.perturbation
        self._perturb_start = -1
        if p is None:
            return
        lo, hi = p.start_step_range
        start = int(rng.integers(lo, hi + 1))
        origin = np.array(layout[p.body][:2])
        moved_kind = self.task.kind_of(p.body)
        others = [(np.array(v[:2]), min_gap_m(moved_kind, self.task.kind_of(k)))
                  for k, v in layout.items() if k != p.body]
        for _ in range(1000):
            angle = rng.uniform(-math.pi, math.pi)
            length = rng.uniform(p.min_displacement_m, p.max_displacement_m)
            dest = origin + length * np.array([math.cos(angle), math.sin(angle)])
            if not (0.38 <= dest[0] <= 0.64 and abs(dest[1]) <= 0.22):
                continue
            if all(np.linalg.norm(dest - o) >= gap for o, gap in others):
                break
        else:
            dest = origin
        self._perturb_start = start
        self._perturb_from = origin
        self._perturb_to = dest

    def _apply_perturbation(self) -> None:
        p = self.task.perturbation
        if p is None or self._perturb_start < 0:
            return
        k = self._step - self._perturb_start
        if 0 <= k < p.duration_steps:
            frac = 0.5 - 0.5 * math.cos(math.pi * (k + 1) / p.duration_steps)
            self.world.set_mocap_xy(p.body, self._perturb_from + frac * (self._perturb_to - self._perturb_from))

    def snapshot(self) -> EnvSnapshot:
        """A copy of the episode's state (physics, controller, step count); see restore()."""
        mujoco = load_mujoco()
        copy = mujoco.MjData(self.model)
        mujoco.mj_copyData(copy, self.model, self.data)
        return EnvSnapshot(copy, self.controller.state(), self._step, self._done, self._clipped, id(self))

    def restore(self, snapshot: EnvSnapshot) -> None:
        """Return to a snapshot() of this env: the steps after it repeat bit for bit."""
        mujoco = load_mujoco()
        if snapshot.env_id != id(self):
            raise EpisodeStateError("restore() takes a snapshot of this env, not of another one")
        mujoco.mj_copyData(self.data, self.model, snapshot.data)
        self.controller.set_state(snapshot.controller)
        self._step, self._done, self._clipped = snapshot.step, snapshot.done, snapshot.clipped

    def step(self, action: Any, *, observe: bool = True
             ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Execute one 20 Hz control step: (obs, reward, terminated, truncated, info).
        `observe=False` skips rendering (obs holds proprio only), for look-ahead rollouts."""
        mujoco = load_mujoco()
        if self._done:
            raise EpisodeStateError("step() needs reset(seed) first (and again after an episode ends)")
        arr = validate_action(action)
        clipped = np.clip(arr, -1.0, 1.0)
        if not np.array_equal(clipped, arr):
            self._clipped += 1
        self._apply_perturbation()
        self.controller.apply_action(self.data, clipped)
        n = self.config.substeps
        for i in range(n):
            self.controller.set_servo_ramp(self.data, (i + 1) / n)
            mujoco.mj_step(self.model, self.data)
        self._step += 1
        success = task_success(self.world, self.task.goals)
        truncated = not success and self._step >= self.task.max_steps
        self._done = success or truncated
        obs = self._observe() if observe else {"proprio": self.proprio()}
        return obs, float(success), success, truncated, self._info(success)

    # -- observation --------------------------------------------------------------------
    def proprio(self) -> np.ndarray:
        pos, rot = self.controller.ee_pose(self.data)
        return np.concatenate([pos, matrix_to_rotvec(rot), self.world.finger_qpos_m()]).astype(np.float32)

    def render(self, camera: str) -> np.ndarray:
        """One camera image, uint8 (H, W, 3) RGB."""
        if self._renderer is None:
            raise EpisodeStateError("this env was built with render=False")
        self._renderer.update_scene(self.data, camera=camera)
        return self._renderer.render().copy()

    def _observe(self) -> dict[str, np.ndarray]:
        obs = {"proprio": self.proprio()}
        if self._renderer is not None:
            obs["agentview"] = self.render(AGENTVIEW_CAMERA)
            obs["wrist"] = self.render(WRIST_CAMERA)
        return obs

    def _info(self, success: bool) -> dict[str, Any]:
        p = self.task.perturbation
        return {
            "task_id": self.task.task_id,
            "instruction": self.task.instruction,
            "seed": self._seed,
            "step": self._step,
            "max_steps": self.task.max_steps,
            "success": bool(success),
            "sim_time_s": float(self.data.time),
            "actions_clipped": self._clipped,
            "perturbed": bool(p is not None and 0 <= self._perturb_start < self._step),
        }
