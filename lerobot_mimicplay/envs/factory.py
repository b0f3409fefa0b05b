"""Vector envs for LeRobot: one per task, so `lerobot-eval` reports success per task.

`create_kitchen_envs` returns `{"mimicplay_kitchen": {task_id: VectorEnv}}` with `task_id` the task's
stable index in the registry (`envs.tasks.TASK_NAMES`: task_1 = 0, ..., unseen_hard = 5), the
shape LeRobot's LIBERO env uses and `lerobot_eval.eval_policy_all` iterates. Async vector envs are
created lazily (`_LazyAsyncVectorEnv`), so only the task being evaluated holds worker processes and
GL contexts.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import gymnasium as gym

from lerobot_mimicplay.envs.tasks import parse_task_list, task_index

SUITE_NAME = "mimicplay_kitchen"


def make_kitchen_env(task: str, **kwargs: Any) -> gym.Env:
    from lerobot_mimicplay.envs.kitchen_env import MimicPlayKitchenEnv

    return MimicPlayKitchenEnv(task=task, **kwargs)


def create_kitchen_envs(cfg: Any, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, Any]]:
    """One vector env of `n_envs` copies per task in `cfg.task` (comma-separated names)."""
    from lerobot.envs.utils import _LazyAsyncVectorEnv, freeze_after_episode_end

    if not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive int, got {n_envs!r}.")
    tasks = parse_task_list(cfg.task)
    gym_kwargs = dict(cfg.gym_kwargs)
    envs: dict[int, Any] = {}
    for task in tasks:
        factories = [partial(make_kitchen_env, task, **gym_kwargs) for _ in range(n_envs)]
        if use_async_envs and n_envs > 1:
            envs[task_index(task)] = _LazyAsyncVectorEnv(factories)
        else:
            # Frozen after their episode (as LeRobot's async path does): a sub-env that finished
            # early is not auto-reset into an extra, unreported (but logged) episode.
            envs[task_index(task)] = gym.vector.SyncVectorEnv(
                [freeze_after_episode_end(f) for f in factories], autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP
            )
    return {SUITE_NAME: envs}
