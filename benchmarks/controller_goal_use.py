"""Does a trained stage-2 controller use its latent plan? Action NLL with the right goal vs another task's.

Stage 2 sees the task only through the plan the frozen planner makes from the goal frame. If its
action NLL on held-out robot episodes is no worse when each window gets the goal of another task's
episode (at the same fraction of that episode), it ignores the plan, and in closed loop it can
only guess which task it is doing. Printed per dataset: the mean per-window action NLL with the own
goal (H ~ U[goal_horizon_min, goal_horizon_max] ahead, as in training) and with the swapped goal,
over windows spread evenly over the dataset (or, with `--first-frames N`, over the first N frames
of each episode, where the trained tasks start alike and only the plan says which one it is; or,
with `--after-subgoal N`, over the N frames after each subgoal but the last is completed, where the
arm has just let go and its recent history says nothing of what comes next); evaluation mode (no
dropout), the checkpoint's own pre-processor.

    python benchmarks/controller_goal_use.py --policy RUN/controller/checkpoints/last/pretrained_model \
        --dataset DATA/prompts/robot --dataset DATA/robot_demos
    python benchmarks/controller_goal_use.py ... --after-subgoal 40 --windows 120
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def load_controller(folder: Path):
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_mimicplay.hub import require_local_checkpoint
    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import MimicPlayPolicy

    folder = require_local_checkpoint(folder, "controller checkpoint")
    policy = MimicPlayPolicy.from_pretrained(folder)
    policy.eval()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(folder))
    return policy, pre


def swapped_goals(goal: np.ndarray, episode: np.ndarray, bounds: dict[int, tuple[int, int]], task: dict[int, str]) -> np.ndarray:
    """Each goal moved to the next episode of another task (in index order, cyclically), at the same
    fraction of that episode."""
    order = sorted(bounds)
    out = np.empty_like(goal)
    for i, (g, e) in enumerate(zip(goal, episode, strict=True)):
        start, end = bounds[e]
        position = order.index(e)
        other = next(order[(position + k) % len(order)] for k in range(1, len(order)) if task[order[(position + k) % len(order)]] != task[e])
        other_start, other_end = bounds[other]
        fraction = (g - start) / max(end - start - 1, 1)
        out[i] = other_start + round(fraction * (other_end - other_start - 1))
    return out


def window_starts(bounds: dict[int, tuple[int, int]], windows: int, first_frames: int | None,
                  transitions: np.ndarray | None = None, after_subgoal: int | None = None) -> np.ndarray:
    """Frame indices of the windows: `windows` spread evenly over the dataset; with `first_frames`,
    windows // episodes per episode spread over each episode's first frames (where the trained tasks
    all start alike and only the plan can tell the controller which one it does); with
    `after_subgoal`, windows // len(transitions) spread over the `after_subgoal` frames that follow
    each of `transitions` ((frame, episode end) rows of `subgoal_transitions`), clipped to its episode."""
    from lerobot_mimicplay.evaluation.figures import episode_start_frames

    if after_subgoal is not None:
        if transitions is None or not len(transitions):
            raise ValueError("--after-subgoal needs episodes in which a subgoal other than the last is completed.")
        ranges = [(int(frame), int(end)) for frame, end in transitions]
        index, _ = episode_start_frames(ranges, max(1, windows // len(ranges)), after_subgoal)
        return index
    if first_frames is None:
        total = max(end for _, end in bounds.values())
        return np.linspace(0, total - 1, windows).round().astype(int)
    index, _ = episode_start_frames([bounds[e] for e in sorted(bounds)], max(1, windows // len(bounds)), first_frames)
    return index


def subgoal_transitions(completed: np.ndarray, bounds: dict[int, tuple[int, int]], subgoals: dict[int, int]) -> np.ndarray:
    """(frame, episode end) rows, in frame order, of the frames at which an episode's
    `subgoals_completed` count goes up, except to its task's number of subgoals (`subgoals`, per
    episode): the task is done then and nothing comes next. (Generated episodes end on the step
    that completes the last subgoal, so that rise is rarely stored.)"""
    frames = []
    for episode, (start, end) in bounds.items():
        count = completed[start:end]
        rises = np.flatnonzero(np.diff(count) > 0) + 1
        frames += [(start + int(r), end) for r in rises if count[r] < subgoals[episode]]
    return np.asarray(sorted(frames), dtype=np.int64).reshape(-1, 2)


def episode_subgoal_counts(dataset_root: Path) -> dict[int, int]:
    """{episode: its task's number of subgoals}, from the task names of meta/mimicplay.json."""
    from lerobot_mimicplay.constants import MIMICPLAY_META_FILE
    from lerobot_mimicplay.envs.tasks import get_task

    meta = dataset_root / MIMICPLAY_META_FILE
    records = json.loads(meta.read_text()).get("episodes", []) if meta.is_file() else []
    counts = {int(r["episode_index"]): len(get_task(r["task_name"]).subgoals) for r in records if "task_name" in r}
    if not counts:
        raise ValueError(f"{meta} names no episode's task, which --after-subgoal needs to know each task's last "
                         "subgoal: use robot data from `mimicplay-generate robot-demos` or `prompts --sources robot`.")
    return counts


def open_swap_dataset(policy, dataset_root: Path):
    """The task dataset as the controller's windows (its delta timestamps), attached as the policy's
    goal source, with each episode's task and [from, to) frame bounds; at least two tasks, for a swap."""
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.factory import resolve_delta_timestamps

    probe = LeRobotDataset("local/eval", root=dataset_root)
    task = {e: probe.meta.episodes[e]["tasks"][0] for e in range(probe.meta.total_episodes)}
    if len(set(task.values())) < 2:
        raise ValueError(f"{dataset_root} has episodes of one task only: a goal swap needs at least two tasks.")
    dataset = LeRobotDataset("local/eval", root=dataset_root, delta_timestamps=resolve_delta_timestamps(policy.config, probe.meta))
    policy.attach_dataset(dataset_root)
    bounds = {e: (int(probe.meta.episodes[e]["dataset_from_index"]), int(probe.meta.episodes[e]["dataset_to_index"]))
              for e in range(probe.meta.total_episodes)}
    return dataset, probe, task, bounds


def goal_pairs(policy, pre, dataset, bounds: dict[int, tuple[int, int]], task: dict[int, str], chosen: np.ndarray,
               batch_size: int, seed: int):
    """Batches of the chosen windows (through the controller's pre-processor) with each window's own
    goal (H ~ U[goal_horizon_min, goal_horizon_max] ahead, clamped to its episode) and the swapped
    one of another task (`swapped_goals`), as dataset frame index tensors."""
    cfg = policy.config
    rng = np.random.default_rng(seed)
    for start in range(0, len(chosen), batch_size):
        items = [dataset[int(i)] for i in chosen[start : start + batch_size]]
        batch = pre(torch.utils.data.default_collate(items))
        index = batch["index"].reshape(-1).numpy()
        episode = batch["episode_index"].reshape(-1).numpy()
        end = np.asarray([bounds[int(e)][1] for e in episode])
        goal = np.minimum(index + rng.integers(cfg.goal_horizon_min, cfg.goal_horizon_max + 1, len(index)), end - 1)
        yield batch, torch.from_numpy(goal), torch.from_numpy(swapped_goals(goal, episode, bounds, task))


def goal_use(policy, pre, dataset_root: Path, windows: int, batch_size: int, seed: int,
             first_frames: int | None = None, after_subgoal: int | None = None) -> dict:
    from lerobot_mimicplay.datagen.dataset_io import SUBGOALS_COMPLETED
    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import GOAL_INDEX

    cfg = policy.config
    dataset, probe, task, bounds = open_swap_dataset(policy, dataset_root)
    transitions = None
    if after_subgoal is not None:
        if SUBGOALS_COMPLETED not in probe.meta.features:
            raise ValueError(f"{dataset_root} has no '{SUBGOALS_COMPLETED}' feature, which --after-subgoal reads: "
                             "use robot data from `mimicplay-generate robot-demos` or `prompts --sources robot`.")
        completed = np.asarray(probe.hf_dataset.with_format("numpy")[SUBGOALS_COMPLETED]).reshape(-1)
        transitions = subgoal_transitions(completed, bounds, episode_subgoal_counts(dataset_root))
    chosen = window_starts(bounds, windows, first_frames, transitions, after_subgoal)
    nll = {"own goal": [], "other task's goal": []}
    window_tasks: list[str] = []
    for batch, own_goals, other_goals in goal_pairs(policy, pre, dataset, bounds, task, chosen, batch_size, seed):
        window_tasks += [task[int(e)] for e in batch["episode_index"].reshape(-1)]
        for name, goals in (("own goal", own_goals), ("other task's goal", other_goals)):
            with torch.no_grad():
                per_window, _ = policy({**batch, GOAL_INDEX: goals}, reduction="none")
            nll[name] += per_window.tolist()
    own, other = np.asarray(nll["own goal"]), np.asarray(nll["other task's goal"])
    return {
        **gap_summary(own, other),
        "dataset": str(dataset_root), "episodes": len(bounds), "first_frames": first_frames,
        "after_subgoal": after_subgoal, "transitions": None if transitions is None else len(transitions),
        "by_task": {name: {**summary, "trained": name in policy.config.demo_lengths}
                    for name, summary in by_task(own, other, np.asarray(window_tasks)).items()},
    }


def gap_summary(own: np.ndarray, other: np.ndarray) -> dict:
    """Mean per-window NLL with the own and the swapped goal, their gap, and how often the swap is worse."""
    return {
        "windows": len(own), "nll_own_goal": float(own.mean()), "nll_other_task_goal": float(other.mean()),
        "nll_gap": float(other.mean() - own.mean()), "windows_worse_with_other_goal": float((other > own).mean()),
    }


def by_task(own: np.ndarray, other: np.ndarray, window_tasks: np.ndarray) -> dict[str, dict]:
    """`gap_summary` per task of the windows' own episodes: a held-out prompt set holds tasks the
    controller never trained on, whose gap says something else than a trained task's."""
    return {name: gap_summary(own[window_tasks == name], other[window_tasks == name]) for name in sorted(set(window_tasks))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", type=Path, required=True, help="a stage-2 pretrained_model folder")
    parser.add_argument("--dataset", type=Path, action="append", required=True, help="robot episodes of several tasks")
    parser.add_argument("--windows", type=int, default=240, help="windows per dataset, spread evenly")
    parser.add_argument("--first-frames", type=int, default=None,
                        help="only windows within the first N frames of each episode (where tasks start alike)")
    parser.add_argument("--after-subgoal", type=int, default=None,
                        help="only windows within the N frames after each subgoal but the last is completed")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    if args.first_frames is not None and args.after_subgoal is not None:
        parser.error("--first-frames and --after-subgoal choose the windows in two different ways: pass one.")
    torch.manual_seed(args.seed)
    policy, pre = load_controller(args.policy)
    results = {"policy": str(args.policy), "datasets": []}
    for root in args.dataset:
        r = goal_use(policy, pre, root, args.windows, args.batch_size, args.seed, args.first_frames, args.after_subgoal)
        results["datasets"].append(r)
        print(f"{root}: action NLL {r['nll_own_goal']:.2f} with the own goal, {r['nll_other_task_goal']:.2f} with "
              f"another task's (gap {r['nll_gap']:+.2f}; {100 * r['windows_worse_with_other_goal']:.0f}% of "
              f"{r['windows']} windows worse)")
        for name, t in r["by_task"].items():
            print(f"    {name} ({'trained' if t['trained'] else 'not trained'}): {t['nll_own_goal']:.2f} / "
                  f"{t['nll_other_task_goal']:.2f} (gap {t['nll_gap']:+.2f}; {t['windows']} windows)")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
