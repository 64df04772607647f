"""Delta end-effector control: damped-least-squares IK with a posture bias, ramped servos.

Each 20 Hz control step turns a normalised 7-D action into arm servo targets:

1. the commanded EE pose integrates the scaled delta (position in metres, rotation vector
   in radians, both in the world frame), kept within `max_lead_m` of the measured EE so a
   blocked arm does not wind up;
2. `ik_iterations` damped-least-squares steps from the measured joint angles solve for
   joint targets, with a null-space pull toward the home posture;
3. the servo set-points ramp linearly from the previous targets to the new ones over the
   first `ramp_fraction` of the control period (a jump makes joints 1 and 3 chatter at
   their torque limits).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.mujoco_gl import load_mujoco
from sim.scene import ARM_JOINTS, EE_SITE, GRIPPER_ACTUATOR, HOME_QPOS

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ControllerConfig:
    """How a normalised action maps onto motion."""

    pos_step_m: float = 0.015  # EE translation per control step at |action| = 1 (0.3 m/s at 20 Hz)
    rot_step_rad: float = 0.1  # EE rotation per control step at |action| = 1
    max_lead_m: float = 0.04  # commanded EE position stays within this distance of the measured one
    ik_iterations: int = 2  # damped-least-squares iterations per control step
    ik_damping: float = 0.05  # DLS damping lambda (m / rad)
    posture_gain: float = 0.2  # null-space pull toward HOME_QPOS per iteration (fraction of error)
    max_joint_step_rad: float = 0.15  # largest joint change one IK iteration may make
    ramp_fraction: float = 0.5  # share of the control period over which servo targets ramp
    workspace_min_m: tuple[float, float, float] = (0.25, -0.35, 0.005)  # EE target bounds (world)
    workspace_max_m: tuple[float, float, float] = (0.8, 0.35, 0.6)

    def __post_init__(self) -> None:
        for name in ("pos_step_m", "rot_step_rad", "max_lead_m", "ik_damping", "max_joint_step_rad"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ControllerConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.ik_iterations < 1:
            raise ValueError(f"ControllerConfig.ik_iterations must be >= 1, got {self.ik_iterations}")
        if not 0 < self.ramp_fraction <= 1:
            raise ValueError(f"ControllerConfig.ramp_fraction must be in (0, 1], got {self.ramp_fraction}")
        if not 0 <= self.posture_gain < 1:
            raise ValueError(f"ControllerConfig.posture_gain must be in [0, 1), got {self.posture_gain}")
        if any(lo >= hi for lo, hi in zip(self.workspace_min_m, self.workspace_max_m)):
            raise ValueError("ControllerConfig.workspace_min_m must be below workspace_max_m")


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (axis * angle, rad) to a 3x3 matrix."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3)
    k = rotvec / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * (kx @ kx)


def matrix_to_rotvec(rot: np.ndarray) -> np.ndarray:
    """Inverse of rotvec_to_matrix (angle in [0, pi])."""
    mujoco = load_mujoco()
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot, dtype=np.float64).reshape(9))
    if quat[0] < 0:
        quat = -quat
    sin_half = float(np.linalg.norm(quat[1:]))
    if sin_half < 1e-12:
        return np.zeros(3)
    angle = 2.0 * math.atan2(sin_half, quat[0])
    return quat[1:] / sin_half * angle


class DeltaEEController:
    """Maps normalised delta-EE actions to servo set-points for one model."""

    def __init__(self, model: Any, config: ControllerConfig | None = None) -> None:
        mujoco = load_mujoco()
        self.config = config if config is not None else ControllerConfig()
        self._model = model
        self._scratch = mujoco.MjData(model)
        self._site_id = model.site(EE_SITE).id
        self._qpos_adr = np.array([model.jnt_qposadr[model.joint(j).id] for j in ARM_JOINTS])
        self._dof_adr = np.array([model.jnt_dofadr[model.joint(j).id] for j in ARM_JOINTS])
        self._servo_ids = np.array([model.actuator(f"servo{i + 1}").id for i in range(len(ARM_JOINTS))])
        self._gripper_id = model.actuator(GRIPPER_ACTUATOR).id
        ranges = np.array([model.jnt_range[model.joint(j).id] for j in ARM_JOINTS])
        margin = 0.02
        self._q_min = ranges[:, 0] + margin
        self._q_max = ranges[:, 1] - margin
        self._q_home = np.array(HOME_QPOS)
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self.target_pos_m = np.zeros(3)
        self.target_rot = np.eye(3)
        self._q_cmd_prev = self._q_home.copy()
        self._q_cmd = self._q_home.copy()

    @property
    def servo_ids(self) -> np.ndarray:
        return self._servo_ids

    @property
    def gripper_actuator_id(self) -> int:
        return self._gripper_id

    def arm_qpos(self, data: Any) -> np.ndarray:
        return data.qpos[self._qpos_adr].copy()

    def ee_pose(self, data: Any) -> tuple[np.ndarray, np.ndarray]:
        """Measured EE site position (m) and rotation matrix, world frame."""
        return data.site_xpos[self._site_id].copy(), data.site_xmat[self._site_id].reshape(3, 3).copy()

    def reset(self, data: Any) -> None:
        """Make the commanded pose and servo targets equal to the current state."""
        self.target_pos_m, self.target_rot = self.ee_pose(data)
        q = self.arm_qpos(data)
        self._q_cmd_prev = q.copy()
        self._q_cmd = q.copy()
        data.ctrl[self._servo_ids] = q

    def solve_ik(self, q_start: np.ndarray, target_pos_m: np.ndarray, target_rot: np.ndarray,
                 iterations: int | None = None) -> np.ndarray:
        """Joint angles moving the EE site toward (target_pos_m, target_rot) from q_start."""
        mujoco = load_mujoco()
        cfg = self.config
        model, data = self._model, self._scratch
        q = np.clip(np.array(q_start, dtype=np.float64), self._q_min, self._q_max)
        eye = np.eye(6)
        for _ in range(cfg.ik_iterations if iterations is None else iterations):
            data.qpos[self._qpos_adr] = q
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            pos = data.site_xpos[self._site_id]
            rot = data.site_xmat[self._site_id].reshape(3, 3)
            err = np.concatenate([target_pos_m - pos, matrix_to_rotvec(target_rot @ rot.T)])
            mujoco.mj_jacSite(model, data, self._jacp, self._jacr, self._site_id)
            jac = np.vstack([self._jacp[:, self._dof_adr], self._jacr[:, self._dof_adr]])
            jjt = jac @ jac.T + (cfg.ik_damping**2) * eye
            dq = jac.T @ np.linalg.solve(jjt, err)
            # Exact null-space projector, so the posture pull does not leak into the EE pose.
            null = np.eye(len(q)) - np.linalg.pinv(jac, rcond=1e-4) @ jac
            dq += null @ (cfg.posture_gain * (self._q_home - q))
            dq = np.clip(dq, -cfg.max_joint_step_rad, cfg.max_joint_step_rad)
            q = np.clip(q + dq, self._q_min, self._q_max)
        return q

    def apply_action(self, data: Any, action: np.ndarray) -> None:
        """Update the commanded pose from a validated, clipped action and solve the IK."""
        cfg = self.config
        pos, _ = self.ee_pose(data)
        target = self.target_pos_m + action[:3] * cfg.pos_step_m
        target = np.clip(target, cfg.workspace_min_m, cfg.workspace_max_m)
        lead = target - pos
        dist = float(np.linalg.norm(lead))
        if dist > cfg.max_lead_m:
            target = pos + lead * (cfg.max_lead_m / dist)
        self.target_pos_m = target
        self.target_rot = rotvec_to_matrix(action[3:6] * cfg.rot_step_rad) @ self.target_rot
        self._q_cmd_prev = self._q_cmd.copy()
        self._q_cmd = self.solve_ik(self.arm_qpos(data), self.target_pos_m, self.target_rot)
        # Gripper: action -1 -> open (ctrl 1), +1 -> closed (ctrl 0).
        data.ctrl[self._gripper_id] = 0.5 * (1.0 - float(action[6]))

    def state(self) -> tuple[np.ndarray, ...]:
        """Copies of everything apply_action and set_servo_ramp carry between control steps."""
        return (self.target_pos_m.copy(), self.target_rot.copy(), self._q_cmd_prev.copy(), self._q_cmd.copy())

    def set_state(self, state: tuple[np.ndarray, ...]) -> None:
        """Restore what state() returned (the arrays are copied again)."""
        target_pos_m, target_rot, q_cmd_prev, q_cmd = state
        self.target_pos_m, self.target_rot = target_pos_m.copy(), target_rot.copy()
        self._q_cmd_prev, self._q_cmd = q_cmd_prev.copy(), q_cmd.copy()

    def set_servo_ramp(self, data: Any, fraction_of_period: float) -> None:
        """Servo set-points at a point of the control period (0 = its start, 1 = its end)."""
        alpha = min(1.0, fraction_of_period / self.config.ramp_fraction)
        data.ctrl[self._servo_ids] = self._q_cmd_prev + alpha * (self._q_cmd - self._q_cmd_prev)
