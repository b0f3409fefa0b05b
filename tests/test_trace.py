"""The per-step rollout trace (evaluation/trace.py, benchmarks/rollout_trace.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from policy_data import (  # noqa: F401  (fixtures)
    human_play_root,
    load_benchmark,
    planner_checkpoint,
    make_prompts,
    observation_from_window,
    prompts_root,
    robot_demos_root,
    single_thread_torch,
    tiny_controller_policy,
    training_batch,
)

from lerobot_mimicplay.envs.controller import ControlLimits
from lerobot_mimicplay.evaluation.trace import (
    decoded_plan,
    gripper_open_probability,
    joints_at_limit,
    moved_objects,
    trace_table,
    traced_policy,
    with_objects,
)
from lerobot_mimicplay.policies.common.gmm import MixtureParams



def test_gripper_open_probability_weighs_each_mode():
    # Two modes: one sure the gripper opens (mean +1, tiny std), one sure it closes; weights 0.25 / 0.75.
    logits = torch.log(torch.tensor([[0.25, 0.75]]))
    means = torch.tensor([[[0.0, 1.0], [0.0, -1.0]]])
    stds = torch.full((1, 2, 2), 1e-3)
    assert gripper_open_probability(MixtureParams(logits, means, stds)).item() == pytest.approx(0.25, abs=1e-6)
    # A mode centred on 0 is half open.
    centred = MixtureParams(torch.zeros(1, 1), torch.zeros(1, 1, 2), torch.ones(1, 1, 2))
    assert gripper_open_probability(centred).item() == pytest.approx(0.5)


def test_trace_table_reports_motion_and_refuses_an_empty_trace():
    rows = [{"step": t, "prompt_progress": t, "goal_frame": t + 5, "effector": [0.01 * t, 0.0, 1.0],
             "action": [0.0] * 6 + [-1.0], "gripper_open_probability": 0.1, "heaviest_mode_weight": 0.9}
            for t in range(30)]
    table = trace_table(rows, every=10, moved_over=10)
    assert "| 0 | 0 | 5 | 0.000, 0.000, 1.000 | 10.0 | -1.00 | 0.10 |" in table
    assert "| 20 | 20 | 25 |" in table and len(table.strip().splitlines()) == 2 + 3
    with pytest.raises(ValueError, match="trace is empty"):
        trace_table([])


def test_decoded_plan_is_env_0s_plan_at_the_current_step():
    class Planner:  # decodes a plan into two points: the plan's first 3 numbers, then the effector
        def predict_trajectory(self, plan, effector):
            return torch.stack([plan[:3], effector])

    plan = torch.arange(2 * 3 * 4, dtype=torch.float32).reshape(2, 3, 4)  # (N envs, T history steps, D)
    effector = -torch.arange(2 * 3 * 3, dtype=torch.float32).reshape(2, 3, 3)
    assert decoded_plan(Planner(), plan, effector) == [[8.0, 9.0, 10.0], [-6.0, -7.0, -8.0]]  # env 0, step T - 1
    assert decoded_plan(Planner(), plan[:, -1], effector[:, -1]) == [[8.0, 9.0, 10.0], [-6.0, -7.0, -8.0]]
    rows = [{"step": 0, "prompt_progress": 0, "goal_frame": 5, "effector": [0.0, 0.0, 1.0], "action": [0.0] * 7,
             "gripper_open_probability": 0.5, "heaviest_mode_weight": 1.0,
             "plan_trajectory": [[0.1, 0.2, 1.0], [0.3, 0.4, 1.1]]}]
    table = trace_table(rows, every=1).splitlines()
    assert "| plan ends at xyz (m) |" in table[0] and table[1].count("---") == 8
    assert table[2] == "| 0 | 0 | 5 | 0.000, 0.000, 1.000 | 0.0 | 0.300, 0.400, 1.100 | +0.00 | 0.50 |"


def test_the_traced_plan_is_the_planners_own_when_the_controller_standardises_it(
    robot_demos_root, planner_checkpoint, prompts_root
):
    """A standardised plan is what the token reads, not what the planner's head decodes."""
    torch.manual_seed(0)
    policy = tiny_controller_policy(
        robot_demos_root, planner_path=str(planner_checkpoint), prompt_dataset_root=str(prompts_root),
        plan_normalization="standard",
    )
    policy.eval()
    obs = observation_from_window(training_batch(policy, robot_demos_root, batch_size=2, seed=1))
    norm = policy.plan_normalizer

    def traced_step(count: int) -> list[list[float]]:
        with torch.no_grad():
            norm.batches_seen.fill_(norm.steps)
            norm.count.fill_(count)  # 0: no statistics, the plan passes as it is
            norm.mean.fill_(0.5)
            norm.m2.fill_(4.0 * count)  # std 2
        norm._forget_host_mirrors()
        rows: list[dict] = []
        policy.reset()
        with traced_policy(rows):
            policy.select_action(obs)
        return rows[0]["plan_trajectory"]

    standardised = traced_step(10)
    ones = torch.ones(3, norm.mean.shape[0])
    assert torch.allclose(norm(ones), (ones - 0.5) / 2)  # the token reads another plan than the planner made
    assert standardised == traced_step(0)


def test_trace_table_lists_the_objects_moved_since_the_first_step():
    start = {"microwave": -0.05, "light_switch": 0.0, "kettle_pos": [0.1, 0.6, 1.6]}
    assert moved_objects(start, start) == "-"
    later = {"microwave": -0.71, "light_switch": -0.005, "kettle_pos": [0.1, 0.9, 1.6]}
    assert moved_objects(start, later) == "microwave -0.71, kettle_pos moved 0.30 m"
    rows = [{"step": t, "prompt_progress": t, "goal_frame": t, "effector": [0.0, 0.0, 1.0], "action": [0.0] * 7,
             "gripper_open_probability": 0.5, "heaviest_mode_weight": 1.0} for t in range(2)]
    env_rows = [{"objects": start, "joints_at_limit": []}, {"objects": later, "joints_at_limit": [4, 6]}]
    table = trace_table(with_objects(rows, env_rows), every=1)
    assert table.splitlines()[0].endswith("| objects moved | arm joints at a limit |")
    assert table.splitlines()[2].endswith("| - | - |")
    assert table.splitlines()[-1].endswith("| microwave -0.71, kettle_pos moved 0.30 m | 4, 6 |")
    with pytest.raises(ValueError, match="2 policy steps but 1 env steps"):
        with_objects(rows, env_rows[:1])


def test_joints_at_limit_names_the_arm_joints_at_the_end_of_their_range():
    from lerobot_mimicplay.envs.kitchen_env import MimicPlayKitchenEnv

    env = MimicPlayKitchenEnv("task_1", obs_type="agent_pos")
    try:
        env.reset(seed=0)
        assert joints_at_limit(env) == []
        ik = env.controller
        env.data.qpos[ik.qpos_idx[3]] = ik.joint_high[3] - 0.01  # joint 4 at its upper end
        env.data.qpos[ik.qpos_idx[0]] = ik.joint_low[0] + 0.01  # joint 1 at its lower end
        assert joints_at_limit(env) == [1, 4]
    finally:
        env.close()


def test_rollout_trace_runs_lerobot_eval_and_records_every_step(robot_demos_root, planner_checkpoint, tmp_path):
    from lerobot_mimicplay.envs.tasks import TASKS

    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    torch.manual_seed(0)
    policy = tiny_controller_policy(robot_demos_root, planner_path=str(planner_checkpoint))
    folder = tmp_path / "pretrained_model"
    policy.save_pretrained(folder)
    stats = LeRobotDataset("local/robot_demos", root=robot_demos_root).meta.stats
    for pipeline in make_pre_post_processors(policy.config, dataset_stats=stats):
        pipeline.save_pretrained(folder)

    # The env gives its task description as the task string: a synthetic prompt video carrying it.
    prompts_root = make_prompts(tmp_path / "prompts", episodes=1, tasks=(TASKS["task_2"].description,))
    script = load_benchmark("rollout_trace")
    out = tmp_path / "trace.json"
    script.main(["--policy", str(folder), "--task", "task_2", "--seed", "100000", "--prompts", str(prompts_root),
                 "--image-size", "32", "--episode-length", "6", "--every", "2", "--action-selection", "sampled_mode",
                 "--out", str(out)])
    trace = json.loads(out.read_text())
    assert trace["outcome"]["task"] == "task_2" and trace["outcome"]["steps"] == 6
    assert trace["action_selection"] == "sampled_mode"
    assert [row["step"] for row in trace["steps"]] == list(range(6))
    for row in trace["steps"]:
        assert 0 <= row["gripper_open_probability"] <= 1 and len(row["action"]) == 7 and len(row["effector"]) == 3
        assert row["goal_frame"] >= row["prompt_progress"]
        assert set(row["objects"]) >= {"microwave", "top_knob", "kettle_pos"} and len(row["objects"]["kettle_pos"]) == 3
        assert all(1 <= joint <= 7 for joint in row["joints_at_limit"])
        assert len(row["arm_qpos"]) == 7 and len(row["env_action"]) == 7
        assert 0 <= row["target_lead_m"] <= ControlLimits().max_lead_m + 1e-4
        assert 0 <= row["target_lead_rad"] <= ControlLimits().max_lead_rad + 1e-4
        plan = np.array(row["plan_trajectory"])
        assert plan.shape == (policy.planner.config.trajectory_points, 3) and np.isfinite(plan).all()
    # The plan's decoding follows the robot: its points are world positions near the effector, not offsets.
    # (effector offsets unmapped would lie ~2 m away, at the world origin)
    assert all(np.linalg.norm(np.array(row["plan_trajectory"][0]) - row["effector"]) < 0.5 for row in trace["steps"])
    # The env's actions replayed on the same seed redo the episode without the policy.
    from lerobot_mimicplay.envs.kitchen_env import MimicPlayKitchenEnv

    env = MimicPlayKitchenEnv("task_2", obs_type="agent_pos")
    env.reset(seed=100000)
    for row, after in zip(trace["steps"], trace["steps"][1:]):
        env.step(np.array(row["env_action"]))
        np.testing.assert_allclose(env.robot_state()[:3], after["effector"], atol=2e-4)
    env.close()
    with pytest.raises(SystemExit, match="No checkpoint at"):
        script.main(["--policy", str(tmp_path / "missing"), "--prompts", str(prompts_root), "--out", str(out)])
