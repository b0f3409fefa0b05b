"""The robot-demo generator: real LeRobotDatasets with calibration, resumable, refusing other settings."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lerobot_mimicplay.envs.kitchen_env import MimicPlayKitchenEnv  # first: picks the headless GL backend

from lerobot_mimicplay.constants import (  # noqa: E402
    DATA_KIND_ROBOT_DEMOS,
    OBS_EFFECTOR_POSITION,
    OBS_EFFECTOR_VALID,
    OBS_IMAGE_LEFT,
    OBS_IMAGE_RIGHT,
    OBS_IMAGE_WRIST,
    OBS_ROBOT_STATE,
    ROBOT_ACTION,
)
from lerobot_mimicplay.datagen import robot_demos  # noqa: E402
from lerobot_mimicplay.datagen.dataset_io import (  # noqa: E402
    SUBGOALS_COMPLETED,
    load_dataset_calibration,
    load_mimicplay_meta,
)
from lerobot_mimicplay.datagen.robot_demos import (  # noqa: E402
    GenerationError,
    RobotDemoSettings,
    attempt_seed,
    generate_robot_demos,
    plan_jobs,
    staging_dir,
)
from lerobot_mimicplay.envs.tasks import TASKS  # noqa: E402
from lerobot_mimicplay.scripts.generate import main as generate_main  # noqa: E402


def _load(root: Path):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset(f"local/{root.name}", root=root)


# --- the real thing: expert in the sim, videos, calibration ----------------------------------------


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos") / "robot_demos"
    settings = RobotDemoSettings(tasks=("task_2",), episodes_per_task=1, seed=0, image_size=48)
    summary = generate_robot_demos(root, settings, progress=False)
    return root, settings, summary


def test_generated_dataset_loads_with_the_contract_features_and_task_string(tiny_dataset):
    root, settings, summary = tiny_dataset
    assert summary["episodes"] == 1 and summary["new_episodes"] == 1 and not staging_dir(root).exists()
    dataset = _load(root)
    assert dataset.meta.total_episodes == 1
    for key in (OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT, OBS_IMAGE_WRIST):
        assert dataset.meta.features[key]["dtype"] == "video"
        assert tuple(dataset.meta.features[key]["shape"]) == (48, 48, 3)
    frame = dataset[10]
    assert tuple(frame[OBS_IMAGE_WRIST].shape) == (3, 48, 48)
    assert frame["task"] == TASKS["task_2"].description
    np.testing.assert_allclose(frame[OBS_EFFECTOR_POSITION], frame[OBS_ROBOT_STATE][:3])
    assert float(frame[OBS_EFFECTOR_VALID]) == 1.0
    actions = np.asarray(dataset.hf_dataset[ROBOT_ACTION])
    assert actions.shape[1] == 7 and np.all(np.abs(actions) <= 1.0) and actions[:, :3].std() > 0.05


def test_dataset_records_subgoals_per_episode_and_per_frame(tiny_dataset):
    root, _, _ = tiny_dataset
    meta = load_mimicplay_meta(root, kind=DATA_KIND_ROBOT_DEMOS)
    (record,) = meta["episodes"]
    assert record["completed_subgoals"] == list(TASKS["task_2"].subgoals)
    assert record["episode_index"] == 0 and record["attempt"] >= 0
    dataset = _load(root)
    progress = np.asarray(dataset.hf_dataset[SUBGOALS_COMPLETED]).reshape(-1)
    assert len(progress) == record["frames"]
    assert progress[0] == 0 and np.all(np.diff(progress) >= 0) and progress[-1] == 2
    # The frame whose action completed subgoal i is the last one showing i subgoals done.
    for i, frame_index in enumerate(record["completed_at_frame"][:-1]):
        assert progress[frame_index] == i and progress[frame_index + 1] == i + 1


def test_dataset_carries_the_env_calibration_at_its_image_size(tiny_dataset):
    root, _, _ = tiny_dataset
    calibration = load_dataset_calibration(root)
    env = MimicPlayKitchenEnv("task_2", observation_height=48, observation_width=48, obs_type="agent_pos")
    try:
        assert calibration.equals(env.stereo_calibration())
    finally:
        env.close()
    assert calibration.left.width == 48 and calibration.baseline_m() > 1.0


def test_rerunning_a_finished_dataset_does_nothing_and_other_settings_are_refused(tiny_dataset, capsys):
    root, _, _ = tiny_dataset
    before = sorted(p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file())
    args = ["robot-demos", "--root", str(root), "--tasks", "task_2", "--episodes-per-task", "1", "--image-size", "48",
            "--no-progress"]
    assert generate_main(args) == 0
    assert "already complete" in capsys.readouterr().out
    assert sorted(p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()) == before
    assert generate_main([*args[:-1], "--seed", "5", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "other settings" in err and "seed" in err


# --- resuming, refusals and ordering, with a fast stand-in for the expert ----------------------------


class FakeExpert:
    """Replaces `record_episode`: a few synthetic frames, no simulation; can interrupt the run."""

    def __init__(self, interrupt_at: int | None = None) -> None:
        self.calls: list[str] = []
        self.interrupt_at = interrupt_at

    def __call__(self, env, job, settings):
        if self.interrupt_at is not None and len(self.calls) == self.interrupt_at:
            raise KeyboardInterrupt
        self.calls.append(job.name)
        rng = np.random.default_rng(attempt_seed(settings.seed, job.task, job.index, 0))
        size = settings.image_size
        frames = []
        for t in range(4):
            obs = {
                "pixels": {c: rng.integers(0, 255, (size, size, 3), dtype=np.uint8) for c in ("left", "right", "wrist")},
                "agent_pos": rng.normal(size=8).astype(np.float32),
                "effector_position": rng.normal(size=3).astype(np.float32),
                "effector_valid": np.ones(1, np.float32),
            }
            frames.append(robot_demos._frame(obs, np.full(7, 0.1 * job.index), min(t, 2), TASKS[job.task].description))
        record = {"task_name": job.task, "task": TASKS[job.task].description, "job": job.name, "seed": 0, "attempt": 0,
                  "frames": 4, "completed_subgoals": list(TASKS[job.task].subgoals), "completed_at_frame": [0, 1, 3]}
        return frames, record


FAST = RobotDemoSettings(tasks=("task_2", "task_1"), episodes_per_task=2, seed=3, image_size=16, use_videos=False)


def test_an_interrupted_run_keeps_its_episodes_and_resumes(tmp_path, monkeypatch):
    root = tmp_path / "demos"
    interrupted = FakeExpert(interrupt_at=2)
    monkeypatch.setattr(robot_demos, "record_episode", interrupted)
    with pytest.raises(KeyboardInterrupt):
        generate_robot_demos(root, FAST, progress=False)
    assert not root.exists()
    finished = sorted(p.parent.name for p in (staging_dir(root) / "shards").glob("*/record.json"))
    assert finished == ["task_2-0000", "task_2-0001"]

    resumed = FakeExpert()
    monkeypatch.setattr(robot_demos, "record_episode", resumed)
    summary = generate_robot_demos(root, FAST, progress=False)
    assert resumed.calls == ["task_1-0000", "task_1-0001"]  # only what was missing
    assert summary["new_episodes"] == 2 and not staging_dir(root).exists()
    dataset = _load(root)
    assert dataset.meta.total_episodes == 4
    meta = load_mimicplay_meta(root)
    assert [e["job"] for e in meta["episodes"]] == [job.name for job in plan_jobs(FAST)]
    assert [e["episode_index"] for e in meta["episodes"]] == [0, 1, 2, 3]
    # Episode i of the dataset is job i (task order, then index), whatever order they were made in.
    first_action = [float(np.asarray(dataset.hf_dataset[ROBOT_ACTION])[dataset.meta.episodes["dataset_from_index"][i]][0])
                    for i in range(4)]
    np.testing.assert_allclose(first_action, [0.0, 0.1, 0.0, 0.1], atol=1e-6)


def test_a_shard_cache_lets_a_bigger_dataset_reuse_the_episodes_of_a_smaller_one(tmp_path, monkeypatch):
    cache = tmp_path / "shard_cache"
    first = FakeExpert()
    monkeypatch.setattr(robot_demos, "record_episode", first)
    small = generate_robot_demos(tmp_path / "small", FAST, progress=False, shard_cache=cache)
    assert small["reused_episodes"] == 0 and len(first.calls) == 4
    bigger = RobotDemoSettings(tasks=FAST.tasks, episodes_per_task=3, seed=FAST.seed, image_size=16, use_videos=False)
    second = FakeExpert()
    monkeypatch.setattr(robot_demos, "record_episode", second)
    summary = generate_robot_demos(tmp_path / "big", bigger, progress=False, shard_cache=cache)
    assert second.calls == ["task_2-0002", "task_1-0002"]  # only the episodes the small set lacks
    assert summary["reused_episodes"] == 4 and summary["new_episodes"] == 2
    # Same content as generating the big set from scratch.
    monkeypatch.setattr(robot_demos, "record_episode", FakeExpert())
    generate_robot_demos(tmp_path / "scratch", bigger, progress=False)
    big, scratch = _load(tmp_path / "big"), _load(tmp_path / "scratch")
    np.testing.assert_array_equal(np.asarray(big.hf_dataset[ROBOT_ACTION]), np.asarray(scratch.hf_dataset[ROBOT_ACTION]))
    assert [e["job"] for e in load_mimicplay_meta(tmp_path / "big")["episodes"]] == [j.name for j in plan_jobs(bigger)]
    # A cache made with other content settings is refused, naming the difference.
    other = RobotDemoSettings(tasks=FAST.tasks, episodes_per_task=2, seed=FAST.seed + 1, image_size=16, use_videos=False)
    with pytest.raises(GenerationError, match="seed"):
        generate_robot_demos(tmp_path / "other", other, progress=False, shard_cache=cache)


def test_an_unfinished_run_with_other_settings_is_refused(tmp_path, monkeypatch):
    root = tmp_path / "demos"
    monkeypatch.setattr(robot_demos, "record_episode", FakeExpert(interrupt_at=1))
    with pytest.raises(KeyboardInterrupt):
        generate_robot_demos(root, FAST, progress=False)
    other = RobotDemoSettings(tasks=FAST.tasks, episodes_per_task=3, seed=FAST.seed, image_size=16, use_videos=False)
    with pytest.raises(GenerationError, match="episodes_per_task"):
        generate_robot_demos(root, other, progress=False)


def test_folders_that_are_not_ours_are_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(robot_demos, "record_episode", FakeExpert())
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("keep me")
    with pytest.raises(GenerationError, match="not a dataset"):
        generate_robot_demos(busy, FAST, progress=False)
    assert (busy / "notes.txt").read_text() == "keep me"

    from lerobot.datasets import LeRobotDataset

    foreign = tmp_path / "foreign"
    other = LeRobotDataset.create("local/foreign", 10, {"x": {"dtype": "float32", "shape": (1,), "names": None}}, root=foreign)
    other.add_frame({"x": np.zeros(1, np.float32), "task": "t"})
    other.save_episode()
    other.finalize()
    with pytest.raises(GenerationError, match="not written by"):
        generate_robot_demos(foreign, FAST, progress=False)


def test_episode_seeds_are_a_pure_function_of_the_settings():
    seeds = {attempt_seed(0, task, i, a) for task in ("task_1", "task_2") for i in range(20) for a in range(5)}
    assert len(seeds) == 200
    assert attempt_seed(0, "task_1", 3, 1) == attempt_seed(0, "task_1", 3, 1) != attempt_seed(1, "task_1", 3, 1)


def test_cli_validates_its_arguments(tmp_path, capsys):
    assert generate_main(["robot-demos", "--root", str(tmp_path / "x"), "--tasks", "task_1,oven"]) == 2
    assert "Unknown kitchen task 'oven'" in capsys.readouterr().err
    assert generate_main(["robot-demos", "--root", str(tmp_path / "x"), "--episodes-per-task", "0"]) == 2
    assert "episodes_per_task" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        generate_main(["robot-demos", "--help"])
    assert "--workers" in capsys.readouterr().out


@pytest.mark.slow
def test_two_workers_write_the_same_dataset_as_one(tmp_path):
    settings = RobotDemoSettings(tasks=("task_2",), episodes_per_task=2, seed=1, image_size=32, use_videos=False)
    one = generate_robot_demos(tmp_path / "one", settings, workers=1, progress=False)
    two = generate_robot_demos(tmp_path / "two", settings, workers=2, progress=False)
    assert one["episodes"] == two["episodes"] == 2
    a, b = _load(tmp_path / "one"), _load(tmp_path / "two")
    for key in (ROBOT_ACTION, OBS_ROBOT_STATE, SUBGOALS_COMPLETED):
        np.testing.assert_array_equal(np.asarray(a.hf_dataset[key]), np.asarray(b.hf_dataset[key]))
    np.testing.assert_array_equal(np.asarray(a[5][OBS_IMAGE_LEFT]), np.asarray(b[5][OBS_IMAGE_LEFT]))
    meta_a, meta_b = (json.loads((tmp_path / n / "meta" / "mimicplay.json").read_text()) for n in ("one", "two"))
    assert [e["seed"] for e in meta_a["episodes"]] == [e["seed"] for e in meta_b["episodes"]]
