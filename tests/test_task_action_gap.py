"""benchmarks/task_action_gap.py: what the task is worth to simple action models, held out by episode."""

from __future__ import annotations

import math

import numpy as np
import pytest
from policy_data import load_benchmark, make_robot_demos

gap = load_benchmark("task_action_gap")


def start_frames(task_offset: float, episodes_per_task: int = 6, frames: int = 10, seed: int = 0) -> dict:
    """Actions of 3 tasks whose means lie `task_offset` apart, unit-free noise 0.05, 2-D state."""
    rng = np.random.default_rng(seed)
    rows = []
    for task in range(3):
        for n in range(episodes_per_task):
            for frame in range(frames):
                rows.append((task, task * episodes_per_task + n, frame))
    task, episode, frame = (np.asarray(column) for column in zip(*rows))
    action = task_offset * task[:, None] * np.ones((1, 2)) + 0.05 * rng.standard_normal((len(task), 2))
    return {"action": action, "state": rng.standard_normal((len(task), 2)), "bin": frame // gap.BIN_FRAMES,
            "task": task, "episode": episode}


def held_out(data: dict, folds: int = 3) -> dict[str, float]:
    fold = gap.episode_folds(data, folds)
    nll = {"position": [], "mixture": [], "task": [], "state": [], "state + task": []}
    for k in range(folds):
        train = {key: value[fold != k] for key, value in data.items()}
        test = {key: value[fold == k] for key, value in data.items()}
        nll["position"] += list(gap.grouped_gaussian_nll(train, test, ("bin",)))
        nll["mixture"] += list(gap.task_mixture_nll(train, test))
        nll["task"] += list(gap.grouped_gaussian_nll(train, test, ("bin", "task")))
        nll["state"] += list(gap.linear_gaussian_nll(train, test, False, 2, 3))
        nll["state + task"] += list(gap.linear_gaussian_nll(train, test, True, 2, 3))
    return {name: float(np.mean(values)) for name, values in nll.items()}


def test_well_apart_tasks_are_worth_log_3_to_a_mixture_and_much_more_to_one_gaussian():
    nll = held_out(start_frames(task_offset=1.0))
    assert nll["mixture"] - nll["task"] == pytest.approx(math.log(3), abs=0.02)
    assert nll["position"] - nll["task"] > 5
    assert nll["state"] - nll["state + task"] > 5


def test_tasks_with_the_same_actions_are_worth_nothing():
    nll = held_out(start_frames(task_offset=0.0))
    # Held out, a per-task fit gains nothing and loses a little (fewer frames per fit).
    assert -0.3 < nll["position"] - nll["task"] < 0.02
    assert -0.3 < nll["mixture"] - nll["task"] < 0.02
    assert -0.3 < nll["state"] - nll["state + task"] < 0.02


def test_folds_deal_each_tasks_episodes_round_robin():
    fold = gap.episode_folds(start_frames(1.0, episodes_per_task=4, frames=1), 2)
    assert fold.tolist() == [0, 1, 0, 1] * 3


def test_the_script_reads_a_robot_dataset_and_refuses_one_episode_per_task(tmp_path):
    root = make_robot_demos(tmp_path / "demos", episodes=6)
    result = gap.task_action_gap(root, first_frames=10, folds=2)
    assert result["episodes"] == 6 and result["tasks"] == 3
    assert set(result["nll"]) == {"position", "position, task mixture", "position + task", "state", "state + task"}
    assert all(math.isfinite(value) for value in result["nll"].values())
    with pytest.raises(ValueError, match="each task needs at least two episodes"):
        gap.task_action_gap(make_robot_demos(tmp_path / "three", episodes=3), first_frames=10, folds=2)
