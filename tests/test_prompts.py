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


def test_human_prompts_for_every_task_including_unseen(tmp_path):
    from lerobot.datasets import LeRobotDataset

    from lerobot_mimicplay.envs.tasks import TASK_NAMES, UNSEEN_TASKS, get_task

    settings = PromptSettings(image_size=(32, 32))
    results = generate_prompts(tmp_path, settings, sources=("human",), use_videos=False)
    assert [r["task"] for r in results] == list(TASK_NAMES) and not any(r.get("failed") for r in results)
    dataset = LeRobotDataset("local/prompts_human", root=tmp_path / "human")
    assert dataset.num_episodes == len(TASK_NAMES)
    episodes = dataset.meta.episodes
    tasks = [list(t) for t in episodes["tasks"]]
    assert tasks == [[get_task(name).description] for name in TASK_NAMES]
    meta = json.loads((tmp_path / "human" / MIMICPLAY_META_FILE).read_text())
    assert meta["kind"] == DATA_KIND_PROMPTS and meta["prompt_source"] == "human"
    assert {r["task_name"] for r in meta["episodes"]} >= set(UNSEEN_TASKS)
    for record in meta["episodes"]:
        assert len(record["completed_at_frame"]) == len(get_task(record["task_name"]).subgoals)
        assert record["completed_at_frame"] == sorted(record["completed_at_frame"])  # in order
    # The effector moves through the task: it visits every subgoal's object, so its path is long.
    start, end = int(episodes["dataset_from_index"][0]), int(episodes["dataset_to_index"][0])
    path = np.stack([dataset[i][OBS_EFFECTOR_POSITION].numpy() for i in range(start, end)])
    assert np.linalg.norm(np.diff(path, axis=0), axis=1).sum() > 1.0

    # Rerun: everything present, nothing added; other settings: refused.
    generate_prompts(tmp_path, settings, sources=("human",), use_videos=False)
    assert LeRobotDataset("local/prompts_human", root=tmp_path / "human").num_episodes == len(TASK_NAMES)
    with pytest.raises(DatasetSettingsError, match="seed"):
        generate_prompts(tmp_path, PromptSettings(image_size=(32, 32), seed=3), sources=("human",), use_videos=False)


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
