"""Does a stage-2 checkpoint act (select_action) as it was trained (forward)? An open-loop replay.

Replays recorded robot episodes through both code paths of a `mimicplay` checkpoint
(lerobot_mimicplay/evaluation/replay.py), with the replayed dataset as its own prompt dataset so
that forward can be given every goal select_action picked:

- `fixed_goal`: the goal is the prompt's last frame at every step (a goal gap past the episode's
  end). Forward and select_action then see the same frames and goals, and must agree up to the
  inference stand-ins' rounding (float32 `fused`: ~1e-6; `bf16`, the default on AMX CPUs, rounds
  far more: pass `--acceleration fused` to test the code rather than the precision); a larger gap
  is a bug in the policy's inference path (one env; the post-processor and lerobot-eval's
  observation conversion are not part of it).
- `progress`: the checkpoint's own prompting (as in lerobot-eval). The prompt of a task is its
  first episode in the dataset, so the first replayed episode of each task is its own prompt.
  Select_action's token history then holds the goals of earlier steps, forward one goal per
  window: the gap measures what that difference costs.
- `progress_current_goal`: the same with `history_goal=current` (every step remakes the earlier
  tokens' plans with its goal): the gap must close to rounding again.

Also printed: how far each path's actions are from the recorded ones (open loop, normalised action
units), per action dimension in the JSON.

    python benchmarks/inference_parity.py --policy RUN/controller/checkpoints/last/pretrained_model \
        --dataset DATA/robot_demos --per-task 1 --max-frames 200 --json OUT.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from tqdm import tqdm

MODES = ("fixed_goal", "progress", "progress_current_goal")


def load(folder: Path, dataset_root: Path, mode: str, acceleration: str | None):
    """The checkpoint with the dataset as its prompt library, deterministic actions, `mode` prompting."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_mimicplay.hub import require_local_checkpoint
    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import MimicPlayPolicy  # registers "mimicplay"

    folder = require_local_checkpoint(folder, "controller checkpoint")
    config = PreTrainedConfig.from_pretrained(folder)
    config.prompt_dataset_root, config.prompt_dataset_repo_id = str(dataset_root), "local/replay"
    config.action_selection = "mode"
    if acceleration:
        config.inference_acceleration = acceleration
    if mode == "fixed_goal":
        config.prompt_mode, config.prompt_goal_gap = "fixed_rate", 10**9
    if mode == "progress_current_goal":
        config.history_goal = "current"
    policy = MimicPlayPolicy.from_pretrained(folder, config=config)
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(folder))
    return policy, pre


def chosen_episodes(meta, per_task: int) -> list[int]:
    """The first `per_task` episodes of every task, in index order."""
    taken: dict[str, list[int]] = {}
    for episode in range(meta.total_episodes):
        task = str(meta.episodes[episode]["tasks"][0])
        if len(taken.setdefault(task, [])) < per_task:
            taken[task].append(episode)
    return sorted(e for episodes in taken.values() for e in episodes)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", type=Path, required=True, help="a mimicplay pretrained_model folder")
    parser.add_argument("--dataset", type=Path, required=True, help="recorded robot episodes (e.g. the training demos)")
    parser.add_argument("--per-task", type=int, default=1, help="episodes replayed per task")
    parser.add_argument("--max-frames", type=int, default=None, help="replay only each episode's first N frames")
    parser.add_argument("--modes", default=",".join(MODES), help=f"comma-separated, of {MODES}")
    parser.add_argument("--acceleration", help="override the checkpoint's inference_acceleration (auto, none, fused, bf16, "
                        "compile); the JSON records what it resolved to")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    modes = args.modes.split(",")
    if unknown := sorted(set(modes) - set(MODES)):
        parser.error(f"unknown --modes {unknown}; choose from {MODES}")

    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.factory import resolve_delta_timestamps

    from lerobot_mimicplay.evaluation.replay import replay_episode
    from lerobot_mimicplay.policies.common.bf16_inference import resolve_acceleration

    meta = LeRobotDataset("local/replay", root=args.dataset).meta
    episodes = chosen_episodes(meta, args.per_task)
    results = {"policy": str(args.policy), "dataset": str(args.dataset), "max_frames": args.max_frames, "modes": {}}
    for mode in modes:
        policy, pre = load(args.policy, args.dataset, mode, args.acceleration)
        dataset = LeRobotDataset(
            "local/replay", root=args.dataset, delta_timestamps=resolve_delta_timestamps(policy.config, meta)
        )
        rows = []
        for episode in tqdm(episodes, desc=mode):
            replay = replay_episode(policy, pre, dataset, episode, args.batch_size, args.max_frames)
            rows.append(replay.summary())
            r = rows[-1]
            print(f"{mode:21s} episode {episode:3d} ({r['task'][:40]}): {r['frames']} frames, {r['goals_distinct']} goals; "
                  f"|select_action - forward| max {r['parity_max_abs']:.2e} mean {r['parity_mean_abs']:.2e}; "
                  f"vs recorded: select_action {r['select_action_vs_recorded_mean_abs']:.3f}, "
                  f"forward {r['forward_vs_recorded_mean_abs']:.3f}")
        results["modes"][mode] = {
            "inference_acceleration": policy.config.inference_acceleration,
            "inference": resolve_acceleration(policy.config.inference_acceleration, policy.config.device),
            "history_goal": policy.config.history_goal,
            "episodes": rows,
        }
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
        print(f"Written: {args.json}")
    return results


if __name__ == "__main__":
    main()
