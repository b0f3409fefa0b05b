"""Video prompting at inference: the prompt-progress rule, prompt lookup by task, and the policy
using the right prompt frame per env and step."""

from __future__ import annotations

import json

import pytest
import torch
from policy_data import (  # noqa: F401  (fixtures)
    single_thread_torch,
    TINY_CONTROLLER,
    human_play_root,
    observation_from_window,
    planner_checkpoint,
    prompts_root,
    robot_demos_root,
    tiny_controller_policy,
    training_batch,
)

from lerobot_mimicplay.constants import OBS_EFFECTOR_POSITION, OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT
from lerobot_mimicplay.policies.mimicplay.prompting import (
    PromptLibrary,
    PromptProgress,
    UnknownTaskError,
    prompt_time_scale,
)


def _line(frames: int = 50) -> torch.Tensor:
    path = torch.zeros(frames, 3)
    path[:, 0] = torch.linspace(0.0, 1.0, frames)
    return path


def _progress(**kwargs) -> PromptProgress:
    path = kwargs.pop("path", _line())
    valid = kwargs.pop("valid", torch.ones(len(path), dtype=torch.bool))
    settings = {"goal_gap": 10, "search_window": 6, "max_wait": 2, **kwargs}
    return PromptProgress(path, valid, **settings)


def test_progress_jumps_to_the_nearest_frame_within_the_window():
    progress = _progress()
    path = _line()
    assert progress.next_goal(path[3]) == 3 + 10  # nearest in [0, 6) is frame 3
    assert progress.progress == 3
    assert progress.next_goal(path[40]) == 8 + 10  # far ahead: only up to the window's end (3 + 5)
    assert progress.progress == 8


def test_bounded_wait_then_forced_advance():
    progress = _progress(max_wait=2)
    start = _line()[0]
    goals = [progress.next_goal(start) for _ in range(7)]
    # no progress for 3 steps (> max_wait = 2) -> advance one frame, counter restarts
    assert goals == [10, 10, 11, 11, 11, 12, 12]


def test_invalid_prompt_frames_are_skipped():
    valid = torch.ones(50, dtype=torch.bool)
    valid[3] = False
    progress = _progress(valid=valid)
    progress.next_goal(_line()[3])
    assert progress.progress in (2, 4)


def test_goal_is_clamped_to_the_last_prompt_frame():
    progress = _progress(path=_line(12), goal_gap=10, search_window=20)
    assert progress.next_goal(_line(12)[11]) == 11


def test_fixed_rate_mode_is_the_papers_schedule():
    progress = _progress(mode="fixed_rate", goal_gap=4, path=_line(8))
    assert [progress.next_goal(torch.zeros(3)) for _ in range(6)] == [4, 5, 6, 7, 7, 7]


def test_library_finds_prompts_by_task_and_refuses_unknown_tasks(prompts_root):
    library = PromptLibrary(prompts_root, None, [OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT], OBS_EFFECTOR_POSITION)
    assert library.known_tasks() == ["task_1", "task_2", "task_3"]
    assert library.episode_for("task_2") == 1
    assert library.episode_for("  TASK_3 ") == 2  # case / whitespace-insensitive fallback
    with pytest.raises(UnknownTaskError) as error:
        library.episode_for("task_9")
    assert "task_9" in str(error.value) and "['task_1', 'task_2', 'task_3']" in str(error.value)
    path, valid = library.effector_path(1)
    assert path.shape == (len(library.frame_indices(1)), 3) and valid.all()


@pytest.fixture
def policy(robot_demos_root, planner_checkpoint, prompts_root):
    torch.manual_seed(0)
    return tiny_controller_policy(
        robot_demos_root, planner_path=str(planner_checkpoint), prompt_dataset_root=str(prompts_root)
    ).eval()


def test_each_env_follows_the_prompt_of_its_task_and_replans_every_step(policy, robot_demos_root, prompts_root, monkeypatch):
    batch = training_batch(policy, robot_demos_root, batch_size=2, seed=0)
    obs = observation_from_window(batch)
    obs["task"] = ["task_2", "task_1"]
    calls = []
    original_plan = policy.planner.plan

    def spy(current, goal, effector):
        calls.append(goal.clone())
        return original_plan(current, goal, effector)

    monkeypatch.setattr(policy.planner, "plan", spy)
    for _ in range(3):
        policy.select_action(obs)
    assert len(calls) == 3  # a fresh plan at every step
    assert policy.prompt_progress(0).episode == 1 and policy.prompt_progress(1).episode == 0

    library = PromptLibrary(prompts_root, None, [OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT], OBS_EFFECTOR_POSITION)
    for env, episode in ((0, 1), (1, 0)):
        goal_frame = policy.prompt_progress(env).history[-1]
        index = library.frame_indices(episode)[goal_frame : goal_frame + 1]
        images = {k: library.frames.images(k, index) for k in (OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT)}
        with torch.no_grad():
            expected = policy.planner.encode(images)[0]
        torch.testing.assert_close(calls[-1][env], expected, rtol=1e-4, atol=1e-4)


def test_a_camera_frame_of_another_size_is_refused_with_the_size_to_resize_to(policy, robot_demos_root):
    obs = observation_from_window(training_batch(policy, robot_demos_root, batch_size=1, seed=0))
    obs["task"] = ["task_1"]
    height, width = obs[OBS_IMAGE_LEFT].shape[-2:]
    policy.select_action(obs)  # the training size runs
    obs[OBS_IMAGE_LEFT] = torch.nn.functional.interpolate(obs[OBS_IMAGE_LEFT], size=(2 * height, 3 * width))
    with pytest.raises(ValueError, match=rf"'{OBS_IMAGE_LEFT}' is 3x{2 * height}x{3 * width}.*trained on 3x{height}x{width}.*"
                       rf"--env.observation_height={height} --env.observation_width={width}"):
        policy.select_action(obs)
    del obs[OBS_IMAGE_LEFT]
    with pytest.raises(ValueError, match=rf"needs the camera frame '{OBS_IMAGE_LEFT}'"):
        policy.select_action(obs)


def test_prompt_time_scale_matches_tasks_like_the_library():
    lengths = {"Open the Microwave": 300.0, "task_2": 600.0}
    assert prompt_time_scale(["open the  microwave"], 100, lengths) == pytest.approx(1 / 3)
    assert prompt_time_scale(["something else", "task_2"], 200, lengths) == pytest.approx(1 / 3)
    assert prompt_time_scale(["unknown"], 100, lengths) is None


def test_the_wait_before_a_forced_advance_follows_the_prompts_pace():
    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import scaled_max_wait

    assert scaled_max_wait(5, 1.0) == 5
    assert scaled_max_wait(5, 0.344) == 16  # the study's human prompts: one frame per 17 steps, not per 6
    assert scaled_max_wait(5, 2.0) == 2 and scaled_max_wait(0, 3.0) == 0  # slower prompts: shorter waits


def test_a_faster_prompt_gets_a_proportionally_shorter_gap(robot_demos_root, planner_checkpoint, prompts_root, tmp_path):
    torch.manual_seed(0)
    policy = tiny_controller_policy(
        robot_demos_root, planner_path=str(planner_checkpoint), prompt_dataset_root=str(prompts_root)
    ).eval()
    # Recorded from the training dataset when the policy is built (40-frame synthetic demos).
    assert policy.config.demo_lengths == {"task_1": 40.0, "task_2": 40.0, "task_3": 40.0}
    obs = observation_from_window(training_batch(policy, robot_demos_root, batch_size=1, seed=0))
    obs["task"] = ["task_1"]
    policy.select_action(obs)
    same_pace = policy.prompt_progress(0)
    assert same_pace.time_scale == 1.0 and same_pace.goal_gap == policy.config.prompt_goal_gap

    policy.config.demo_lengths = {"task_1": 80.0}  # demos twice as long as the 40-frame prompt
    policy.reset()
    policy.select_action(obs)
    faster = policy.prompt_progress(0)
    assert faster.time_scale == 0.5
    assert faster.goal_gap == round(policy.config.prompt_goal_gap * 0.5)
    assert faster.search_window == max(1, round(policy.config.prompt_search_window * 0.5))
    # A stalled robot's goal is pushed on one prompt frame per max_wait + 1 steps: twice as long a
    # wait in a prompt twice as fast keeps that push at the same pace in task time.
    assert faster.max_wait == 2 * (policy.config.prompt_max_wait + 1) - 1
    assert same_pace.max_wait == policy.config.prompt_max_wait

    obs["task"] = ["task_2"]  # a task the demos lack: the library's pace on the tasks they have stands in
    policy.config.demo_lengths = {"task_1": 80.0, "task_3": 40.0}  # its task_1 and task_3 prompts: x0.5, x1
    policy.reset()
    policy.select_action(obs)
    assert policy.prompt_progress(0).time_scale == 0.75  # their mean
    policy.config.demo_lengths = {"no such task": 80.0}  # no pace to borrow: unscaled
    policy.reset()
    policy.select_action(obs)
    assert policy.prompt_progress(0).time_scale == 1.0
    policy.config.demo_lengths = {"task_1": 80.0}
    obs["task"] = ["task_1"]

    policy.config.prompt_time_scaling = False
    policy.reset()
    policy.select_action(obs)
    assert policy.prompt_progress(0).goal_gap == policy.config.prompt_goal_gap

    policy.config.prompt_time_scaling = True
    policy.save_pretrained(tmp_path / "saved")
    saved = json.loads((tmp_path / "saved" / "config.json").read_text())
    assert saved["demo_lengths"] == {"task_1": 80.0} and saved["prompt_time_scaling"] is True


def test_prompts_can_be_encoded_before_the_episode(policy, robot_demos_root):
    policy.prepare_prompts(["task_1", "task_3"])
    assert set(policy._prompt_banks) == {0, 2}
    bank = policy._prompt_banks[2]
    assert bank.shape[1:] == (2, policy.view_feature_dim)
    batch = training_batch(policy, robot_demos_root, batch_size=1, seed=0)
    obs = observation_from_window(batch)
    obs["task"] = ["task_3"]
    policy.select_action(obs)
    assert policy._prompt_banks[2] is bank  # reused, not recomputed
    with pytest.raises(UnknownTaskError):
        policy.prepare_prompts(["task_9"])


def test_reset_clears_the_prompt_state(policy, robot_demos_root):
    batch = training_batch(policy, robot_demos_root, batch_size=1, seed=0)
    obs = observation_from_window(batch)
    for _ in range(4):
        policy.select_action(obs)
    assert policy.prompt_progress(0).steps == 4 and policy._history is not None
    policy.reset()
    assert policy.prompt_progress(0) is None and policy._history is None
    policy.select_action(obs)
    assert policy.prompt_progress(0).steps == 1


def test_unknown_task_and_missing_prompt_dataset_are_clear_errors(policy, robot_demos_root, planner_checkpoint):
    batch = training_batch(policy, robot_demos_root, batch_size=1, seed=0)
    obs = observation_from_window(batch)
    obs["task"] = ["make coffee"]
    with pytest.raises(UnknownTaskError, match="Known tasks"):
        policy.select_action(obs)
    del obs["task"]
    with pytest.raises(ValueError, match="task string"):
        policy.select_action(obs)
    no_prompts = tiny_controller_policy(robot_demos_root, planner_path=str(planner_checkpoint)).eval()
    with pytest.raises(ValueError, match="prompt_dataset_root"):
        no_prompts.select_action(observation_from_window(batch))


def test_human_video_prompt(robot_demos_root, planner_checkpoint, human_play_root):
    """A human-play video (no wrist camera, no robot state) works as a prompt."""
    torch.manual_seed(0)
    policy = tiny_controller_policy(
        robot_demos_root, planner_path=str(planner_checkpoint), prompt_dataset_root=str(human_play_root)
    ).eval()
    batch = training_batch(policy, robot_demos_root, batch_size=1, seed=0)
    goals = []
    original_plan = policy.planner.plan

    def spy(current, goal, effector):
        goals.append(goal.clone())
        return original_plan(current, goal, effector)

    policy.planner.plan = spy
    action = policy.select_action(observation_from_window(batch))
    assert action.shape == (1, 7) and torch.isfinite(action).all()
    # The goal the planner got is the human video's frame that the prompt progress points at.
    progress = policy.prompt_progress(0)
    library = PromptLibrary(human_play_root, None, [OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT], OBS_EFFECTOR_POSITION)
    assert 0 <= progress.episode < library.frames.meta.total_episodes
    index = library.frame_indices(progress.episode)[progress.history[-1] : progress.history[-1] + 1]
    with torch.no_grad():
        expected = policy.planner.encode({k: library.frames.images(k, index) for k in (OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT)})
    torch.testing.assert_close(goals[-1][0], expected[0], rtol=1e-4, atol=1e-4)


def test_lerobot_eval_runs_a_kitchen_episode_with_a_prompt(tmp_path, console_script, human_play_root):
    """lerobot-eval drives a stage-2 policy in the sim kitchen on two tasks, picking each prompt by
    the env's task string; a prompt dataset without one of the tasks makes it fail loudly."""
    import json
    import os
    import subprocess
    from pathlib import Path

    from policy_data import SyntheticSpec, make_dataset, tiny_planner_policy

    from lerobot_mimicplay.constants import DATA_KIND_PROMPTS, DATA_KIND_ROBOT_DEMOS
    from lerobot_mimicplay.envs.tasks import get_task

    strings = tuple(get_task(name).description or name for name in ("task_1", "task_2"))
    spec = SyntheticSpec(episodes=2, frames_per_episode=30, tasks=strings)
    demos = make_dataset(tmp_path / "demos", DATA_KIND_ROBOT_DEMOS, spec)
    prompts = make_dataset(tmp_path / "prompts", DATA_KIND_PROMPTS, spec)
    # Prompts for task_1 only: the task_2 episodes must fail, naming the task and the known ones.
    only_first = make_dataset(
        tmp_path / "only_first", DATA_KIND_PROMPTS, SyntheticSpec(episodes=1, frames_per_episode=30, tasks=strings[:1])
    )
    torch.manual_seed(0)
    planner = tmp_path / "planner"
    tiny_planner_policy(human_play_root).save_pretrained(planner)
    # A stage-2 checkpoint folder as lerobot-train writes it (weights + config + processors).
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors

    checkpoint = tmp_path / "controller" / "pretrained_model"
    policy = tiny_controller_policy(demos, planner_path=str(planner), prompt_dataset_root=str(prompts))
    policy.save_pretrained(checkpoint)
    stats = LeRobotDatasetMetadata("local/demos", root=demos).stats
    for pipeline in make_pre_post_processors(policy.config, dataset_stats=stats):
        pipeline.save_pretrained(checkpoint)
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}  # tiny models: see single_thread_torch

    def evaluate(prompt_root, out):
        return subprocess.run(
            [console_script("lerobot-eval"), f"--policy.path={checkpoint}", f"--policy.prompt_dataset_root={prompt_root}",
             "--env.type=mimicplay_kitchen", "--env.task=task_1,task_2", "--env.episode_length=6",
             "--env.observation_height=32", "--env.observation_width=32", "--eval.n_episodes=1",
             "--eval.batch_size=1", "--policy.device=cpu", f"--output_dir={out}"],
            capture_output=True, text=True, env=env, timeout=300,
        )

    ok = evaluate(prompts, tmp_path / "eval")
    assert ok.returncode == 0, ok.stderr[-3000:]
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2 and len(info["per_task"]) == 2
    assert all(Path(p).is_file() for p in info["overall"]["video_paths"])
    wrong = evaluate(only_first, tmp_path / "eval_wrong")
    log = wrong.stdout + wrong.stderr
    assert wrong.returncode != 0 and "Known tasks" in log and strings[1] in log
