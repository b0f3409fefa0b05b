"""The scripted robot expert: tracks per-subgoal waypoints through the env's 7-d action interface.

It plays the role of the paper's teleoperator. For the task's next subgoal it plans waypoints from the
current object poses (`waypoints.py`), adds a transit through a hub pose when the tool must turn a
lot, follows them with speed-limited steps of the controller target, and re-plans when a plan ends
without the subgoal counted (up to `max_attempts`). Diversity between demos comes from the randomised
initial state, jittered free-space waypoints and speeds, and Gaussian action noise.

Optional recovery pushes (`perturbation_rate_hz` > 0, DART's idea): now and then, with the gripper
open and the next waypoint still more than `perturbation_min_distance_m` away, the executed
translation is replaced by a push in a random direction for a few steps, while the recorded action
stays what the expert commands from the state it is pushed into.
A scripted expert otherwise reaches the same grasp point every time, so a policy that is a few
centimetres off has never seen how to come back; the pushes show it.

It reads privileged simulator state (object poses, the controller target); that is fine for a
demonstrator and is never part of the recorded observation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_mimicplay.datagen.waypoints import (
    GRIPPER_OPEN,
    KitchenGeometry,
    Waypoint,
    forward_orientation,
    jitter_plan,
    plan_subgoal,
)
from lerobot_mimicplay.envs.controller import rotation_error
from lerobot_mimicplay.envs.kitchen_env import CONTROL_HZ, MimicPlayKitchenEnv

HUB_POS = np.array([-0.2, 0.25, 2.15])  # open space in front of the robot, used to turn the tool
TURN_IN_PLACE_RAD = 0.6  # tool rotations larger than this are done at the hub
HUB_RADIUS_M = 0.12  # closer than this to the hub, a new plan starts without the detour


@dataclass(frozen=True)
class ExpertConfig:
    action_noise_std: float = 0.05  # Gaussian noise on the normalised action (not on the gripper)
    waypoint_jitter_m: float = 0.015
    speed_jitter: float = 0.2
    max_rotation_speed_rad_s: float = 1.2
    max_steps_per_waypoint: int = 40  # beyond the waypoint's travel time at its speed
    max_attempts: int = 3
    perturbation_rate_hz: float = 0.0  # expected pushes per second while a push is allowed; 0: none
    perturbation_steps: int = 10  # steps one push lasts
    perturbation_speed: float = 0.3  # |translation| of the push in the unit action (0.3: 6 mm/step)
    perturbation_min_distance_m: float = 0.05  # no push this close to the next waypoint (contact)

    def __post_init__(self) -> None:
        if self.perturbation_rate_hz < 0 or self.perturbation_steps < 1 or not 0 < self.perturbation_speed <= 1:
            raise ValueError(
                "perturbation_rate_hz must be >= 0, perturbation_steps >= 1 and perturbation_speed in (0, 1]; got "
                f"{self.perturbation_rate_hz}, {self.perturbation_steps}, {self.perturbation_speed}."
            )


class ScriptedExpert:
    """`act()` returns the next action for `env` (an unwrapped `MimicPlayKitchenEnv`)."""

    def __init__(self, env: MimicPlayKitchenEnv, seed: int | None = None, config: ExpertConfig | None = None) -> None:
        self.env = env
        self.config = config or ExpertConfig()
        self.rng = np.random.default_rng(seed)
        # A stream of its own, so demos without pushes stay identical to those made before pushes existed.
        self.push_rng = np.random.default_rng([0 if seed is None else seed, 1])
        self.reset()

    def reset(self) -> None:
        self._subgoal: str | None = None
        self._plan: list[Waypoint] = []
        self._index = 0
        self._steps_on_waypoint = 0
        self._settled = 0
        self._attempts = 0
        self._gripper = GRIPPER_OPEN
        self.gave_up = False
        self._push_left = 0
        self._push = np.zeros(3)
        self._step_budget = 0

    # --- planning ------------------------------------------------------------------------------
    @property
    def current_waypoint(self) -> Waypoint | None:
        return self._plan[self._index] if self._index < len(self._plan) else None

    def _new_plan(self, subgoal: str) -> None:
        env = self.env
        geometry = KitchenGeometry.from_mujoco(env.model, env.data)
        plan = plan_subgoal(subgoal, geometry)
        plan = jitter_plan(plan, self.rng, self.config.waypoint_jitter_m, self.config.speed_jitter)
        tcp_pos, tcp_rot = env.tcp_pose()
        # Between subgoals the arm passes through the hub in the home orientation and pauses there,
        # so the IK's null-space pull brings it back to its home posture: every subgoal then starts
        # from the same posture family (without this, postures left by one subgoal, e.g. the far-left
        # microwave, run the next one into joint limits). Large tool turns are made at the hub.
        hub = HUB_POS + self.rng.uniform(-0.02, 0.02, size=3)
        transit = []
        if np.linalg.norm(tcp_pos - hub) > HUB_RADIUS_M:
            transit.append(
                Waypoint(hub, forward_orientation(0.0), self._gripper, speed=0.3, tolerance_m=0.03,
                         settle_steps=8, label="transit: hub", free_space=True)
            )
        if np.linalg.norm(rotation_error(plan[0].rot, transit[-1].rot if transit else tcp_rot)) > TURN_IN_PLACE_RAD:
            transit.append(
                Waypoint(hub, plan[0].rot, self._gripper, speed=0.3, tolerance_m=0.03, label="transit: turn", free_space=True)
            )
        plan = transit + plan
        self._subgoal, self._plan, self._index = subgoal, plan, 0
        self._steps_on_waypoint = self._settled = 0

    def _advance(self) -> None:
        self._index += 1
        self._steps_on_waypoint = self._settled = 0

    # --- acting ----------------------------------------------------------------------------------
    def act(self) -> np.ndarray:
        env = self.env
        nxt = env.tracker.next_subgoal
        if nxt is None or self.gave_up:
            return self._hold()
        if self._subgoal is None or (self._subgoal != nxt and self.current_waypoint is None):
            if self._subgoal != nxt:
                self._attempts = 0
            self._new_plan(nxt)
        if self.current_waypoint is None:  # plan finished but the subgoal was not counted: retry
            self._attempts += 1
            if self._attempts >= self.config.max_attempts:
                self.gave_up = True
                return self._hold()
            self._new_plan(nxt)
        return self._track(self.current_waypoint)

    def executed(self, action: np.ndarray) -> np.ndarray:
        """The action to send to the env for the recorded `action` (the expert's own): `action`
        itself, or during a recovery push the push's translation with the action's rotation and
        gripper."""
        cfg = self.config
        if cfg.perturbation_rate_hz <= 0:
            return action
        waypoint = self.current_waypoint
        pushable = (
            not self.gave_up
            and waypoint is not None
            and waypoint.gripper == GRIPPER_OPEN
            and np.linalg.norm(waypoint.pos - self.env.tcp_pose()[0]) > cfg.perturbation_min_distance_m
        )
        if not pushable:
            self._push_left = 0
            return action
        if self._push_left == 0 and self.push_rng.random() < cfg.perturbation_rate_hz / CONTROL_HZ:
            direction = self.push_rng.normal(size=3)
            self._push = direction / np.linalg.norm(direction) * cfg.perturbation_speed
            self._push_left = cfg.perturbation_steps
        if self._push_left == 0:
            return action
        self._push_left -= 1
        self._step_budget += 1  # a pushed step does not count against the waypoint's time
        pushed = action.copy()
        pushed[:3] = self._push
        return pushed

    def _hold(self) -> np.ndarray:
        action = np.zeros(7)
        action[6] = self._gripper
        return action

    def _track(self, waypoint: Waypoint) -> np.ndarray:
        env, cfg = self.env, self.config
        limits = env.controller.limits
        tcp_pos, tcp_rot = env.tcp_pose()
        target_pos, target_rot = env.controller.target_pos, env.controller.target_mat

        pos_error = waypoint.pos - target_pos
        distance = np.linalg.norm(pos_error)
        step = min(distance, waypoint.speed / CONTROL_HZ)
        dpos = pos_error / distance * step if distance > 1e-9 else np.zeros(3)
        rot_error = rotation_error(waypoint.rot, target_rot)
        angle = np.linalg.norm(rot_error)
        max_angle = cfg.max_rotation_speed_rad_s / CONTROL_HZ
        drot = rot_error * min(1.0, max_angle / angle) if angle > 1e-9 else np.zeros(3)

        action = np.zeros(7)
        action[:3] = dpos / limits.max_translation_m
        action[3:6] = drot / limits.max_rotation_rad
        action[:6] += self.rng.normal(0.0, cfg.action_noise_std, size=6)
        action[6] = waypoint.gripper
        self._gripper = waypoint.gripper

        if self._steps_on_waypoint == 0:  # time allowed: the travel time at its speed, plus a margin
            travel = max(distance / (waypoint.speed / CONTROL_HZ), angle / max_angle)
            self._step_budget = int(travel) + cfg.max_steps_per_waypoint
        reached = (
            np.linalg.norm(waypoint.pos - tcp_pos) <= waypoint.tolerance_m
            and np.linalg.norm(rotation_error(waypoint.rot, tcp_rot)) <= 0.15
        )
        self._steps_on_waypoint += 1
        if reached:
            self._settled += 1
            if self._settled > waypoint.settle_steps:
                self._advance()
        elif self._steps_on_waypoint >= self._step_budget:
            self._advance()  # blocked (contact) or slow: move on, the retry logic catches failures
        return np.clip(action, -1.0, 1.0)


def run_expert_episode(
    env: MimicPlayKitchenEnv,
    seed: int,
    config: ExpertConfig | None = None,
    max_steps: int | None = None,
    on_step=None,
) -> dict:
    """Reset `env` with `seed`, let the expert act until success, give-up or the step limit.

    `on_step(obs, action, info)` is called with the observation the action was chosen from and the
    expert's action (what a demo records; during a recovery push the env gets the push instead).
    Returns a summary: success, completed subgoals, the step each was completed at, length.
    """
    obs, info = env.reset(seed=seed)
    expert = ScriptedExpert(env, seed=seed, config=config)
    limit = max_steps or env._max_episode_steps
    steps = 0
    terminated = truncated = False
    while steps < limit and not (terminated or truncated) and not expert.gave_up:
        action = expert.act()
        if on_step is not None:
            on_step(obs, action, info)
        obs, _, terminated, truncated, info = env.step(expert.executed(action))
        steps += 1
    return {
        "seed": seed,
        "task": env.task,
        "is_success": bool(info["is_success"]),
        "subgoal_success": bool(info["subgoal_success"]),
        "completed_subgoals": list(info["completed_subgoals"]),
        "completed_at_step": list(env.tracker.completed_at_step),
        "num_steps": steps,
        "gave_up": expert.gave_up,
        "final_observation": obs,
        "final_info": info,
    }

