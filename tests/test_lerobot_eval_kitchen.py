"""End to end with LeRobot's own console scripts: generated demos -> `lerobot-train` (ACT) -> `lerobot-eval`
on `mimicplay_kitchen`, which reports success per task and writes a video per task."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from lerobot_mimicplay.envs.tasks import TASK_NAMES, task_index

IMAGE_SIZE = 48  # small images keep ACT's ResNet cheap; the env renders at this size for eval


def _run(command: list[str], cwd: Path, timeout: int) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    result = subprocess.run(command, cwd=cwd, capture_output=True, text=True, env=env, timeout=timeout)
    assert result.returncode == 0, f"{command[0]} failed:\n{result.stdout[-2000:]}\n{result.stderr[-4000:]}"
    return result


@pytest.fixture(scope="module")
def trained_act(tmp_path_factory, console_script_path):
    work = tmp_path_factory.mktemp("eval_kitchen")
    _run(
        [console_script_path("mimicplay-generate"), "robot-demos", "--root", "demos", "--tasks", "task_2",
         "--episodes-per-task", "1", "--image-size", str(IMAGE_SIZE), "--no-progress"],
        work, timeout=300,
    )
    _run(
        [console_script_path("lerobot-train"), "--policy.type=act", "--dataset.repo_id=local/demos",
         "--dataset.root=demos", "--policy.pretrained_backbone_weights=null", "--policy.push_to_hub=false",
         "--policy.device=cpu", "--policy.dim_model=32", "--policy.dim_feedforward=64", "--policy.n_heads=2",
         "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1", "--policy.use_vae=false",
         "--policy.chunk_size=10", "--policy.n_action_steps=10", "--steps=2", "--batch_size=2", "--num_workers=0",
         "--save_freq=2", "--env_eval_freq=0", "--wandb.enable=false", "--output_dir=train"],
        work, timeout=400,
    )
    checkpoint = work / "train" / "checkpoints" / "last" / "pretrained_model"
    assert (checkpoint / "model.safetensors").is_file()
    return work, checkpoint


@pytest.fixture(scope="module")
def console_script_path():
    import sys

    def find(name: str) -> str:
        path = Path(sys.executable).parent / name
        assert path.exists(), f"console script {name} is not installed beside {sys.executable}"
        return str(path)

    return find


def test_lerobot_eval_reports_success_per_task_and_writes_videos(trained_act, console_script_path):
    work, checkpoint = trained_act
    tasks = ("task_1", "task_2", "task_3")
    _run(
        [console_script_path("lerobot-eval"), f"--policy.path={checkpoint}", "--env.type=mimicplay_kitchen",
         f"--env.task={','.join(tasks)}", "--env.episode_length=6", f"--env.observation_height={IMAGE_SIZE}",
         f"--env.observation_width={IMAGE_SIZE}", "--env.episode_log_dir=episodes", "--eval.n_episodes=1",
         "--eval.batch_size=1", "--policy.device=cpu", "--output_dir=eval"],
        work, timeout=400,
    )
    info = json.loads((work / "eval" / "eval_info.json").read_text())
    per_task = {entry["task_id"]: entry["metrics"] for entry in info["per_task"]}
    assert sorted(per_task) == sorted(task_index(t) for t in tasks)
    for task in tasks:
        metrics = per_task[task_index(task)]
        assert metrics["successes"] == [False]  # 6 steps of a 2-step ACT: no task can be finished
        (video,) = metrics["video_paths"]
        video = work / video
        assert video.is_file() and video.stat().st_size > 1000
    assert info["overall"]["n_episodes"] == 3
    # The env's episode log carries what eval_info.json lacks: per-episode subgoal progress.
    records = [json.loads(line) for log in (work / "episodes").glob("*.jsonl") for line in log.read_text().splitlines()]
    assert sorted(r["task"] for r in records) == sorted(tasks)
    assert all(r["steps"] == 6 and r["num_completed_subgoals"] == 0 for r in records)
    assert {TASK_NAMES[i] for i in per_task} == set(tasks)


def test_two_async_envs_log_each_episode_once(trained_act, console_script_path):
    """The study evaluates with two envs in subprocesses: every episode is logged exactly once, by
    its own process, with distinct held-out seeds."""
    work, checkpoint = trained_act
    _run(
        [console_script_path("lerobot-eval"), f"--policy.path={checkpoint}", "--env.type=mimicplay_kitchen",
         "--env.task=task_2", "--env.episode_length=5", f"--env.observation_height={IMAGE_SIZE}",
         f"--env.observation_width={IMAGE_SIZE}", "--env.episode_log_dir=episodes_async", "--eval.n_episodes=4",
         "--eval.batch_size=2", "--eval.use_async_envs=true", "--policy.device=cpu", "--output_dir=eval_async"],
        work, timeout=400,
    )
    info = json.loads((work / "eval_async" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 4
    logs = sorted((work / "episodes_async").glob("*.jsonl"))
    assert len(logs) == 2  # one file per env process
    records = [json.loads(line) for log in logs for line in log.read_text().splitlines()]
    assert len(records) == 4 and all(r["task"] == "task_2" and r["steps"] == 5 for r in records)
    assert len({r["seed"] for r in records}) == 4


def test_diffusion_study_recipe_trains_and_evaluates_on_the_kitchen(tmp_path, console_script_path):
    """The study's `diffusion_cpu` recipe (one observation step, 76-px crops of 84-px images, DDIM)
    goes through `lerobot-train --config_path` and `lerobot-eval` on generated demos, as the runner
    calls them; only steps and sizes are cut."""
    recipe = Path(__file__).resolve().parents[1] / "configs" / "policy" / "diffusion_cpu.json"
    _run(
        [console_script_path("mimicplay-generate"), "robot-demos", "--root", "demos", "--tasks", "task_2",
         "--episodes-per-task", "1", "--image-size", "84", "--no-progress"],
        tmp_path, timeout=300,
    )
    _run(
        [console_script_path("lerobot-train"), f"--config_path={recipe}", "--dataset.repo_id=local/demos",
         "--dataset.root=demos", "--policy.down_dims=[16,32,64]", "--steps=2", "--batch_size=2", "--num_workers=0",
         "--save_freq=2", "--output_dir=train"],
        tmp_path, timeout=400,
    )
    checkpoint = tmp_path / "train" / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((checkpoint / "config.json").read_text())
    policy = json.loads(recipe.read_text())["policy"]
    assert config["type"] == "diffusion" and config["crop_shape"] == [76, 76]
    assert config["n_obs_steps"] == policy["n_obs_steps"] and config["use_amp"] == policy["use_amp"]
    _run(
        [console_script_path("lerobot-eval"), f"--policy.path={checkpoint}", "--env.type=mimicplay_kitchen",
         "--env.task=task_2", "--env.episode_length=10", "--env.observation_height=84",
         "--env.observation_width=84", "--env.episode_log_dir=episodes", "--eval.n_episodes=1",
         "--eval.batch_size=1", "--policy.device=cpu", "--output_dir=eval"],
        tmp_path, timeout=400,
    )
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
    (record,) = [json.loads(line) for log in (tmp_path / "episodes").glob("*.jsonl") for line in log.read_text().splitlines()]
    assert record["task"] == "task_2" and record["steps"] == 10
