"""LeRobot `EnvConfig` for the MimicPlay kitchen, registered as `mimicplay_kitchen`.

`--env.task` takes one task name or a comma-separated list; each task becomes its own vector env,
so `lerobot-eval` reports success per task (as it does for LIBERO suites). Importing this module is
cheap (no MuJoCo): it also registers the gymnasium ids `gym_mimicplay_kitchen/<task>`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_mimicplay.constants import (
    ACTION_DIM,
    CAMERA_LEFT,
    CAMERA_RIGHT,
    CAMERA_WRIST,
    OBS_EFFECTOR_POSITION,
    OBS_EFFECTOR_VALID,
    OBS_IMAGE_LEFT,
    OBS_IMAGE_RIGHT,
    OBS_IMAGE_WRIST,
    ROBOT_STATE_DIM,
)
from lerobot_mimicplay.envs.registration import register_gym_envs
from lerobot_mimicplay.envs.tasks import parse_task_list

register_gym_envs()


@EnvConfig.register_subclass("mimicplay_kitchen")
@dataclass
class MimicPlayKitchenEnvConfig(EnvConfig):
    task: str = "task_1"  # one of envs.tasks.TASK_NAMES, or several comma-separated
    fps: int = 20  # the paper's control rate
    # 60 s per episode: the scripted expert needs 650-1150 steps for 3-4 subgoals (docs/kitchen.md).
    episode_length: int = 1200
    observation_height: int = 84
    observation_width: int = 84
    render_mode: str = "rgb_array"
    # Folder for one JSON line per finished episode (task, completed subgoals, ...): the paper's
    # Subgoal metric, which lerobot-eval's eval_info.json does not report. None: no log.
    episode_log_dir: str | None = None
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "effector_position": OBS_EFFECTOR_POSITION,
            "effector_valid": OBS_EFFECTOR_VALID,
            f"pixels/{CAMERA_LEFT}": OBS_IMAGE_LEFT,
            f"pixels/{CAMERA_RIGHT}": OBS_IMAGE_RIGHT,
            f"pixels/{CAMERA_WRIST}": OBS_IMAGE_WRIST,
        }
    )

    def __post_init__(self) -> None:
        parse_task_list(self.task)  # unknown names fail here, with the list of known ones
        if self.episode_length < 1:
            raise ValueError(f"env.episode_length must be >= 1, got {self.episode_length}.")
        image_shape = (self.observation_height, self.observation_width, 3)
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(ROBOT_STATE_DIM,)),
            "effector_position": PolicyFeature(type=FeatureType.STATE, shape=(3,)),
            "effector_valid": PolicyFeature(type=FeatureType.STATE, shape=(1,)),
            **{
                f"pixels/{camera}": PolicyFeature(type=FeatureType.VISUAL, shape=image_shape)
                for camera in (CAMERA_LEFT, CAMERA_RIGHT, CAMERA_WRIST)
            },
        }

    @property
    def task_names(self) -> list[str]:
        return parse_task_list(self.task)

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        kwargs: dict[str, Any] = {
            "observation_height": self.observation_height,
            "observation_width": self.observation_width,
            "episode_length": self.episode_length,
            "render_mode": self.render_mode,
        }
        if self.episode_log_dir:
            kwargs["episode_log_dir"] = str(self.episode_log_dir)
        return kwargs

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        from lerobot_mimicplay.envs.factory import create_kitchen_envs

        return create_kitchen_envs(self, n_envs=n_envs, use_async_envs=use_async_envs)
