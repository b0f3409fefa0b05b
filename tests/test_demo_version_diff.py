"""benchmarks/demo_version_diff.py: where two versions of the same robot demos part, and stalls."""

from __future__ import annotations

import numpy as np
import pytest
from policy_data import load_benchmark

diff = load_benchmark("demo_version_diff")
STEP_M = diff.ControlLimits().max_translation_m


def moving(frames: int, speed: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Actions commanding +x at `speed` of the largest step, and an effector that follows them."""
    action = np.zeros((frames, 7))
    action[:, 0] = speed
    effector = np.zeros((frames, 3))
    effector[:, 0] = np.arange(frames) * speed * STEP_M
    return action, effector


def test_an_arm_that_follows_its_commands_never_stalls():
    action, effector = moving(20)
    assert diff.stalled_share(action, effector, command=0.25, ratio=0.2) == 0.0


def test_an_arm_held_in_place_stalls_where_it_is_commanded_to_move():
    action, effector = moving(21)
    effector[10:] = effector[10]  # stuck from frame 10 on: the 10 steps 10->11 ... 19->20 stall
    assert diff.stalled_share(action, effector, command=0.25, ratio=0.2) == pytest.approx(10 / 20)
    action[:, 0] = 0.1  # commands below the threshold are not stalls, moved or not
    assert diff.stalled_share(action, effector, command=0.25, ratio=0.2) == 0.0


def test_first_difference_names_the_frame_where_actions_part():
    a, _ = moving(30)
    b = a.copy()
    assert diff.first_difference(a, b, 1e-6) is None
    b[17:, 3] += 0.01
    assert diff.first_difference(a, b, 1e-6) == 17
    assert diff.first_difference(a, b[:17], 1e-6) is None  # equal over the shorter one


def test_compare_matches_jobs_and_summarises_per_task(monkeypatch):
    a_act, a_eff = moving(40)
    b_act = a_act.copy()
    b_act[25:, 1] = 0.5
    stuck = a_eff.copy()
    stuck[20:] = stuck[20]

    def record(job, task, index, seed, frames):
        return {"job": job, "task_name": task, "episode_index": index, "seed": seed, "frames": frames,
                "completed_at_frame": [frames // 2]}

    data = {
        "A": ({"t1-0": record("t1-0", "t1", 0, 5, 40), "t1-1": record("t1-1", "t1", 1, 6, 40)},
              {0: {"action": a_act, "effector": a_eff}, 1: {"action": a_act, "effector": stuck}}),
        "B": ({"t1-0": record("t1-0", "t1", 1, 5, 40), "t1-1": record("t1-1", "t1", 0, 7, 38)},
              {1: {"action": b_act, "effector": a_eff}, 0: {"action": a_act, "effector": a_eff}}),
    }
    monkeypatch.setattr(diff, "load_episodes", lambda root: data[str(root)])
    summary = diff.compare("A", "B", 1e-6, 0.25, 0.2)["per_task"]["t1"]
    assert summary["jobs"] == 2 and summary["same_seed"] == 1  # t1-1 needed another seed in B
    assert summary["first_difference_median"] == 25 and summary["same_seed_identical"] == 0
    assert summary["frames_mean"] == [40.0, 39.0]
    assert summary["stalled_share_mean"][0] == pytest.approx(0.5 * 19 / 39)
    assert summary["stalled_share_mean"][1] == 0.0


def test_compare_refuses_datasets_without_shared_jobs(monkeypatch):
    monkeypatch.setattr(diff, "load_episodes", lambda root: ({f"{root}-job": {}}, {}))
    with pytest.raises(ValueError, match="share no jobs"):
        diff.compare("A", "B", 1e-6, 0.25, 0.2)


def test_frame_table_names_a_folder_that_is_not_a_dataset(tmp_path):
    from lerobot_mimicplay.datagen.dataset_io import frame_table

    with pytest.raises(ValueError, match=r"no frames: is it a LeRobotDataset folder"):
        frame_table(tmp_path)
