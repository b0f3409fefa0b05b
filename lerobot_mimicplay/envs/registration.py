"""Gymnasium ids for the kitchen tasks, so `gym.make("gym_mimicplay_kitchen/task_1")` works.

The namespace is the one LeRobot's `EnvConfig.gym_id` derives from the env type
(`gym_<type>/<task>`). Registration stores only an entry-point string: it imports neither MuJoCo nor
the env module, so it is cheap enough to run when the plugin registers its config.
"""

from __future__ import annotations

import gymnasium as gym

from lerobot_mimicplay.envs.tasks import TASK_NAMES

GYM_NAMESPACE = "gym_mimicplay_kitchen"
ENTRY_POINT = "lerobot_mimicplay.envs.kitchen_env:MimicPlayKitchenEnv"


def gym_id(task: str) -> str:
    return f"{GYM_NAMESPACE}/{task}"


def register_gym_envs() -> None:
    for task in TASK_NAMES:
        if gym_id(task) not in gym.registry:
            gym.register(id=gym_id(task), entry_point=ENTRY_POINT, kwargs={"task": task}, disable_env_checker=True)
