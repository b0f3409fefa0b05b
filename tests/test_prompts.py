"""Prompt datasets: a human and a robot prompt per task, tagged with the task strings."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lerobot_mimicplay.constants import (
    DATA_KIND_PROMPTS,
    MIMICPLAY_META_FILE,
    OBS_EFFECTOR_POSITION,
    OBS_IMAGE_LEFT,
    OBS_IMAGE_WRIST,
    ROBOT_ACTION,
)
from lerobot_mimicplay.datagen.human_dataset import DatasetSettingsError
from lerobot_mimicplay.datagen.prompts import PROMPT_SEED_BASE, PromptSettings, generate_prompts, prompt_seed


def test_prompt_seeds_are_disjoint_from_training_seeds():
    seeds = {prompt_seed(0, task, attempt) for task in range(6) for attempt in range(5)}
    assert len(seeds) == 30 and min(seeds) >= PROMPT_SEED_BASE
    assert prompt_seed(1, 0, 0) not in seeds


def _check_human_prompts(root, names):
    from lerobot.datasets import LeRobotDataset

    from lerobot_mimicplay.envs.tasks import get_task

    dataset = LeRobotDataset("local/prompts_human", root=root / "human")
    assert dataset.num_episodes == len(names)
    episodes = dataset.meta.episodes
    assert [list(t) for t in episodes["tasks"]] == [[get_task(name).description] for name in names]
    meta = json.loads((root / "human" / MIMICPLAY_META_FILE).read_text())
    assert meta["kind"] == DATA_KIND_PROMPTS and meta["prompt_source"] == "human"
    assert [r["task_name"] for r in meta["episodes"]] == list(names)
    for record in meta["episodes"]:
        assert len(record["completed_at_frame"]) == len(get_task(record["task_name"]).subgoals)
        assert record["completed_at_frame"] == sorted(record["completed_at_frame"])  # in order
        assert record["seed"] >= PROMPT_SEED_BASE
    # The effector moves through the task: it visits every subgoal's object, so its path is long.
    start, end = int(episodes["dataset_from_index"][0]), int(episodes["dataset_to_index"][0])
    path = np.stack([dataset[i][OBS_EFFECTOR_POSITION].numpy() for i in range(start, end)])
    assert np.linalg.norm(np.diff(path, axis=0), axis=1).sum() > 1.0
    return dataset


def test_human_prompts_for_trained_and_unseen_tasks_resume_and_refuse(tmp_path):
    settings = PromptSettings(tasks=("task_1", "unseen_hard"), image_size=(32, 32))
    results = generate_prompts(tmp_path, settings, sources=("human",), use_videos=False)
    assert [r["task"] for r in results] == ["task_1", "unseen_hard"] and not any(r.get("failed") for r in results)
    _check_human_prompts(tmp_path, ["task_1", "unseen_hard"])
    # A later run with more tasks appends only the missing one; other settings are refused.
    generate_prompts(tmp_path, PromptSettings(tasks=("task_1", "unseen_hard", "unseen_easy"), image_size=(32, 32)),
                     sources=("human",), use_videos=False)
    _check_human_prompts(tmp_path, ["task_1", "unseen_hard", "unseen_easy"])
    with pytest.raises(DatasetSettingsError, match="seed"):
        generate_prompts(tmp_path, PromptSettings(image_size=(32, 32), seed=3), sources=("human",), use_videos=False)


@pytest.mark.slow
def test_human_prompts_for_every_task(tmp_path):
    from lerobot_mimicplay.envs.tasks import TASK_NAMES

    results = generate_prompts(tmp_path, PromptSettings(image_size=(32, 32)), sources=("human",), use_videos=False)
    assert [r["task"] for r in results] == list(TASK_NAMES) and not any(r.get("failed") for r in results)
    _check_human_prompts(tmp_path, list(TASK_NAMES))


def test_robot_prompt_that_fails_is_not_kept(tmp_path):
    results = generate_prompts(tmp_path, PromptSettings(tasks=("task_2",), image_size=(32, 32), max_attempts=2,
                                                        max_robot_steps=15), sources=("robot",), use_videos=False)
    assert results == [{"task": "task_2", "source": "robot", "failed": True}]
    meta = json.loads((tmp_path / "robot" / MIMICPLAY_META_FILE).read_text())
    assert meta["episodes"] == [] and meta["prompt_source"] == "robot"


@pytest.mark.slow
def test_robot_prompt_is_an_expert_demo_of_the_task(tmp_path):
    from lerobot.datasets import LeRobotDataset

    from lerobot_mimicplay.envs.tasks import get_task

    results = generate_prompts(tmp_path, PromptSettings(tasks=("task_2",), image_size=(32, 32)), sources=("robot",),
                               use_videos=False)
    assert not results[0].get("failed") and results[0]["seed"] >= PROMPT_SEED_BASE
    dataset = LeRobotDataset("local/prompts_robot", root=tmp_path / "robot")
    assert dataset.num_episodes == 1
    item = dataset[0]
    assert item["task"] == get_task("task_2").description
    assert tuple(item[OBS_IMAGE_WRIST].shape) == (3, 32, 32) and tuple(item[OBS_IMAGE_LEFT].shape) == (3, 32, 32)
    assert tuple(item[ROBOT_ACTION].shape) == (7,)


def test_unknown_source_is_refused(tmp_path):
    with pytest.raises(ValueError, match="Unknown prompt sources"):
        generate_prompts(tmp_path, PromptSettings(), sources=("dog",))
    with pytest.raises(ValueError, match="Unknown kitchen task"):
        PromptSettings(tasks=("task_9",)).task_names()


def test_mimicplay_generate_prompts_command(console_script, tmp_path):
    import subprocess

    command = [console_script("mimicplay-generate"), "prompts", "--root", str(tmp_path), "--sources", "human",
               "--tasks", "unseen_hard", "--image-size", "32", "--images"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "human unseen_hard" in result.stdout
    meta = json.loads((tmp_path / "human" / MIMICPLAY_META_FILE).read_text())
    assert [r["task_name"] for r in meta["episodes"]] == ["unseen_hard"]
    bad = subprocess.run([*command[:6], "--tasks", "task_9"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "Unknown kitchen task" in bad.stderr
