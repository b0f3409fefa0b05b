"""Open-loop replay of a recorded episode through both of a stage-2 controller's code paths.

Training (`forward`, via `window_mixture`) and acting (`select_action`) compute an action by
different code: forward encodes whole windows with the training modules and reads its goal frame
from the dataset; select_action encodes one step with the inference stand-ins (fused, compiled or
bf16 copies), keeps the tokens of the last T - 1 steps and takes its goal from a prompt video. Fed
the same frames and goals, they must give the same action; where they do not, the inference path
has a bug that no training loss can show. Covered: the policy's own inference path, for one env;
not the post-processor (unnormalising) nor lerobot-eval's conversion of env observations. The
replay also says how far the actions of each path are from the ones recorded (open loop: the
recorded frames, not the policy's own).

The prompt dataset must be the replayed dataset itself, so that every goal select_action picks is
a frame forward can read by index.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import torch
from torch import Tensor

from lerobot.utils.constants import ACTION
from lerobot_mimicplay.policies.common.gmm import mixture_most_likely_mean
from lerobot_mimicplay.policies.mimicplay.processor_mimicplay import PACKED_LAYOUT_KEY


@dataclass
class EpisodeReplay:
    """Per-step actions of one replayed episode, all in the policy's normalised action space."""

    episode: int
    task: str
    select_action: Tensor  # (L, A) select_action, step by step from the episode's first frame
    forward: Tensor  # (L, A) the mode mean of forward's mixture at each window's last position
    recorded: Tensor  # (L, A) the recorded actions
    goal_index: Tensor  # (L,) dataset index of the goal frame select_action used at each step

    def summary(self) -> dict[str, Any]:
        parity = (self.select_action - self.forward).abs()
        return {
            "episode": self.episode,
            "task": self.task,
            "frames": len(self.goal_index),
            "goal_first": int(self.goal_index[0]),
            "goal_last": int(self.goal_index[-1]),
            "goals_distinct": int(torch.unique(self.goal_index).numel()),
            "parity_max_abs": float(parity.max()),
            "parity_mean_abs": float(parity.mean()),
            "select_action_vs_recorded_mean_abs": float((self.select_action - self.recorded).abs().mean()),
            "forward_vs_recorded_mean_abs": float((self.forward - self.recorded).abs().mean()),
            "select_action_vs_recorded_per_dim": (self.select_action - self.recorded).abs().mean(0).tolist(),
        }


def step_observation(batch: dict[str, Any], row: int) -> dict[str, Any]:
    """The single-step observation select_action gets (as from lerobot-eval) for window `row` of a
    window batch: every `observation.*` window cut to its last step, and the row's task string."""
    obs = {
        key: (value[row : row + 1, -1] if value.ndim >= 3 else value[row : row + 1])
        for key, value in batch.items()
        if key.startswith("observation.") and not key.endswith("_is_pad")
    }
    obs["task"] = [batch["task"][row]]
    if PACKED_LAYOUT_KEY in batch:  # the pre-processor's record of a packed state split, checked by select_action
        obs[PACKED_LAYOUT_KEY] = batch[PACKED_LAYOUT_KEY]
    return obs


def episode_bounds(dataset: Any, episode: int) -> tuple[int, int]:
    """[start, end) dataset indices of `episode`."""
    record = dataset.meta.episodes[episode]
    return int(record["dataset_from_index"]), int(record["dataset_to_index"])


def _same_folder(a: str | Path | None, b: str | Path) -> bool:
    return a is not None and Path(a).expanduser().resolve() == Path(b).expanduser().resolve()


@torch.no_grad()
def replay_episode(
    policy: Any,
    preprocessor: Callable[[dict], dict],
    dataset: Any,
    episode: int,
    batch_size: int = 16,
    max_frames: int | None = None,
) -> EpisodeReplay:
    """Replay `episode` of `dataset` (a LeRobotDataset built with the policy's delta timestamps), or
    its first `max_frames` frames, through select_action and through window_mixture with the goals
    select_action used. Env 0 only; the policy is left reset-able, attached to `dataset`."""
    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import GOAL_INDEX

    cfg = policy.config
    if not _same_folder(cfg.prompt_dataset_root, dataset.root):
        raise ValueError(
            f"A replay needs the replayed dataset as the prompt dataset (prompt_dataset_root={cfg.prompt_dataset_root}, "
            f"dataset {dataset.root}): forward can only read goal frames of the dataset it replays."
        )
    if cfg.action_selection != "mode":
        raise ValueError(
            f"A replay compares deterministic actions: set action_selection='mode' (the checkpoint says "
            f"'{cfg.action_selection}')."
        )
    start, end = episode_bounds(dataset, episode)
    if max_frames is not None:
        end = min(end, start + max_frames)
    prompt_start = {e: episode_bounds(dataset, e)[0] for e in range(dataset.meta.total_episodes)}
    policy.eval()
    policy.reset()
    policy.attach_dataset(dataset.root, dataset.repo_id)
    chosen, via_forward, recorded, goals = [], [], [], []
    task = ""
    for first in range(start, end, batch_size):
        items = [dataset[i] for i in range(first, min(first + batch_size, end))]
        batch = preprocessor(torch.utils.data.default_collate(items))
        task = batch["task"][0]
        for row in range(len(items)):
            chosen.append(policy.select_action(step_observation(batch, row)).cpu())
        progress = policy.prompt_progress(0)
        goal = torch.tensor(progress.history[-len(items):]) + prompt_start[progress.episode]
        params, _ = policy.window_mixture({**batch, GOAL_INDEX: goal})
        via_forward.append(mixture_most_likely_mean(params)[:, -1].cpu())
        recorded.append(batch[ACTION][:, -1].cpu() if batch[ACTION].ndim == 3 else batch[ACTION].cpu())
        goals.append(goal)
    return EpisodeReplay(
        episode, str(task), torch.cat(chosen), torch.cat(via_forward), torch.cat(recorded), torch.cat(goals)
    )
