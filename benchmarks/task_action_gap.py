"""How much does knowing the task say about the robot demos' actions where the tasks start alike?

`controller_goal_use.py` measures how much worse a controller's action NLL gets with another
task's goal; this script measures how much there is to lose: the held-out action NLL of simple
models with and without the task, fitted on the demos' first frames. If the task tells little
about those actions, a small goal-use gap is no sign of an ignored plan.

Per window position (the first `--first-frames` frames of each episode), in nats per action (summed
over the action dimensions, actions MIN_MAX-normalised to [-1, 1] as the policies train on them),
held out by episode (`--folds` folds, each task spread over all folds):
- `position`: one diagonal Gaussian per 5-frame position bin, all tasks pooled;
- `position, task mixture`: task-blind, but a mixture of the per-task Gaussians below, weighted by
  the tasks' frame counts: what a mixture head can do without the task if it has each task's mode;
- `position + task`: one per bin and task;
- `state`: a linear-Gaussian model of the action on the normalised robot state and the bin (ridge,
  one residual variance per action dimension), all tasks pooled;
- `state + task`: the same with the task's one-hot as well.
The gaps (`position` - `position + task`, `state` - `state + task`) are what the task is worth to
these unimodal models. A mixture head needs the task much less: `position, task mixture` -
`position + task` is at most log(number of tasks), reached when the tasks' actions are well apart.
That is the most a controller's training loss gains from reading the task in these frames, while a
controller that reads it loses far more with another task's goal (the unimodal gaps say how much).

    python benchmarks/task_action_gap.py --dataset /work/study_v2/data/robot_demos --json out.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

BIN_FRAMES = 5
MIN_STD = 0.01  # the gripper dimension is constant at the start: a floor keeps its NLL finite
RIDGE = 1e-3


def load_start_frames(root: Path, first_frames: int) -> dict[str, np.ndarray]:
    """Actions, states, position bins, task and episode of the first frames of every episode."""
    from lerobot_mimicplay.datagen.dataset_io import frame_table

    frames = frame_table(root)
    frames = frames[frames["frame_index"] < first_frames]
    if frames.empty:
        raise ValueError(f"{root} has no frames with frame_index below {first_frames}: pass --first-frames 1 or more")
    stats = json.loads((root / "meta" / "stats.json").read_text())

    def normalised(key: str) -> np.ndarray:
        low, high = np.asarray(stats[key]["min"]), np.asarray(stats[key]["max"])
        values = np.stack(frames[key].to_numpy()).astype(np.float64)
        return 2 * (values - low) / np.maximum(high - low, 1e-8) - 1

    return {
        "action": normalised("action"),
        "state": normalised("observation.state"),
        "bin": frames["frame_index"].to_numpy() // BIN_FRAMES,
        "task": frames["task_index"].to_numpy(),
        "episode": frames["episode_index"].to_numpy(),
    }


def gaussian_nll(residual: np.ndarray, variance: np.ndarray) -> np.ndarray:
    """Per-row NLL of a diagonal Gaussian, summed over dimensions."""
    return 0.5 * (np.log(2 * np.pi * variance) + residual**2 / variance).sum(-1)


def grouped_gaussian_nll(train: dict, test: dict, groups: tuple[str, ...]) -> np.ndarray:
    """Held-out NLL of one diagonal Gaussian per group (e.g. per bin, or per bin and task)."""
    def key(data):
        return [tuple(row) for row in np.stack([data[g] for g in groups], 1)]

    train_keys, test_keys = key(train), key(test)
    nll = np.empty(len(test_keys))
    for group in set(test_keys):
        rows = np.asarray([k == group for k in test_keys], dtype=bool)
        fit = train["action"][np.asarray([k == group for k in train_keys], dtype=bool)]
        if len(fit) < 2:
            raise ValueError(
                f"group {dict(zip(groups, map(int, group)))} has {len(fit)} frames outside its held-out fold: each "
                "task needs at least two episodes (and fewer --folds than its episodes)."
            )
        variance = np.maximum(fit.var(0), MIN_STD**2)
        nll[rows] = gaussian_nll(test["action"][rows] - fit.mean(0), variance)
    return nll


def task_mixture_nll(train: dict, test: dict) -> np.ndarray:
    """Held-out NLL of a task-blind mixture: per bin, the per-task Gaussians weighted by the tasks'
    frame counts. What a mixture head can do without the task if it has each task's mode."""
    log_terms = []
    for task in np.unique(train["task"]):
        weight = (train["task"] == task).mean()
        as_task = {**test, "task": np.full_like(test["task"], task)}
        log_terms.append(np.log(weight) - grouped_gaussian_nll(train, as_task, ("bin", "task")))
    stacked = np.stack(log_terms)
    top = stacked.max(0)
    return -(top + np.log(np.exp(stacked - top).sum(0)))


def linear_gaussian_nll(train: dict, test: dict, with_task: bool, bins: int, tasks: int) -> np.ndarray:
    """Held-out NLL of action ~ N(W x, diag s2), x = [state, bin one-hot (, task one-hot)], ridge fit."""
    def design(data):
        parts = [data["state"], np.eye(bins)[data["bin"]]]
        if with_task:
            parts.append(np.eye(tasks)[data["task"]])
        return np.concatenate(parts, 1)

    x, y = design(train), train["action"]
    weights = np.linalg.solve(x.T @ x + RIDGE * len(x) * np.eye(x.shape[1]), x.T @ y)
    variance = np.maximum((y - x @ weights).var(0), MIN_STD**2)
    return gaussian_nll(test["action"] - design(test) @ weights, variance)


def episode_folds(data: dict, folds: int) -> np.ndarray:
    """Fold of every frame: each task's episodes dealt round-robin over the folds."""
    fold_of_episode = {}
    for task in np.unique(data["task"]):
        for n, episode in enumerate(np.unique(data["episode"][data["task"] == task])):
            fold_of_episode[int(episode)] = n % folds
    return np.asarray([fold_of_episode[int(e)] for e in data["episode"]])


def task_action_gap(root: Path, first_frames: int = 40, folds: int = 5) -> dict:
    data = load_start_frames(root, first_frames)
    tasks = int(data["task"].max()) + 1
    if len(np.unique(data["task"])) < 2:
        raise ValueError(f"{root} has episodes of one task only: the task cannot tell anything there.")
    bins = int(data["bin"].max()) + 1
    fold = episode_folds(data, folds)
    names = ("position", "position, task mixture", "position + task", "state", "state + task")
    nll = {name: np.empty(len(fold)) for name in names}
    for k in range(folds):
        train = {key: value[fold != k] for key, value in data.items()}
        test = {key: value[fold == k] for key, value in data.items()}
        rows = fold == k
        nll["position"][rows] = grouped_gaussian_nll(train, test, ("bin",))
        nll["position, task mixture"][rows] = task_mixture_nll(train, test)
        nll["position + task"][rows] = grouped_gaussian_nll(train, test, ("bin", "task"))
        nll["state"][rows] = linear_gaussian_nll(train, test, False, bins, tasks)
        nll["state + task"][rows] = linear_gaussian_nll(train, test, True, bins, tasks)
    means = {name: float(values.mean()) for name, values in nll.items()}
    return {
        "dataset": str(root), "first_frames": first_frames, "folds": folds, "frames": len(fold),
        "episodes": len(np.unique(data["episode"])), "tasks": len(np.unique(data["task"])),
        "nll": means,
        "task_gap_position": means["position"] - means["position + task"],
        "task_gap_mixture": means["position, task mixture"] - means["position + task"],
        "task_gap_mixture_bound": float(np.log(len(np.unique(data["task"])))),
        "task_gap_state": means["state"] - means["state + task"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, required=True, help="robot episodes of several tasks")
    parser.add_argument("--first-frames", type=int, default=40, help="frames from each episode's start")
    parser.add_argument("--folds", type=int, default=5, help="held-out folds, by episode")
    parser.add_argument("--json", type=Path, help="write the figures here too")
    args = parser.parse_args()
    result = task_action_gap(args.dataset, args.first_frames, args.folds)
    for name, value in result["nll"].items():
        print(f"{name:>16}: held-out action NLL {value:.2f} nats")
    print(f"the task is worth {result['task_gap_position']:.2f} nats to the position model, "
          f"{result['task_gap_state']:.2f} to the state model and {result['task_gap_mixture']:.2f} to the task-blind "
          f"mixture (at most log {result['tasks']} = {result['task_gap_mixture_bound']:.2f} if the tasks' actions are "
          f"well apart; {result['frames']} frames, {result['episodes']} episodes)")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
