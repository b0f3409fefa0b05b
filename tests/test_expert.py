"""The scripted expert: embodiment-neutral waypoints, and robot demos that complete every task."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_mimicplay.envs.kitchen_env import MimicPlayKitchenEnv  # first: picks the headless GL backend

import mujoco  # noqa: E402

from lerobot_mimicplay.datagen.expert import ExpertConfig, ScriptedExpert, run_expert_episode  # noqa: E402
from lerobot_mimicplay.datagen.waypoints import (  # noqa: E402
    GRIPPER_OPEN,
    PLANNERS,
    KitchenGeometry,
    jitter_plan,
    plan_subgoal,
)
from lerobot_mimicplay.envs import scene as kitchen_scene  # noqa: E402
from lerobot_mimicplay.envs.tasks import SUBGOALS, TASK_NAMES, get_task  # noqa: E402


@pytest.fixture(scope="module")
def geometry():
    env = MimicPlayKitchenEnv("task_1", obs_type="agent_pos")
    env.reset(seed=0)
    yield KitchenGeometry.from_mujoco(env.model, env.data)
    env.close()


def test_every_subgoal_has_a_planner():
    assert set(PLANNERS) == set(SUBGOALS)


@pytest.mark.parametrize("subgoal", sorted(SUBGOALS))
def test_plans_are_valid_poses_that_reach_their_object(geometry, subgoal):
    plan = plan_subgoal(subgoal, geometry)
    assert len(plan) >= 3
    for waypoint in plan:
        assert waypoint.pos.shape == (3,) and np.all(np.isfinite(waypoint.pos))
        np.testing.assert_allclose(waypoint.rot.T @ waypoint.rot, np.eye(3), atol=1e-9)
        assert np.isclose(np.linalg.det(waypoint.rot), 1.0)
        assert -1.0 <= waypoint.gripper <= 1.0 and waypoint.speed > 0
    target = {
        "open_microwave": geometry.microwave_handle,
        "move_kettle": geometry.kettle_handle,
        "turn_on_bottom_burner": geometry.knob_centres["bottom"],
        "turn_on_top_burner": geometry.knob_centres["top"],
        "switch_on_light": geometry.light_tip,
        "open_slide_cabinet": geometry.slide_handle,
    }[subgoal]
    closest = min(np.linalg.norm(w.pos - target) for w in plan)
    assert closest < 0.15, f"{subgoal}: the plan never comes near its object ({closest:.2f} m)"


def test_planners_work_on_the_scene_without_robot():
    """The simulated human hand (no robot) reads the same geometry and gets the same plans."""
    from dataclasses import fields

    def default_geometry(robot: bool) -> KitchenGeometry:
        model = kitchen_scene.build_kitchen_spec(robot=robot).compile()
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)  # both at their default (closed, kettle home) object state
        return KitchenGeometry.from_mujoco(model, data)

    human, robot = default_geometry(robot=False), default_geometry(robot=True)
    assert human.tcp_pos is None and robot.tcp_pos is not None
    for field in fields(KitchenGeometry):
        if field.name in ("tcp_pos", "tcp_rot"):
            continue
        a, b = getattr(human, field.name), getattr(robot, field.name)
        if isinstance(a, dict):
            assert a.keys() == b.keys(), field.name
            for key in a:
                np.testing.assert_allclose(a[key], b[key], atol=1e-9, err_msg=f"{field.name}[{key}]")
        else:
            np.testing.assert_allclose(a, b, atol=1e-9, err_msg=field.name)
    for subgoal in SUBGOALS:
        plan, robot_plan = plan_subgoal(subgoal, human), plan_subgoal(subgoal, robot)
        assert plan and len(plan) == len(robot_plan), subgoal
        for w, v in zip(plan, robot_plan, strict=True):
            np.testing.assert_allclose(w.pos, v.pos, atol=1e-9, err_msg=f"{subgoal}: {w.label}")
            np.testing.assert_allclose(w.rot, v.rot, atol=1e-9, err_msg=f"{subgoal}: {w.label}")
            assert w.gripper == v.gripper and w.label == v.label


def test_jitter_moves_only_free_space_waypoints(geometry):
    plan = plan_subgoal("move_kettle", geometry)
    jittered = jitter_plan(plan, np.random.default_rng(0), position_m=0.02, speed_fraction=0.2)
    for before, after in zip(plan, jittered, strict=True):
        if before.free_space:
            assert not np.allclose(before.pos, after.pos)
        else:
            np.testing.assert_array_equal(before.pos, after.pos)
    with pytest.raises(ValueError, match="No waypoint planner"):
        plan_subgoal("fly", geometry)


@pytest.fixture(scope="module")
def envs():
    made = {task: MimicPlayKitchenEnv(task, obs_type="agent_pos", episode_length=1400) for task in TASK_NAMES}
    yield made
    for env in made.values():
        env.close()


@pytest.mark.parametrize("task", TASK_NAMES)
def test_expert_completes_every_task_in_order(envs, task):
    result = run_expert_episode(envs[task], seed=7)
    assert result["is_success"], result["completed_subgoals"]
    assert result["completed_subgoals"] == list(get_task(task).subgoals)
    steps = result["completed_at_step"]
    assert steps == sorted(steps) and result["num_steps"] == steps[-1]


def test_demos_are_reproducible_per_seed_and_differ_across_seeds(envs):
    env = envs["task_2"]

    def actions(seed, n=60):
        env.reset(seed=seed)
        expert = ScriptedExpert(env, seed=seed)
        out = []
        for _ in range(n):
            action = expert.act()
            out.append(action)
            env.step(action)
        return np.array(out)

    first, again, other = actions(1), actions(1), actions(2)
    np.testing.assert_array_equal(first, again)
    assert np.abs(first - other).mean() > 0.01
    assert np.all(np.abs(first) <= 1.0)


def test_recovery_pushes_move_the_arm_while_the_recorded_action_stays_the_experts(envs, monkeypatch):
    env = envs["task_2"]
    env.reset(seed=3)
    expert = ScriptedExpert(env, seed=3, config=ExpertConfig(perturbation_rate_hz=2.0))
    pushed = 0
    for _ in range(300):
        action = expert.act()
        executed = expert.executed(action)
        if not np.array_equal(action, executed):
            pushed += 1
            assert np.allclose(executed[3:], action[3:])  # rotation and gripper are the expert's
            assert np.linalg.norm(executed[:3]) == pytest.approx(0.3)
            assert action[6] == GRIPPER_OPEN  # never while holding something
        env.step(executed)
    assert pushed >= 10
    # The recording path (what a demo stores, `on_step`) gets the expert's action while the env
    # gets the push, and the expert comes back from its pushes: the pushed demo still succeeds.
    recorded, sent = [], []
    step = env.step

    def sending(action):
        sent.append(np.array(action))
        return step(action)

    monkeypatch.setattr(env, "step", sending)
    result = run_expert_episode(env, seed=7, config=ExpertConfig(perturbation_rate_hz=1.0),
                                on_step=lambda obs, action, info: recorded.append(np.array(action)))
    assert result["is_success"], result["completed_subgoals"]
    assert len(recorded) == len(sent) == result["num_steps"]
    differs = [i for i, (r, e) in enumerate(zip(recorded, sent)) if not np.array_equal(r, e)]
    assert len(differs) >= 5
    for i in differs:
        assert np.allclose(sent[i][3:], recorded[i][3:]) and np.linalg.norm(sent[i][:3]) == pytest.approx(0.3)


def test_without_pushes_nothing_changes_and_bad_push_settings_are_refused(envs):
    from lerobot_mimicplay.datagen.robot_demos import RobotDemoSettings

    env = envs["task_2"]
    env.reset(seed=1)
    expert = ScriptedExpert(env, seed=1)
    action = expert.act()
    assert expert.executed(action) is action
    # Datasets and shard caches made before pushes existed keep matching.
    assert not any(k.startswith("perturbation_") for k in RobotDemoSettings().identity()["expert"])
    pushed_identity = RobotDemoSettings(expert={"perturbation_rate_hz": 1.0}).identity()["expert"]
    assert pushed_identity["perturbation_rate_hz"] == 1.0
    with pytest.raises(ValueError, match="perturbation_speed in"):
        ExpertConfig(perturbation_rate_hz=1.0, perturbation_speed=1.5)
