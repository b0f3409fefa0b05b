"""Open-loop replay (evaluation/replay.py): select_action against forward on a recorded episode."""

from __future__ import annotations

import json

import pytest
import torch
from policy_data import (  # noqa: F401  (fixtures)
    single_thread_torch,
    human_play_root,
    load_benchmark,
    planner_checkpoint,
    robot_demos_root,
    saved_controller_checkpoint,
    tiny_controller_policy,
)

from lerobot_mimicplay.evaluation.replay import episode_bounds, replay_episode
from lerobot_mimicplay.policies.common.gmm import mixture_most_likely_mean
from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import GOAL_INDEX


def replay_setup(policy, root):
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.policies.factory import make_pre_post_processors

    meta = LeRobotDataset("local/robot_demos", root=root).meta
    dataset = LeRobotDataset(
        "local/robot_demos", root=root, delta_timestamps=resolve_delta_timestamps(policy.config, meta)
    )
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    return pre, dataset


def controller(robot_demos_root, planner_checkpoint, **overrides):
    torch.manual_seed(0)
    # float32 "fused" everywhere: "auto" would pick bf16 on AMX/AVX512-BF16 CPUs and CUDA, whose rounding
    # is far above these tolerances.
    return tiny_controller_policy(
        robot_demos_root,
        planner_path=str(planner_checkpoint),
        prompt_dataset_root=str(robot_demos_root),
        inference_acceleration="fused",
        **overrides,
    )


def test_select_action_gives_forwards_action_on_a_recorded_episode(robot_demos_root, planner_checkpoint):
    # A goal gap past every episode's end: the goal is the prompt's last frame at every step, so
    # forward's one goal per window is exactly what select_action's tokens saw.
    policy = controller(robot_demos_root, planner_checkpoint, prompt_mode="fixed_rate", prompt_goal_gap=10_000)
    pre, dataset = replay_setup(policy, robot_demos_root)
    replay = replay_episode(policy, pre, dataset, episode=1, batch_size=7)  # windows across chunk borders
    start, end = episode_bounds(dataset, 1)
    summary = replay.summary()
    assert summary["frames"] == end - start
    assert summary["goals_distinct"] == 1 and summary["goal_first"] == end - 1  # its own last frame
    torch.testing.assert_close(replay.select_action, replay.forward, rtol=1e-4, atol=1e-4)
    assert summary["select_action_vs_recorded_mean_abs"] > 0  # untrained: far from the demo

    # The comparison can fail: another goal (another task's last frame) moves forward's actions.
    other_end = episode_bounds(dataset, 2)[1] - 1
    policy.attach_dataset(dataset.root)
    batch = pre(torch.utils.data.default_collate([dataset[i] for i in range(start, start + 8)]))
    with torch.no_grad():
        params, _ = policy.window_mixture({**batch, GOAL_INDEX: torch.full((8,), other_end)})
    moved = mixture_most_likely_mean(params)[:, -1]
    assert (moved - replay.forward[:8]).abs().max() > 1e-3


def test_progress_prompting_moves_the_goal_along_the_replayed_episode(robot_demos_root, planner_checkpoint):
    policy = controller(robot_demos_root, planner_checkpoint)  # progress mode, gap 5, the tiny defaults
    pre, dataset = replay_setup(policy, robot_demos_root)
    replay = replay_episode(policy, pre, dataset, episode=0, batch_size=16)
    start, end = episode_bounds(dataset, 0)
    goals = replay.goal_index
    assert bool((goals[1:] >= goals[:-1]).all()) and start < int(goals[0]) and int(goals[-1]) == end - 1
    assert replay.summary()["goals_distinct"] > 1
    # The steps whose last T tokens all had the same goal agree exactly; the others carry older goals.
    t = policy.config.context_length
    same = torch.tensor([bool((goals[max(0, i - t + 1) : i + 1] == goals[i]).all()) for i in range(len(goals))])
    assert same[t:].sum() >= 3  # beyond the padded start: the last steps, where the goal is clamped
    torch.testing.assert_close(replay.select_action[same], replay.forward[same], rtol=1e-4, atol=1e-4)


def jumping_goal(self, effector):
    """A prompt whose goal jumps between its first and last frame every step (PromptProgress.next_goal)."""
    goal = 0 if self.steps % 2 else self.length - 1
    self.steps += 1
    self.history.append(goal)
    return goal


@pytest.mark.parametrize("conditioning_to_head", [False, True])
@pytest.mark.parametrize("history_goal", ["per_step", "current"])
def test_history_goal_current_gives_every_token_this_steps_goal_as_training_does(
    robot_demos_root, planner_checkpoint, monkeypatch, history_goal, conditioning_to_head
):
    from lerobot_mimicplay.policies.mimicplay.prompting import PromptProgress

    monkeypatch.setattr(PromptProgress, "next_goal", jumping_goal)
    policy = controller(
        robot_demos_root, planner_checkpoint, history_goal=history_goal, conditioning_to_head=conditioning_to_head
    )
    pre, dataset = replay_setup(policy, robot_demos_root)
    replay = replay_episode(policy, pre, dataset, episode=0, batch_size=16)
    assert replay.summary()["goals_distinct"] == 2
    gap = (replay.select_action - replay.forward).abs()
    # Measured here: 9e-8 with "current", 3e-4 with "per_step" (a tiny untrained model reads its goal little).
    if history_goal == "current":  # forward's one goal per window is what every token saw
        assert gap.max() < 1e-6
    else:  # the tokens of earlier steps kept the other goal
        assert gap[1:].max() > 3e-5


def test_replay_refuses_a_prompt_dataset_it_cannot_index(robot_demos_root, planner_checkpoint, human_play_root):
    policy = controller(robot_demos_root, planner_checkpoint)
    pre, dataset = replay_setup(policy, robot_demos_root)
    policy.config.prompt_dataset_root = str(human_play_root)
    with pytest.raises(ValueError, match="replayed dataset as the prompt dataset"):
        replay_episode(policy, pre, dataset, episode=0)
    policy.config.prompt_dataset_root = str(robot_demos_root)
    policy.config.action_selection = "sample"
    with pytest.raises(ValueError, match="action_selection='mode'"):
        replay_episode(policy, pre, dataset, episode=0)


def test_parity_benchmark_replays_a_checkpoint_in_both_modes(robot_demos_root, planner_checkpoint, tmp_path):
    folder = saved_controller_checkpoint(robot_demos_root, planner_checkpoint, tmp_path / "pretrained_model")
    script = load_benchmark("inference_parity")
    out = tmp_path / "parity.json"
    results = script.main(["--policy", str(folder), "--dataset", str(robot_demos_root), "--max-frames", "12",
                           "--batch-size", "5", "--acceleration", "fused", "--json", str(out)])
    assert results == json.loads(out.read_text())
    fixed, progress, current = (results["modes"][m]["episodes"] for m in script.MODES)
    assert [r["episode"] for r in fixed] == [0, 1, 2] and all(r["frames"] == 12 for r in fixed)
    assert all(r["goals_distinct"] == 1 and r["parity_max_abs"] < 1e-4 for r in fixed)
    assert all(r["goals_distinct"] > 1 for r in progress)  # the goal moves with the replayed effector
    assert results["modes"]["progress_current_goal"]["history_goal"] == "current"
    assert all(results["modes"][m]["inference"] == "fused" for m in script.MODES)
    assert all(r["parity_max_abs"] < 1e-4 for r in current)
    with pytest.raises(SystemExit):
        script.main(["--policy", str(folder), "--dataset", str(robot_demos_root), "--modes", "open_loop"])
