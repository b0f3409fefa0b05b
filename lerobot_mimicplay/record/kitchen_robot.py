"""The sim kitchen as a LeRobot robot, so `lerobot-record` records robot demos in simulation.

Observation: the three cameras and, as scalars (lerobot-record packs them into `observation.state`),
the env's state (TCP position, quaternion, gripper), the effector position and the task progress
(`is_success`, `num_completed_subgoals`, used to cut demos at success when converting). Action: the
env's 7-d action, or LeRobot's keyboard_ee / gamepad deltas (`action_mode=ee_delta_xyz`), so a
person can drive it instead of the scripted expert. Episodes: see `phases.py`.

With `rollout_names` the same robot runs under `lerobot-rollout`: state and effector scalars become
`<name>.pos` and the actions `<name>.vel`, the only scalars LeRobot 0.6.1's rollout routes, so the
policy gets `observation.state` = [8 state values, effector x, y, z] (split again by the policy's
pre-processor, `processor_mimicplay.py`).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from lerobot.robots.robot import Robot

from lerobot_mimicplay.constants import CAMERA_LEFT, CAMERA_RIGHT, CAMERA_WRIST
from lerobot_mimicplay.record import bus
from lerobot_mimicplay.record.no_calibration import NothingToCalibrate
from lerobot_mimicplay.record.config_kitchen_robot import MimicPlayKitchenRobotConfig
from lerobot_mimicplay.record.phases import RecordPhaseWatcher

logger = logging.getLogger(__name__)

CAMERAS = (CAMERA_LEFT, CAMERA_RIGHT, CAMERA_WRIST)
STATE_NAMES = ("tcp_x", "tcp_y", "tcp_z", "tcp_qw", "tcp_qx", "tcp_qy", "tcp_qz", "gripper_opening")
EFFECTOR_NAMES = ("effector_x", "effector_y", "effector_z")
PROGRESS_NAMES = ("is_success", "num_completed_subgoals")
ACTION_NAMES = ("dx", "dy", "dz", "drx", "dry", "drz", "gripper")
KEYBOARD_ACTION_NAMES = ("delta_x", "delta_y", "delta_z", "gripper")
ACTION_MODES = ("ee_7d", "ee_delta_xyz")
ROLLOUT_OBSERVATION_SUFFIX = ".pos"  # lerobot-rollout routes scalars ending in .pos / .vel only
ROLLOUT_ACTION_SUFFIX = ".vel"  # the 7 commands are rates (deltas per step), not target positions


def keyboard_to_env_actions(actions: np.ndarray, initial_gripper: float = 1.0) -> np.ndarray:
    """(N, 4) keyboard/gamepad actions -> (N, 7) env actions: deltas as translation, no rotation,
    gripper 0 -> close (-1), 2 -> open (+1), 1 -> keep the last command."""
    actions = np.asarray(actions, dtype=np.float64).reshape(-1, 4)
    out = np.zeros((len(actions), 7))
    out[:, :3] = np.clip(actions[:, :3], -1.0, 1.0)
    gripper = initial_gripper
    for i, command in enumerate(actions[:, 3]):
        if command < 0.5:
            gripper = -1.0
        elif command > 1.5:
            gripper = 1.0
        out[i, 6] = gripper
    return out


def sim_calibration(height: int, width: int):
    """The kitchen's stereo calibration for images of this size (what the env saves with its data)."""
    from lerobot_mimicplay.envs.kitchen_env import MimicPlayKitchenEnv
    from lerobot_mimicplay.hand_tracking.calibration import CameraCalibration, StereoCalibration

    env = MimicPlayKitchenEnv("task_1", observation_height=height, observation_width=width)
    try:
        cams = env.camera_calibration()
    finally:
        env.close()
    return StereoCalibration(*(CameraCalibration(c.width, c.height, c.K, c.dist, c.T_world_camera)
                               for c in (cams[CAMERA_LEFT], cams[CAMERA_RIGHT])))


class MimicPlayKitchenRobot(NothingToCalibrate, Robot):
    config_class = MimicPlayKitchenRobotConfig
    name = "mimicplay_kitchen_sim"

    def __init__(self, config: MimicPlayKitchenRobotConfig) -> None:
        super().__init__(config)
        if config.action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got '{config.action_mode}'.")
        from lerobot_mimicplay.envs.tasks import get_task

        get_task(config.task)  # a clear error for an unknown task, before anything starts
        if config.rollout_names and config.action_mode != "ee_7d":
            raise ValueError("rollout_names carries a policy's 7-d action: use it with action_mode=ee_7d.")
        suffix, action_suffix = (ROLLOUT_OBSERVATION_SUFFIX, ROLLOUT_ACTION_SUFFIX) if config.rollout_names else ("", "")
        self._state_names = tuple(name + suffix for name in STATE_NAMES)
        self._effector_names = tuple(name + suffix for name in EFFECTOR_NAMES)
        self._ee_action_names = tuple(name + action_suffix for name in ACTION_NAMES)
        self.config = config
        self.env = None
        self.cameras: dict[str, Any] = {}  # lerobot-record sizes its image writer by len(robot.cameras)
        self.episode = 0
        self.epoch = 0  # increments at every env reset; the expert restarts with it
        self._watcher = RecordPhaseWatcher()
        self._obs: dict[str, Any] | None = None
        self._info: dict[str, Any] = {}
        self._gripper = 1.0
        self._actions_applied = 0
        self._tcp_path = 0.0  # metres travelled by the TCP since connect

    # ---- features ---------------------------------------------------------------------------------
    @property
    def observation_features(self) -> dict:
        size = (self.config.image_size, self.config.image_size, 3)
        scalars = (*self._state_names, *self._effector_names, *PROGRESS_NAMES)
        return {**{camera: size for camera in CAMERAS}, **{n: float for n in scalars}}

    @property
    def action_features(self) -> dict:
        names = self._ee_action_names if self.config.action_mode == "ee_7d" else KEYBOARD_ACTION_NAMES
        return {name: float for name in names}

    @property
    def is_connected(self) -> bool:
        return self.env is not None

    # ---- lifecycle ----------------------------------------------------------------------------------
    def connect(self, calibrate: bool = True) -> None:
        from lerobot_mimicplay.envs.kitchen_env import MimicPlayKitchenEnv

        size = self.config.image_size
        self.env = MimicPlayKitchenEnv(self.config.task, observation_height=size, observation_width=size,
                                       episode_length=self.config.max_episode_steps)
        self.cameras = {camera: None for camera in CAMERAS}
        self._watcher.install()
        bus.publish_kitchen(self.id, self)
        self.reset(0)

    def reset(self, episode: int) -> None:
        """Start env episode `episode` (seed = config.seed + episode)."""
        self.episode = int(episode)
        self._obs, self._info = self.env.reset(seed=self.config.seed + self.episode)
        self._gripper = 1.0
        self.epoch += 1

    @property
    def seed(self) -> int:
        return self.config.seed + self.episode

    def get_observation(self) -> dict[str, Any]:
        if self.env is None:
            raise ConnectionError(f"{self} is not connected.")
        episode = self._watcher.take()
        if episode is not None and not (episode == self.episode and self.epoch == 1 and self.env._step_count == 0):
            self.reset(episode)
        obs, info = self._obs, self._info
        state = np.asarray(obs["agent_pos"], dtype=float)
        effector = np.asarray(obs["effector_position"], dtype=float)
        values = {**{camera: obs["pixels"][camera] for camera in CAMERAS},
                  **dict(zip(self._state_names, map(float, state), strict=True)),
                  **dict(zip(self._effector_names, map(float, effector), strict=True)),
                  "is_success": float(bool(info.get("is_success", False))),
                  "num_completed_subgoals": float(info.get("num_completed_subgoals", 0))}
        return values

    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        if self.env is None:
            raise ConnectionError(f"{self} is not connected.")
        if self.config.action_mode == "ee_7d":
            names = self._ee_action_names
            missing = [name for name in names if name not in action]
            if missing:
                hint = (" (lerobot-rollout sends `.pos` targets when returning to the start pose, which a sim "
                        "driven by deltas cannot follow: pass --return_to_initial_position=false)"
                        if self.config.rollout_names else
                        ". For LeRobot's keyboard_ee or gamepad teleoperators pass --robot.action_mode=ee_delta_xyz")
                raise ValueError(f"{self} needs the action entries {list(names)}; missing {missing}{hint}.")
            env_action = np.array([float(action[name]) for name in names])
        else:
            missing = [name for name in KEYBOARD_ACTION_NAMES[:3] if name not in action]
            if missing:
                raise ValueError(f"{self} (action_mode=ee_delta_xyz) needs {list(KEYBOARD_ACTION_NAMES)}; missing {missing}.")
            keys = np.array([[float(action["delta_x"]), float(action["delta_y"]), float(action["delta_z"]),
                              float(action.get("gripper", 1.0))]])
            env_action = keyboard_to_env_actions(keys, self._gripper)[0]
            self._gripper = float(env_action[6])
        before = np.asarray(self._obs["agent_pos"][:3], dtype=float)
        self._obs, _, _, _, self._info = self.env.step(env_action)
        self._actions_applied += 1
        self._tcp_path += float(np.linalg.norm(np.asarray(self._obs["agent_pos"][:3], dtype=float) - before))
        return action

    def disconnect(self) -> None:
        logger.info("%s: %d actions applied since connect; the TCP travelled %.4f m.", self, self._actions_applied,
                    self._tcp_path)
        if not self._watcher.seen_any and not self.config.rollout_names:
            logger.info("%s: no lerobot-record episode announcement was seen; the env was reset once at connect.", self)
        self._watcher.remove()
        if self.env is not None:
            self.env.close()
        self.env = None
        bus.withdraw(self.id)
