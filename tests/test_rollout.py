"""`lerobot-rollout` driving the sim kitchen (`mimicplay_kitchen_sim --robot.rollout_names=true`) with a
stage-2 checkpoint and a human-video prompt, and the pre-processor step that splits the packed
`observation.state` a LeRobot robot delivers into the state and the effector position."""

from __future__ import annotations

import os
import re
import subprocess

import pytest
import torch
from conftest import VENV_BIN
from policy_data import (  # noqa: F401  (fixtures)
    human_play_root,
    observation_from_window,
    planner_checkpoint,
    robot_demos_root,
    single_thread_torch,
    tiny_controller_policy,
    training_batch,
)

from lerobot_mimicplay.constants import OBS_EFFECTOR_POSITION, OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT, OBS_ROBOT_STATE
from lerobot_mimicplay.policies.mimicplay.processor_mimicplay import (
    PACKED_LAYOUT_KEY,
    SPLIT_PACKED_STATE_STEP,
    SplitPackedStateStep,
)

TASK = "task_2"
PACKED = torch.arange(11, dtype=torch.float32)[None] + 0.5  # [state 8, effector 3], batch of one


def _split(step: SplitPackedStateStep, observation: dict) -> dict:
    from lerobot.processor import TransitionKey, create_transition

    out = step(create_transition(observation=observation, complementary_data={"task": [TASK]}))
    return {**out[TransitionKey.OBSERVATION], **out[TransitionKey.COMPLEMENTARY_DATA]}


# ------------------------------------------------------------------------------ the splitting step
def test_default_layout_is_state_then_effector():
    out = _split(SplitPackedStateStep(), {OBS_ROBOT_STATE: PACKED})
    assert torch.equal(out[OBS_ROBOT_STATE], PACKED[:, :8])
    assert torch.equal(out[OBS_EFFECTOR_POSITION], PACKED[:, 8:])
    assert out[PACKED_LAYOUT_KEY] == {"packed_state_indices": None, "packed_effector_indices": None}
    assert out["task"] == [TASK]


def test_explicit_layout_picks_the_named_positions_and_ignores_the_rest():
    packed = torch.arange(26, dtype=torch.float32).reshape(2, 13)  # e.g. joints first, 2 unused scalars
    effector, state = [0, 1, 2], [5, 6, 7, 8, 9, 10, 11, 12]
    out = _split(SplitPackedStateStep(state_indices=state, effector_indices=effector), {OBS_ROBOT_STATE: packed})
    assert torch.equal(out[OBS_ROBOT_STATE], packed[:, state])
    assert torch.equal(out[OBS_EFFECTOR_POSITION], packed[:, effector])


def test_wrong_sizes_are_clear_errors():
    with pytest.raises(ValueError, match=r"has 12 values.*packed_state_indices.*exactly 11 values"):
        _split(SplitPackedStateStep(), {OBS_ROBOT_STATE: torch.zeros(1, 12)})
    step = SplitPackedStateStep(state_indices=list(range(3, 11)), effector_indices=[11, 12, 13])
    with pytest.raises(ValueError, match=r"has 12 values.*need at least 14"):
        _split(step, {OBS_ROBOT_STATE: torch.zeros(1, 12)})
    with pytest.raises(ValueError, match=r"packed_state_indices needs 8 positions.*got 7"):
        SplitPackedStateStep(state_indices=list(range(7)), effector_indices=[8, 9, 10])
    with pytest.raises(ValueError, match=r"share the positions \[7\]"):
        SplitPackedStateStep(state_indices=list(range(8)), effector_indices=[7, 8, 9])


def test_config_refuses_bad_layouts():
    from lerobot_mimicplay.policies.mimicplay.configuration_mimicplay import MimicPlayConfig

    with pytest.raises(ValueError, match=r"packed_effector_indices needs 3 positions.*got 2"):
        MimicPlayConfig(packed_state_indices=list(range(8)), packed_effector_indices=[8, 9])
    with pytest.raises(ValueError, match="together"):
        MimicPlayConfig(packed_state_indices=list(range(8)))
    with pytest.raises(ValueError, match="non-negative integer"):
        MimicPlayConfig(packed_state_indices=list(range(8)), packed_effector_indices=[8, 9, -1])


def test_batches_with_separate_keys_pass_through_unchanged():
    step = SplitPackedStateStep()
    separate = {OBS_ROBOT_STATE: PACKED, OBS_EFFECTOR_POSITION: torch.ones(1, 3)}  # effector given: no split
    out = _split(step, separate)
    assert out[OBS_ROBOT_STATE] is separate[OBS_ROBOT_STATE] and out[OBS_EFFECTOR_POSITION] is separate[OBS_EFFECTOR_POSITION]
    assert PACKED_LAYOUT_KEY not in out
    window = {OBS_ROBOT_STATE: torch.zeros(2, 3, 8)}  # the contract's state, no effector: the policy says so
    assert _split(step, window)[OBS_ROBOT_STATE] is window[OBS_ROBOT_STATE]


@pytest.fixture(scope="module")
def policy(robot_demos_root, planner_checkpoint):
    torch.manual_seed(0)
    return tiny_controller_policy(robot_demos_root, planner_path=str(planner_checkpoint)).eval()


def _save_processors(policy, dataset_root, folder):
    """Both processor pipelines of `policy` with the dataset's statistics, saved in `folder` the way
    lerobot-train saves them; returns the pre-processor."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors

    stats = LeRobotDatasetMetadata(f"local/{dataset_root.name}", root=dataset_root).stats
    preprocessor, postprocessor = make_pre_post_processors(policy.config, dataset_stats=stats)
    preprocessor.save_pretrained(folder)
    postprocessor.save_pretrained(folder)
    return preprocessor


def test_saved_preprocessor_splits_and_normalises_a_packed_state(policy, robot_demos_root, tmp_path):
    """The step survives save/load of policy_preprocessor.json, and the split state is normalised
    exactly like the separate key of a training batch (the effector position stays in metres)."""
    from lerobot.policies.factory import make_pre_post_processors

    made = _save_processors(policy, robot_demos_root, tmp_path)
    loaded, _ = make_pre_post_processors(policy.config, pretrained_path=str(tmp_path))
    assert [s.__class__ for s in loaded.steps] == [s.__class__ for s in made.steps]
    step = next(s for s in loaded.steps if isinstance(s, SplitPackedStateStep))
    assert step.state_dim == 8 and step.state_indices is None

    images = {key: torch.rand(1, 3, 32, 32) for key in policy.config.image_features}
    packed = loaded({**images, OBS_ROBOT_STATE: PACKED.clone(), "task": TASK})
    separate = loaded({**images, OBS_ROBOT_STATE: PACKED[:, :8].clone(), OBS_EFFECTOR_POSITION: PACKED[:, 8:].clone(),
                       "task": TASK})
    assert torch.allclose(packed[OBS_ROBOT_STATE], separate[OBS_ROBOT_STATE])
    assert not torch.allclose(packed[OBS_ROBOT_STATE], PACKED[:, :8])  # normalised
    assert torch.equal(packed[OBS_EFFECTOR_POSITION], PACKED[:, 8:])  # not normalised


def test_policy_refuses_a_layout_override_the_saved_step_does_not_know(policy, robot_demos_root):
    obs = observation_from_window(training_batch(policy, robot_demos_root, batch_size=1))
    obs[PACKED_LAYOUT_KEY] = {"packed_state_indices": None, "packed_effector_indices": None}
    policy.config.packed_state_indices, policy.config.packed_effector_indices = list(range(3, 11)), [0, 1, 2]
    try:
        with pytest.raises(ValueError, match=rf"does not pass --policy.\* overrides.*{SPLIT_PACKED_STATE_STEP}"):
            policy.select_action(obs)
    finally:
        policy.config.packed_state_indices = policy.config.packed_effector_indices = None
    del obs[OBS_EFFECTOR_POSITION]
    with pytest.raises(ValueError, match=rf"packed after the state.*{SPLIT_PACKED_STATE_STEP}"):
        policy.select_action(obs)


# ------------------------------------------------------------------------------ the sim robot's names
def test_kitchen_robot_names_scalars_for_rollout_only_when_asked():
    from lerobot_mimicplay.record.config_kitchen_robot import MimicPlayKitchenRobotConfig
    from lerobot_mimicplay.record.kitchen_robot import MimicPlayKitchenRobot

    record = MimicPlayKitchenRobot(MimicPlayKitchenRobotConfig(task=TASK))
    assert "tcp_x" in record.observation_features and "dx" in record.action_features  # lerobot-record's names
    robot = MimicPlayKitchenRobot(MimicPlayKitchenRobotConfig(task=TASK, rollout_names=True))
    # What LeRobot 0.6.1's rollout keeps (rollout/context.py): cameras and .pos/.vel scalars, in order.
    routed = [k for k, v in robot.observation_features.items() if v is float and k.endswith((".pos", ".vel"))]
    assert routed == ["tcp_x.pos", "tcp_y.pos", "tcp_z.pos", "tcp_qw.pos", "tcp_qx.pos", "tcp_qy.pos", "tcp_qz.pos",
                      "gripper_opening.pos", "effector_x.pos", "effector_y.pos", "effector_z.pos"]
    assert list(robot.action_features) == ["dx.vel", "dy.vel", "dz.vel", "drx.vel", "dry.vel", "drz.vel", "gripper.vel"]
    with pytest.raises(ValueError, match="action_mode=ee_7d"):
        MimicPlayKitchenRobot(MimicPlayKitchenRobotConfig(task=TASK, rollout_names=True, action_mode="ee_delta_xyz"))


# ------------------------------------------------------------------------------ lerobot-rollout, end to end
@pytest.fixture(scope="module")
def human_prompt_root(tmp_path_factory):
    """A real human-video prompt of task_2 from the simulated hand, at the policy's 32 px (~15 s)."""
    root = tmp_path_factory.mktemp("prompts")
    result = subprocess.run(
        [str(VENV_BIN / "mimicplay-generate"), "prompts", "--root", str(root), "--tasks", TASK,
         "--sources", "human", "--image-size", "32"],
        capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return root / "human"


@pytest.fixture(scope="module")
def checkpoint(policy, robot_demos_root, tmp_path_factory):
    """A stage-2 checkpoint folder as lerobot-train saves it (config, weights, both processors), with no
    prompt dataset in its config: the rollout must get it from `--policy.prompt_dataset_root`."""
    folder = tmp_path_factory.mktemp("controller") / "pretrained_model"
    policy.save_pretrained(folder)
    _save_processors(policy, robot_demos_root, folder)
    return folder


SIM_ROBOT = ["--robot.type=mimicplay_kitchen_sim", "--robot.id=kitchen", f"--robot.task={TASK}", "--robot.image_size=32",
             "--robot.rollout_names=true"]


def _rollout(console_script, checkpoint, prompt_root, task: str, duration: float, cwd,
             robot: list[str] = SIM_ROBOT, return_to_start: bool = False) -> subprocess.CompletedProcess:
    command = [
        console_script("lerobot-rollout"), *robot,
        f"--policy.path={checkpoint}", f"--policy.prompt_dataset_root={prompt_root}", "--device=cpu",
        f"--task={task}", f"--duration={duration}", "--fps=20", "--strategy.type=base",
        f"--return_to_initial_position={str(return_to_start).lower()}", "--play_sounds=false",
    ]
    tests = os.path.dirname(os.path.abspath(__file__))  # fake_joint_robot, for --robot.inner_module
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join(p for p in (tests, os.environ.get("PYTHONPATH")) if p)}
    return subprocess.run(command, capture_output=True, text=True, timeout=300, env=env, cwd=cwd)


def test_prompt_library_finds_generated_prompts_by_task_name_and_description(human_prompt_root):
    from lerobot_mimicplay.envs.tasks import get_task
    from lerobot_mimicplay.policies.mimicplay.prompting import PromptLibrary

    library = PromptLibrary(human_prompt_root, None, [OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT], OBS_EFFECTOR_POSITION)
    description = get_task(TASK).description
    assert library.episode_for(TASK) == library.episode_for(description) == library.episode_for(f" {TASK.upper()} ") == 0
    assert set(library.known_tasks()) == {TASK, description}


def test_lerobot_rollout_drives_the_sim_kitchen_with_a_human_prompt(console_script, checkpoint, human_prompt_root,
                                                                      tmp_path):
    result = _rollout(console_script, checkpoint, human_prompt_root, TASK, duration=4, cwd=tmp_path)
    log = result.stdout + result.stderr
    assert result.returncode == 0, log[-4000:]
    assert "Captured initial robot position (11 keys)" in log  # the 11 packed scalars reached rollout
    actions, travelled = re.search(r"kitchen MimicPlayKitchenRobot: (\d+) actions applied since connect; "
                                   r"the TCP travelled ([\d.]+) m", log).groups()
    assert int(actions) >= 2 and float(travelled) > 0.0, log[-2000:]


def test_lerobot_rollout_refuses_a_task_without_prompt(console_script, checkpoint, human_prompt_root, tmp_path):
    result = _rollout(console_script, checkpoint, human_prompt_root, "make coffee", duration=2, cwd=tmp_path)
    assert result.returncode != 0
    assert "UnknownTaskError: No prompt video for task 'make coffee'" in result.stderr
    assert "Known tasks:" in result.stderr and TASK in result.stderr


def test_lerobot_rollout_drives_a_joint_space_robot_through_the_ee_bridge(console_script, checkpoint, human_prompt_root,
                                                                         tmp_path):
    """A driver with joints only (fake_joint_robot.py) behind `mimicplay_ee_bridge`: forward kinematics
    gives the policy its 11 scalars, inverse kinematics turns its end-effector actions into joints,
    and LeRobot's return to the start pose at the end is followed."""
    import json

    import numpy as np
    from fake_joint_robot import export_franka_model, franka_layout, home_degrees, write_layout

    from lerobot_mimicplay.record.kinematics import MujocoKinematics

    layout = write_layout(tmp_path, franka_layout(export_franka_model(tmp_path)))
    robot = ["--robot.type=mimicplay_ee_bridge", "--robot.id=arm", f"--robot.layout={layout}",
             '--robot.inner={"type": "fake_joint_franka"}', "--robot.inner_module=fake_joint_robot",
             f"--robot.calibration_dir={tmp_path / 'calibration'}"]
    result = _rollout(console_script, checkpoint, human_prompt_root, TASK, duration=4, cwd=tmp_path, robot=robot,
                      return_to_start=True)
    log = result.stdout + result.stderr
    assert result.returncode == 0, log[-4000:]
    assert "Captured initial robot position (11 keys)" in log and "Could not return" not in log
    actions, joints, farthest = re.search(
        r"fake_joint_franka: (\d+) actions applied; joints (\[[^\]]*\]); farthest from the start ([\d.]+)", log).groups()
    assert int(actions) >= 2 + 100, log[-2000:]  # the policy's, then LeRobot's return: 150 pose targets at 50 fps
    assert float(farthest) > 1e-3  # the joints moved
    kinematics = MujocoKinematics(layout.parent / "franka.xml", [f"robot:panda0_joint{i}" for i in range(1, 8)],
                                  "end_effector", units="deg")
    back, home = kinematics.poses(np.array([json.loads(joints), home_degrees()]))[0]
    np.testing.assert_allclose(back, home, atol=2e-3)  # the TCP is back where it started
