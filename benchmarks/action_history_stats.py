"""How much of a demo's next action does its own recent history give away, and how much only the task?

Stage 2 sees a window of 10 steps. If the previous action (readable from the motion in the window's
proprioception and wrist frames) predicts the next one well, a controller can fit its demos by
continuing its own motion (the copycat shortcut of behaviour cloning with history) and never needs
its latent plan, except where an episode starts and the task alone decides the direction. This
prints, from a robot dataset's actions (translation part, the first three dimensions):

- per task, the mean action and its within-task spread over frame ranges of the episodes
  (`--ranges`): where the task means are far apart against the spread, the task decides the motion;
- the spread of all actions and of the residual after copying the previous action of the same
  episode: what history leaves to be explained.

    python benchmarks/action_history_stats.py --dataset DATA/robot_demos [--ranges 0-10 10-40 40-100] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def parse_range(text: str) -> tuple[int, int]:
    low, _, high = text.partition("-")
    if not (low.isdigit() and high.isdigit()) or int(high) <= int(low):
        raise SystemExit(f"--ranges takes LOW-HIGH frame ranges with HIGH > LOW, e.g. 0-10; got '{text}'.")
    return int(low), int(high)


def load_actions(root: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[int, str]]:
    """(actions, episode index, frame index, task index, task names) of a LeRobotDataset folder."""
    from lerobot.datasets import LeRobotDataset

    if not (root / "meta" / "info.json").is_file():
        raise SystemExit(f"--dataset {root} is not a LeRobotDataset folder (no meta/info.json).")
    dataset = LeRobotDataset(f"local/{root.name}", root=root)
    columns = dataset.hf_dataset.with_format("numpy")
    actions = np.stack(columns["action"]).astype(np.float64)
    names = {int(i): str(t) for t, i in zip(dataset.meta.tasks.index, dataset.meta.tasks["task_index"], strict=True)}
    return (actions, np.asarray(columns["episode_index"]), np.asarray(columns["frame_index"]),
            np.asarray(columns["task_index"]), names)


def history_stats(actions: np.ndarray, episode: np.ndarray, frame: np.ndarray, task: np.ndarray,
                  ranges: list[tuple[int, int]], dims: int = 3) -> dict:
    """The figures of the module docstring; `actions` (N, D) in dataset order (episodes contiguous)."""
    moves = actions[:, :dims]
    per_range = {}
    for low, high in ranges:
        in_range = (frame >= low) & (frame < high)
        per_task = {}
        for t in np.unique(task[in_range]):
            chosen = moves[in_range & (task == t)]
            per_task[int(t)] = {"mean": chosen.mean(0).round(3).tolist(), "within_std": round(float(chosen.std(0).mean()), 3),
                                "frames": int(len(chosen))}
        means = np.array([v["mean"] for v in per_task.values()])
        spread = [np.linalg.norm(a - b) for i, a in enumerate(means) for b in means[i + 1:]]
        per_range[f"{low}-{high}"] = {"per_task": per_task,
                                      "mean_distance_between_tasks": round(float(np.mean(spread)), 3) if spread else None}
    same_episode = np.r_[False, episode[1:] == episode[:-1]]
    residual = moves[same_episode] - moves[np.flatnonzero(same_episode) - 1]
    return {"ranges": per_range, "action_std": moves.std(0).round(3).tolist(),
            "residual_std_after_copying_previous": residual.std(0).round(3).tolist()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", type=Path, required=True)
    parser.add_argument("--ranges", nargs="+", default=["0-10", "10-40", "40-100"])
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    actions, episode, frame, task, names = load_actions(args.dataset)
    stats = history_stats(actions, episode, frame, task, [parse_range(r) for r in args.ranges])
    stats["tasks"] = names
    for name, entry in stats["ranges"].items():
        print(f"frames {name}: task means {entry['mean_distance_between_tasks']} apart on average")
        for t, v in entry["per_task"].items():
            print(f"  task {t} ({names[t][:40]}): mean {v['mean']}, within-task std {v['within_std']}")
    print(f"action std {stats['action_std']}; residual std after copying the previous action "
          f"{stats['residual_std_after_copying_previous']}")
    if args.json:
        args.json.write_text(json.dumps(stats, indent=2))


if __name__ == "__main__":
    main()
