"""The sim kitchen env: gymnasium API, observations in the data contract, control, calibration, tasks."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from lerobot_mimicplay.envs.kitchen_env import MimicPlayKitchenEnv  # first: picks the headless GL backend

import mujoco  # noqa: E402

from lerobot_mimicplay.constants import (  # noqa: E402
    CAMERA_LEFT,
    CAMERA_RIGHT,
    OBS_EFFECTOR_POSITION,
    OBS_EFFECTOR_VALID,
    OBS_IMAGE_LEFT,
    OBS_IMAGE_RIGHT,
    OBS_IMAGE_WRIST,
    OBS_ROBOT_STATE,
)
from lerobot_mimicplay.envs import scene as kitchen_scene  # noqa: E402
from lerobot_mimicplay.envs.calibration import calibration_from_mujoco  # noqa: E402
from lerobot_mimicplay.envs.controller import ControlLimits  # noqa: E402
from lerobot_mimicplay.envs.tasks import (  # noqa: E402
    SUBGOALS,
    TASK_NAMES,
    TASKS,
    TRAINED_TASKS,
    SubgoalTracker,
    get_task,
    trained_transitions,
)


@pytest.fixture(scope="module")
def env():
    env = MimicPlayKitchenEnv("task_1")
    yield env
    env.close()


@pytest.fixture(scope="module")
def state_env():
    env = MimicPlayKitchenEnv("task_2", obs_type="agent_pos")
    yield env
    env.close()


# --- gymnasium API ---------------------------------------------------------------------------------


def test_gymnasium_env_checker_passes():
    from gymnasium.utils.env_checker import check_env

    import gymnasium as gym

    from lerobot_mimicplay.envs.registration import gym_id, register_gym_envs

    register_gym_envs()
    env = gym.make(gym_id("task_3"), render_mode="rgb_array").unwrapped  # with a spec: render modes get checked
    try:
        # check_env reports most problems (dtypes, bounds, determinism, render) as warnings only.
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env, skip_render_check=False)
    finally:
        env.close()
    assert not caught, [str(w.message) for w in caught]


def test_gym_make_knows_every_task():
    import gymnasium as gym

    import lerobot_mimicplay.envs.configs  # noqa: F401  (registers the ids)

    for task in TASK_NAMES:
        env = gym.make(f"gym_mimicplay_kitchen/{task}", obs_type="agent_pos")
        assert env.unwrapped.task == task
        env.close()


def test_observation_matches_the_data_contract(env):
    from lerobot.envs.utils import preprocess_observation

    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for camera in ("left", "right", "wrist"):
        image = obs["pixels"][camera]
        assert image.shape == (84, 84, 3) and image.dtype == np.uint8
        assert image.std() > 10, f"{camera} image is blank"
    state = obs["agent_pos"]
    assert state.dtype == np.float32 and state.shape == (8,)
    assert np.isclose(np.linalg.norm(state[3:7]), 1.0, atol=1e-4) and state[3] >= 0
    np.testing.assert_allclose(state[:3], obs["effector_position"])
    assert 0.07 < state[7] <= 0.081  # gripper starts open (two fingers x 4 cm)
    batch = preprocess_observation({k: (v if k != "pixels" else v) for k, v in _batched(obs).items()})
    assert set(batch) == {
        OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT, OBS_IMAGE_WRIST, OBS_ROBOT_STATE, OBS_EFFECTOR_POSITION, OBS_EFFECTOR_VALID
    }
    assert tuple(batch[OBS_IMAGE_LEFT].shape) == (1, 3, 84, 84)
    assert info["task"] == "task_1" and info["is_success"] is False and info["num_subgoals"] == 4


def _batched(obs):
    return {
        k: ({c: v[None] for c, v in val.items()} if isinstance(val, dict) else val[None]) for k, val in obs.items()
    }


def test_reset_is_deterministic_per_seed_and_varies_across_seeds(state_env):
    first, _ = state_env.reset(seed=3)
    kettle_a = state_env.object_state().kettle_pos
    again, _ = state_env.reset(seed=3)
    np.testing.assert_array_equal(first["agent_pos"], again["agent_pos"])
    assert state_env.object_state().kettle_pos == kettle_a
    other, _ = state_env.reset(seed=4)
    assert not np.allclose(first["agent_pos"], other["agent_pos"])
    assert state_env.object_state().kettle_pos != kettle_a


def test_initial_states_leave_every_subgoal_undone(state_env):
    for seed in range(10):
        state_env.reset(seed=seed)
        state = state_env.object_state()
        assert not any(subgoal.is_done(state) for subgoal in SUBGOALS.values()), seed


def test_render_is_the_three_views_side_by_side(env):
    obs, _ = env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (84, 3 * 84, 3)
    np.testing.assert_array_equal(frame[:, :84], obs["pixels"]["left"])
    np.testing.assert_array_equal(frame[:, 168:], obs["pixels"]["wrist"])


# --- actions ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad",
    [np.zeros(6), np.zeros((1, 7)), np.array([0, 0, np.nan, 0, 0, 0, 0]), np.array([np.inf, 0, 0, 0, 0, 0, 0]), "up"],
)
def test_bad_actions_raise_a_clear_value_error(state_env, bad):
    state_env.reset(seed=0)
    with pytest.raises(ValueError, match="Action"):
        state_env.step(bad)


def _tcp_after(env, action, steps=10, seed=0):
    env.reset(seed=seed)
    start = env.tcp_pose()[0]
    for _ in range(steps):
        env.step(action)
    return env.tcp_pose()[0] - start


def test_translation_action_moves_the_tcp_at_its_documented_speed(state_env):
    limits = ControlLimits()
    action = np.zeros(7)
    action[0] = 0.5
    moved = _tcp_after(state_env, action, steps=10)
    expected = 10 * 0.5 * limits.max_translation_m
    # The servos lag the target by about two control steps; the direction is exact.
    assert 0.7 * expected < moved[0] <= 1.05 * expected
    assert np.linalg.norm(moved[1:]) < 0.01


def test_out_of_range_actions_are_clipped(state_env):
    unit, huge = np.zeros(7), np.zeros(7)
    unit[2], huge[2] = 1.0, 50.0
    np.testing.assert_allclose(_tcp_after(state_env, unit, 5), _tcp_after(state_env, huge, 5), atol=1e-9)


def test_rotation_action_turns_the_tool_about_the_world_axis(state_env):
    state_env.reset(seed=0)
    _, start = state_env.tcp_pose()
    action = np.zeros(7)
    action[5] = 0.5  # about world z
    for _ in range(10):
        state_env.step(action)
    _, end = state_env.tcp_pose()
    turn = end @ start.T
    angle = np.arctan2(turn[1, 0], turn[0, 0])
    assert 0.7 * 10 * 0.5 * ControlLimits().max_rotation_rad < angle < 1.05 * 10 * 0.5 * ControlLimits().max_rotation_rad


# Wrist joints 5 and 6 at their upper limits, the microwave open, the gripper just let go of its
# handle: where the study's controllers stood still for a thousand steps (docs/architecture.md,
# "Arm controller"). Moving up and back needs more of those two joints to keep the tool's
# orientation, so only a controller that lets orientation give way can follow the command.
WRIST_AT_LIMITS_QPOS = (2.62, 0.77, -1.18, -1.99, 2.9, 2.11, 1.6)
UP_AND_BACK = np.array([-0.2, -0.2, 0.2, 0.0, 0.0, 0.0, 1.0])


def test_arm_with_wrist_joints_at_their_limits_still_moves_as_commanded(state_env):
    env = state_env
    env.reset(seed=0)
    model, data, ik = env.model, env.data, env.controller
    data.qpos[ik.qpos_idx] = WRIST_AT_LIMITS_QPOS
    data.qpos[model.jnt_qposadr[model.joint("microwave").id]] = -0.89
    data.qvel[:] = 0.0
    mujoco.mj_forward(model, data)
    ik.reset(data)
    assert {5, 6} <= {i + 1 for i in np.flatnonzero(ik.joint_high - data.qpos[ik.qpos_idx] < 0.05)}
    start = env.tcp_pose()[0]
    steps = 30
    for _ in range(steps):
        env.step(UP_AND_BACK)
    moved = env.tcp_pose()[0] - start
    direction = UP_AND_BACK[:3] / np.linalg.norm(UP_AND_BACK[:3])
    commanded = steps * ControlLimits().max_translation_m * np.linalg.norm(UP_AND_BACK[:3])
    # The joint 6-d solve moved 1.1 cm of the commanded 20.8 here; position first moves ~21 cm.
    assert moved @ direction > 0.7 * commanded
    assert moved @ direction > 0.95 * np.linalg.norm(moved)


def test_free_arm_steps_are_the_plain_damped_least_squares_solution(state_env):
    """Position first is only for locked joints: away from the limits the step is the joint 6-d
    solve, so what an action does there is unchanged."""
    ik = state_env.controller
    rng = np.random.default_rng(0)
    eye6 = np.eye(6)
    for _ in range(20):
        q = rng.uniform(ik.joint_low + 0.5, ik.joint_high - 0.5)
        jac = rng.normal(size=(6, 7)) * 0.3
        error = np.concatenate([rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.02])
        plain = jac.T @ np.linalg.solve(jac @ jac.T + ik.damping * eye6, error)
        pinv = jac.T @ np.linalg.solve(jac @ jac.T + ik.damping * eye6, eye6)
        plain += (np.eye(7) - pinv @ jac) @ (ik.nullspace_gain * (ik.rest_posture - q))
        np.testing.assert_allclose(ik._limited_step(jac, error, q, eye6), plain, rtol=0, atol=1e-12)


def test_gripper_command_closes_and_opens(state_env):
    state_env.reset(seed=0)
    close = np.zeros(7)
    close[6] = -1.0
    for _ in range(15):
        obs, *_ = state_env.step(close)
    assert obs["agent_pos"][7] < 0.005
    open_ = np.zeros(7)
    open_[6] = 1.0
    for _ in range(15):
        obs, *_ = state_env.step(open_)
    assert obs["agent_pos"][7] > 0.075


def test_zero_action_holds_the_arm_still(state_env):
    hold = np.zeros(7)
    hold[6] = 1.0
    assert np.linalg.norm(_tcp_after(state_env, hold, steps=40)) < 0.003


# --- calibration -----------------------------------------------------------------------------------


def _marker_scene(point):
    # Without the arm, which could hide the marker; the cameras are the same.
    spec = kitchen_scene.build_kitchen_spec(robot=False)
    material = spec.add_material(name="marker", rgba=(0.0, 1.0, 0.0, 1.0), emission=1.0)
    spec.worldbody.add_geom(
        type=mujoco.mjtGeom.mjGEOM_SPHERE, size=(0.03, 0, 0), pos=point, material=material.name,
        contype=0, conaffinity=0, group=1,
    )
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


@pytest.mark.parametrize("size", [(84, 84), (160, 120)])
def test_calibration_projects_a_rendered_marker_onto_its_pixels(size):
    width, height = size
    point = np.array([0.1, 0.45, 1.85])  # above the stove, seen by both cameras
    model, data = _marker_scene(point)
    renderer = mujoco.Renderer(model, height, width)
    try:
        for camera in (CAMERA_LEFT, CAMERA_RIGHT):
            renderer.update_scene(data, camera=camera)
            image = renderer.render().astype(int)
            mask = (image[..., 1] > 200) & (image[..., 0] < 80) & (image[..., 2] < 80)
            assert mask.sum() >= 3, f"marker not visible in {camera}"
            rows, cols = np.nonzero(mask)
            centroid = np.array([cols.mean(), rows.mean()])
            calibration = calibration_from_mujoco(model, data, camera, width, height)
            projected = calibration.project(point[None])[0]
            # Sub-pixel: a principal point off by half a pixel (W/2 instead of (W-1)/2) fails this.
            assert np.linalg.norm(projected - centroid) < 0.3, (camera, projected, centroid)
    finally:
        renderer.close()


def test_stereo_calibration_triangulates_a_point_and_has_a_wide_baseline(env):
    import cv2

    calibration = env.stereo_calibration()
    assert calibration.baseline_m() > 1.0
    assert (calibration.left.width, calibration.left.height) == (84, 84)
    np.testing.assert_array_equal(calibration.left.dist, np.zeros(5))
    point = np.array([0.1, 0.5, 1.8])
    uv_left = calibration.left.project(point[None])
    uv_right = calibration.right.project(point[None])
    projections = [c.K @ c.T_camera_world[:3] for c in (calibration.left, calibration.right)]
    homogeneous = cv2.triangulatePoints(projections[0], projections[1], uv_left.T, uv_right.T)
    np.testing.assert_allclose((homogeneous[:3] / homogeneous[3]).ravel(), point, atol=1e-6)
    for c in (calibration.left, calibration.right):  # the optical axis points into the kitchen (+y)
        assert c.T_world_camera[1, 2] > 0.5


def test_scene_without_robot_keeps_the_kitchen_and_cameras():
    model = kitchen_scene.build_kitchen_spec(robot=False).compile()
    names = {model.joint(i).name for i in range(model.njnt)}
    assert "microwave" in names and "kettle" in names and not any(n.startswith("robot:") for n in names)
    assert model.nu == 0
    assert {model.camera(i).name for i in range(model.ncam)} >= {CAMERA_LEFT, CAMERA_RIGHT}


# --- tasks and progress ----------------------------------------------------------------------------


def test_task_table_follows_the_protocol():
    for name in TRAINED_TASKS:
        task = get_task(name)
        assert 3 <= len(task.subgoals) <= 4
        kinds = {SUBGOALS[s].kind for s in task.subgoals}
        assert kinds == {"articulated", "free_object"}, name
        assert task.description.endswith(".") and len(task.description) > 20
    trained = trained_transitions()
    unseen = {name: [t for t in TASKS[name].transitions if t not in trained] for name in ("unseen_easy", "unseen_medium", "unseen_hard")}
    assert unseen == {
        "unseen_easy": [],
        "unseen_medium": [("open_microwave", "turn_on_top_burner")],
        "unseen_hard": [("switch_on_light", "open_microwave"), ("move_kettle", "open_slide_cabinet")],
    }
    easy = TASKS["unseen_easy"].subgoals
    assert all(easy != TASKS[name].subgoals for name in TRAINED_TASKS)
    with pytest.raises(ValueError, match="Known tasks"):
        get_task("task_9")


def _state(**changes):
    from lerobot_mimicplay.envs.tasks import ObjectState

    base = dict(microwave=0.0, bottom_knob=0.0, top_knob=0.0, light_switch=0.0, slide_cabinet=0.0,
                kettle_pos=(-0.22, 0.34, 1.6203), kettle_up_z=1.0)
    return ObjectState(**{**base, **changes})


def test_progress_counts_subgoals_only_in_order_and_latches_them():
    tracker = SubgoalTracker(get_task("task_2"))  # top burner -> kettle -> bottom burner
    tracker.reset(_state())
    # Out of order: the bottom burner first does not count ...
    assert tracker.update(_state(bottom_knob=-1.0), 1) == []
    assert tracker.update(_state(bottom_knob=-1.0, top_knob=-1.0), 2) == ["turn_on_top_burner"]
    on_goal = dict(kettle_pos=(0.22, 0.34, 1.6203))
    assert tracker.update(_state(bottom_knob=-1.0, top_knob=-1.0, **on_goal), 3) == ["move_kettle"]
    # ... and it is already on when its turn comes: it must be undone and redone.
    assert tracker.update(_state(bottom_knob=-1.0, top_knob=-1.0, **on_goal), 4) == []
    assert tracker.update(_state(bottom_knob=0.0, top_knob=-1.0, **on_goal), 5) == []
    assert tracker.update(_state(bottom_knob=-1.0, top_knob=0.0, **on_goal), 6) == ["turn_on_bottom_burner"]
    assert tracker.is_success and tracker.completed_at_step == [2, 3, 6]
    # Latched: the top burner was turned off again, which is reported but not taken back.
    assert tracker.undone(_state(bottom_knob=-1.0, **on_goal)) == ["turn_on_top_burner"]


def test_subgoal_events_record_every_kitchen_subgoal_in_order_whatever_the_task():
    from lerobot_mimicplay.envs.tasks import SubgoalEvents

    events = SubgoalEvents()
    events.reset(_state(light_switch=-0.6))  # already on at the start: not an event
    assert events.first is None
    events.update(_state(light_switch=-0.6, microwave=-1.0), 3)  # in no trained task's first place but task_1's
    events.update(_state(light_switch=-0.6, microwave=-1.0, bottom_knob=-1.0), 7)
    events.update(_state(light_switch=-0.6, microwave=0.0, bottom_knob=-1.0), 8)  # closed again: no event
    events.update(_state(light_switch=-0.6, microwave=-1.0, bottom_knob=-1.0), 9)  # and reopened: a second one
    assert events.events == [("open_microwave", 3), ("turn_on_bottom_burner", 7), ("open_microwave", 9)]
    assert events.first == "open_microwave"


def test_kettle_counts_only_when_set_down_upright_on_the_goal_burner():
    done = SUBGOALS["move_kettle"].is_done
    assert done(_state(kettle_pos=(0.22, 0.34, 1.6203)))
    assert not done(_state(kettle_pos=(0.22, 0.34, 1.75)))  # still held in the air
    assert not done(_state(kettle_pos=(0.05, 0.34, 1.6203)))  # beside the burner
    assert not done(_state(kettle_pos=(0.22, 0.34, 1.6203), kettle_up_z=0.8))  # tipped over


def test_env_reports_success_and_terminates_when_the_task_is_done_in_order(state_env):
    state_env.reset(seed=0)
    hold = np.zeros(7)
    hold[6] = 1.0
    m, d = state_env.model, state_env.data

    def set_joint(name, value):
        d.qpos[m.jnt_qposadr[m.joint(name).id]] = value
        d.qvel[m.jnt_dofadr[m.joint(name).id]] = 0.0

    set_joint("knob_Joint_4", -1.2)
    _, reward, terminated, _, info = state_env.step(hold)
    assert reward == 1.0 and info["subgoal_success"] and not info["is_success"] and not terminated
    kettle = m.jnt_qposadr[m.joint("kettle").id]
    d.qpos[kettle : kettle + 3] = (0.221, 0.339, 1.6203)
    _, reward, *_ = state_env.step(hold)
    assert reward == 1.0
    set_joint("knob_Joint_1", -1.2)
    _, reward, terminated, truncated, info = state_env.step(hold)
    assert reward == 1.0 and terminated and not truncated and info["is_success"]
    assert info["completed_subgoals"] == list(get_task("task_2").subgoals)


def test_episode_is_truncated_at_its_length():
    env = MimicPlayKitchenEnv("task_1", obs_type="agent_pos", episode_length=3)
    try:
        env.reset(seed=0)
        flags = [env.step(np.zeros(7))[3] for _ in range(3)]
        assert flags == [False, False, True]
    finally:
        env.close()


# --- LeRobot config --------------------------------------------------------------------------------


def test_lerobot_config_builds_one_vector_env_per_task():
    from lerobot_mimicplay.envs.configs import MimicPlayKitchenEnvConfig
    from lerobot_mimicplay.envs.tasks import task_index

    cfg = MimicPlayKitchenEnvConfig(task="task_2, unseen_hard", episode_length=4)
    envs = cfg.create_envs(n_envs=2)
    try:
        assert list(envs) == ["mimicplay_kitchen"]
        assert sorted(envs["mimicplay_kitchen"]) == [task_index("task_2"), task_index("unseen_hard")]
        vec = envs["mimicplay_kitchen"][task_index("unseen_hard")]
        assert vec.num_envs == 2
        assert list(vec.call("task")) == ["unseen_hard", "unseen_hard"]
        assert vec.call("_max_episode_steps")[0] == 4
        assert list(vec.call("task_description"))[0] == TASKS["unseen_hard"].description
    finally:
        for vec in envs["mimicplay_kitchen"].values():
            vec.close()
    with pytest.raises(ValueError, match="Known tasks"):
        MimicPlayKitchenEnvConfig(task="task_1,microwave")


def test_finished_episodes_are_logged_for_the_subgoal_metric(tmp_path):
    import json

    env = MimicPlayKitchenEnv("unseen_easy", obs_type="agent_pos", episode_length=2, episode_log_dir=str(tmp_path))
    try:
        for seed in (5, 6):
            env.reset(seed=seed)
            env.step(np.zeros(7))
            env.step(np.zeros(7))
    finally:
        env.close()
    (log,) = tmp_path.glob("unseen_easy-*.jsonl")
    records = [json.loads(line) for line in log.read_text().splitlines()]
    assert [r["seed"] for r in records] == [5, 6]
    assert all(r["task"] == "unseen_easy" and r["num_subgoals"] == 3 and r["num_completed_subgoals"] == 0 for r in records)
    assert all(r["steps"] == 2 and r["is_success"] is False for r in records)
    assert all(r["achieved_any"] == [] for r in records)  # zero actions change nothing
