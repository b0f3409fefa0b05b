"""End-effector delta control for the Franka: 7-d action -> TCP target -> joint position commands.

The action is `[dpos xyz, drot xyz (axis-angle, world frame), gripper]`, each in [-1, 1]. It moves a
TCP *target* pose by at most `max_translation_m` / `max_rotation_rad` per control step; the target is
kept within `max_lead_m` / `max_lead_rad` of the measured TCP pose, so pushing against an obstacle
cannot wind it up (the arm presses with a bounded force and the hidden target/pose gap stays small).
Each step, damped-least-squares differential IK (`mj_jacSite`) turns the target into joint targets for
the arm's position servos; a null-space term pulls the arm toward a comfortable posture so long
episodes do not drift into joint limits. A joint that would cross its limit is locked there and the
rest re-solve the step position first, so an arm at its limits still moves where it is told.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_mimicplay.constants import ACTION_DIM
from lerobot_mimicplay.envs.scene import ARM_ACTUATORS, ARM_JOINTS, FINGER_ACTUATORS, FINGER_JOINTS, TCP_SITE

import mujoco  # noqa: E402  (after scene, which picks the headless GL backend)

FINGER_OPEN_M = 0.04  # per finger; the gripper opening (both fingers) is 0 .. 0.08 m


@dataclass(frozen=True)
class ControlLimits:
    """Per-control-step scales of the action (at 20 Hz: 0.4 m/s and 2 rad/s at |a| = 1)."""

    max_translation_m: float = 0.02
    max_rotation_rad: float = 0.1
    max_lead_m: float = 0.04
    max_lead_rad: float = 0.3


def quat_to_mat(quat: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=float))
    return mat.reshape(3, 3)


def mat_to_quat(mat: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(mat, dtype=float).flatten())
    return quat


def rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Axis-angle vector (world frame) that rotates `current` onto `target` (both 3x3)."""
    quat = mat_to_quat(target @ current.T)
    if quat[0] < 0:  # shortest way round
        quat = -quat
    error = np.zeros(3)
    mujoco.mju_quat2Vel(error, quat, 1.0)
    return error


def axis_angle_to_mat(rotvec: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3)
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, np.asarray(rotvec, dtype=float) / angle, angle)
    return quat_to_mat(quat)


def gripper_command_to_finger_target(command: float) -> float:
    """-1 (closed) .. +1 (open) -> per-finger position target in metres."""
    return float((np.clip(command, -1.0, 1.0) + 1.0) * 0.5 * FINGER_OPEN_M)


class DifferentialIKController:
    """Tracks a TCP target pose with the arm's position actuators (one instance per MjModel)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        limits: ControlLimits | None = None,
        rest_posture: np.ndarray | None = None,
        damping: float = 1e-3,
        iterations: int = 2,
        nullspace_gain: float = 0.1,
    ) -> None:
        self.model = model
        self.limits = limits or ControlLimits()
        self.damping = damping
        self.iterations = iterations
        self.nullspace_gain = nullspace_gain
        self.site_id = model.site(TCP_SITE).id
        joint_ids = [model.joint(name).id for name in ARM_JOINTS]
        self.qpos_idx = np.array([model.jnt_qposadr[j] for j in joint_ids])
        self.dof_idx = np.array([model.jnt_dofadr[j] for j in joint_ids])
        self.joint_low = model.jnt_range[joint_ids, 0].copy()
        self.joint_high = model.jnt_range[joint_ids, 1].copy()
        self.arm_actuators = np.array([model.actuator(name).id for name in ARM_ACTUATORS])
        self.finger_actuators = np.array([model.actuator(name).id for name in FINGER_ACTUATORS])
        self.finger_qpos_idx = np.array([model.jnt_qposadr[model.joint(name).id] for name in FINGER_JOINTS])
        self.rest_posture = None if rest_posture is None else np.asarray(rest_posture, dtype=float)
        self._scratch = mujoco.MjData(model)
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self.target_pos = np.zeros(3)
        self.target_mat = np.eye(3)

    # --- state -------------------------------------------------------------------------------
    def tcp_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        return data.site_xpos[self.site_id].copy(), data.site_xmat[self.site_id].reshape(3, 3).copy()

    def gripper_opening(self, data: mujoco.MjData) -> float:
        return float(data.qpos[self.finger_qpos_idx].sum())

    def reset(self, data: mujoco.MjData) -> None:
        """Target = measured pose; servos hold the current joints; gripper keeps its opening."""
        self.target_pos, self.target_mat = self.tcp_pose(data)
        data.ctrl[self.arm_actuators] = data.qpos[self.qpos_idx]
        data.ctrl[self.finger_actuators] = data.qpos[self.finger_qpos_idx]

    # --- control -----------------------------------------------------------------------------
    def apply_action(self, data: mujoco.MjData, action: np.ndarray) -> None:
        """Move the target by the (already validated and clipped) action and write `data.ctrl`."""
        limits = self.limits
        pos, mat = self.tcp_pose(data)
        target_pos = self.target_pos + action[:3] * limits.max_translation_m
        target_mat = axis_angle_to_mat(action[3:6] * limits.max_rotation_rad) @ self.target_mat
        # Keep the target close to the measured pose (bounded contact forces, small hidden state).
        lead = target_pos - pos
        lead_norm = np.linalg.norm(lead)
        if lead_norm > limits.max_lead_m:
            target_pos = pos + lead * (limits.max_lead_m / lead_norm)
        lead_rot = rotation_error(target_mat, mat)
        lead_angle = np.linalg.norm(lead_rot)
        if lead_angle > limits.max_lead_rad:
            target_mat = axis_angle_to_mat(lead_rot * (limits.max_lead_rad / lead_angle)) @ mat
        self.target_pos, self.target_mat = target_pos, target_mat
        data.ctrl[self.arm_actuators] = self.solve_ik(data, target_pos, target_mat)
        data.ctrl[self.finger_actuators] = gripper_command_to_finger_target(action[6])

    def set_target(self, pos: np.ndarray, mat: np.ndarray) -> None:
        self.target_pos = np.asarray(pos, dtype=float).copy()
        self.target_mat = np.asarray(mat, dtype=float).copy()

    def solve_ik(self, data: mujoco.MjData, target_pos: np.ndarray, target_mat: np.ndarray) -> np.ndarray:
        """Joint positions that bring the TCP to the target (a few damped least-squares iterations)."""
        model, scratch = self.model, self._scratch
        scratch.qpos[:] = data.qpos
        q = data.qpos[self.qpos_idx].copy()
        eye6 = np.eye(6)
        for _ in range(self.iterations):
            scratch.qpos[self.qpos_idx] = q
            mujoco.mj_kinematics(model, scratch)
            mujoco.mj_comPos(model, scratch)
            pos = scratch.site_xpos[self.site_id]
            mat = scratch.site_xmat[self.site_id].reshape(3, 3)
            error = np.concatenate([target_pos - pos, rotation_error(target_mat, mat)])
            mujoco.mj_jacSite(model, scratch, self._jacp, self._jacr, self.site_id)
            jac = np.vstack([self._jacp[:, self.dof_idx], self._jacr[:, self.dof_idx]])
            q = q + self._limited_step(jac, error, q, eye6)
        return q

    def _limited_step(self, jac: np.ndarray, error: np.ndarray, q: np.ndarray, eye6: np.ndarray) -> np.ndarray:
        """Damped least-squares step that respects joint limits.

        A joint whose step would cross its limit is locked at the limit and the step is re-solved with
        the others, so the remaining joints make up for it (plain clipping would stall the TCP). With a
        joint locked the re-solve puts position first (`_position_first_step`).
        """
        free = np.ones(len(q), dtype=bool)
        step = np.zeros(len(q))
        for _ in range(3):
            locked_motion = np.where(free, 0.0, step)
            residual = error - jac @ locked_motion
            solve = self._joint_step if free.all() else self._position_first_step
            step = locked_motion.copy()
            step[free] = solve(jac[:, free], residual, eye6)
            if self.rest_posture is not None:
                step[free] += self._posture_step(jac[:, free], (self.rest_posture - q)[free], eye6)
            new_q = q + step
            crossing = free & ((new_q < self.joint_low) | (new_q > self.joint_high))
            if not crossing.any():
                break
            step[crossing] = np.clip(new_q[crossing], self.joint_low[crossing], self.joint_high[crossing]) - q[crossing]
            free &= ~crossing
            if not free.any():
                break
        return np.clip(q + step, self.joint_low, self.joint_high) - q

    def _joint_step(self, jac: np.ndarray, error: np.ndarray, eye6: np.ndarray) -> np.ndarray:
        """Damped least squares of the 6-d error, metres and radians weighed alike."""
        return jac.T @ np.linalg.solve(jac @ jac.T + self.damping * eye6, error)

    def _position_first_step(self, jac: np.ndarray, error: np.ndarray, eye6: np.ndarray) -> np.ndarray:
        """Position first, orientation with the motion position leaves free (two-level damped least
        squares), for an arm with joints locked at their limits.

        With fewer than 6 free joints the 6-d error cannot be met, and `_joint_step` would trade
        metres against radians one for one: an orientation error of a few hundredths of a radian
        would hold back centimetres of commanded motion, and the arm would stand still at its limits
        while the policy commands a move. Here the TCP moves as commanded and the tool's orientation
        gives way until it can be restored (docs/architecture.md, "Arm controller").
        """
        damping3 = self.damping * eye6[:3, :3]
        jac_pos, jac_rot = jac[:3], jac[3:]
        pos_pinv = jac_pos.T @ np.linalg.solve(jac_pos @ jac_pos.T + damping3, eye6[:3, :3])
        step = pos_pinv @ error[:3]
        pos_null = np.eye(jac.shape[1]) - pos_pinv @ jac_pos
        rot_in_null = jac_rot @ pos_null
        rot_pinv = rot_in_null.T @ np.linalg.solve(rot_in_null @ rot_in_null.T + damping3, eye6[:3, :3])
        return step + pos_null @ (rot_pinv @ (error[3:] - jac_rot @ step))

    def _posture_step(self, jac: np.ndarray, to_rest: np.ndarray, eye6: np.ndarray) -> np.ndarray:
        """A pull toward the rest posture within the motion that leaves the TCP pose unchanged."""
        pinv = jac.T @ np.linalg.solve(jac @ jac.T + self.damping * eye6, eye6)
        return (np.eye(jac.shape[1]) - pinv @ jac) @ (self.nullspace_gain * to_rest)


def validate_action(action: object) -> np.ndarray:
    """A float (7,) action clipped to [-1, 1]; wrong shapes and NaN/inf raise a ValueError that says why."""
    try:
        array = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"Action must be numeric with shape ({ACTION_DIM},); got {type(action).__name__}.") from err
    if array.shape != (ACTION_DIM,):
        raise ValueError(
            f"Action must have shape ({ACTION_DIM},) = [dpos xyz, drot xyz, gripper]; got shape {array.shape}. "
            "For a batch, step a vector env (one action per sub-env)."
        )
    if not np.all(np.isfinite(array)):
        bad = [i for i in range(ACTION_DIM) if not np.isfinite(array[i])]
        raise ValueError(f"Action contains NaN or inf at index {bad}: {array.tolist()}. The policy output is invalid.")
    return np.clip(array, -1.0, 1.0)
