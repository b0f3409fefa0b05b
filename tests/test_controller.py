"""Stage 2 (`mimicplay`): training forward, planner-feature reuse, checkpoints, baselines."""

from __future__ import annotations

import json
import logging
import shutil

import pytest
import torch
from policy_data import (  # noqa: F401  (fixtures)
    single_thread_torch,
    TINY_CONTROLLER,
    human_play_root,
    load_benchmark,
    observation_from_window,
    planner_checkpoint,
    preprocessed,
    prompts_root,
    robot_demos_root,
    saved_controller_checkpoint,
    tiny_controller_policy,
    training_batch,
)

from lerobot_mimicplay.constants import OBS_EFFECTOR_POSITION, OBS_ROBOT_STATE
from lerobot_mimicplay.hub import LocalPathError
from lerobot_mimicplay.policies.mimicplay.configuration_mimicplay import MimicPlayConfig, StepDecaySchedulerConfig
from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import MimicPlayPolicy, window_frame_indices


@pytest.fixture
def controller(robot_demos_root, planner_checkpoint, prompts_root):
    torch.manual_seed(0)
    return tiny_controller_policy(
        robot_demos_root, planner_path=str(planner_checkpoint), prompt_dataset_root=str(prompts_root)
    )


def test_forward_shapes_and_frozen_planner(controller, robot_demos_root):
    batch = training_batch(controller, robot_demos_root, batch_size=4)
    t = TINY_CONTROLLER["context_length"]
    assert batch["observation.images.wrist"].shape[:2] == (4, t)
    loss, info = controller(batch)
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()
    assert all(p.grad is None for p in controller.planner.parameters())
    assert controller.wrist_encoder.project.weight.grad is not None
    trainable = {id(p) for p in controller.get_optim_params()}
    assert not any(id(p) in trainable for p in controller.planner.parameters())
    controller.train()
    assert not controller.planner.training  # stays in eval mode (BatchNorm statistics fixed)
    per_sample, _ = controller(batch, reduction="none")
    assert per_sample.shape == (4,)


@pytest.mark.parametrize("reuse", ["batch", "cache"])
def test_feature_reuse_gives_the_same_loss_as_recomputing(robot_demos_root, planner_checkpoint, reuse):
    torch.manual_seed(0)
    straightforward = tiny_controller_policy(
        robot_demos_root, planner_path=str(planner_checkpoint), planner_feature_reuse="none", dropout=0.0
    )
    reusing = tiny_controller_policy(
        robot_demos_root, planner_path=str(planner_checkpoint), planner_feature_reuse=reuse, dropout=0.0
    )
    reusing.load_state_dict(straightforward.state_dict())
    for seed in (1, 2):
        batch = training_batch(straightforward, robot_demos_root, batch_size=4, seed=seed)
        torch.manual_seed(seed)
        expected, info_none = straightforward(batch)
        torch.manual_seed(seed)
        got, info_reuse = reusing(batch)
        torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-4)
        assert info_reuse["planner_frames_encoded"] <= info_none["planner_frames_encoded"]


def test_cache_encodes_each_frame_once(controller, robot_demos_root):
    batch = training_batch(controller, robot_demos_root, batch_size=4, seed=5)
    torch.manual_seed(0)
    _, first = controller(batch)
    torch.manual_seed(0)
    _, second = controller(batch)
    assert first["planner_frames_encoded"] > 0 and second["planner_frames_encoded"] == 0
    cache = next(iter(controller._caches.values()))
    assert cache.hits > 0 and cache.filled.sum().item() == first["planner_frames_encoded"]


def test_padding_at_episode_start_is_not_supervised(controller, robot_demos_root):
    batch = training_batch(controller, robot_demos_root, batch_size=8, seed=0)
    pad = batch["action_is_pad"].clone()
    pad[0, 0] = True
    batch["action_is_pad"] = pad
    torch.manual_seed(0)
    base, _ = controller(batch)
    batch["action"] = batch["action"].clone()
    batch["action"][0, 0] += 5.0  # a padded target: must not matter
    torch.manual_seed(0)
    moved, _ = controller(batch)
    assert base.item() == pytest.approx(moved.item(), rel=1e-5)


def test_effector_stays_in_metres_and_state_is_normalised(controller, robot_demos_root):
    from lerobot.datasets import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    dataset = LeRobotDataset("local/robot_demos", root=robot_demos_root)
    pre, _ = make_pre_post_processors(controller.config, dataset_stats=dataset.meta.stats)
    sample = dataset[3]
    out = pre({OBS_EFFECTOR_POSITION: sample[OBS_EFFECTOR_POSITION], OBS_ROBOT_STATE: sample[OBS_ROBOT_STATE]})
    torch.testing.assert_close(out[OBS_EFFECTOR_POSITION].reshape(-1), sample[OBS_EFFECTOR_POSITION])
    assert not torch.allclose(out[OBS_ROBOT_STATE].reshape(-1), sample[OBS_ROBOT_STATE])
    assert out[OBS_ROBOT_STATE].abs().max() <= 1.0 + 1e-5


def test_save_load_round_trip_gives_identical_actions(controller, robot_demos_root, tmp_path):
    batch = training_batch(controller, robot_demos_root, batch_size=2, seed=4)
    controller.eval()
    obs = observation_from_window(batch)
    actions = [controller.select_action(obs) for _ in range(4)]
    controller.save_pretrained(tmp_path / "ckpt")
    loaded = MimicPlayPolicy.from_pretrained(tmp_path / "ckpt")
    loaded.reset()
    for expected in actions:
        assert torch.equal(loaded.select_action(obs), expected)
    assert actions[0].shape == (2, 7)


def test_folder_copied_elsewhere_loads_and_acts_without_the_planner(
    robot_demos_root, planner_checkpoint, prompts_root, tmp_path
):
    """The stage-2 folder is self-contained: the planner's config and weights travel inside it."""
    planner_copy = tmp_path / "planner_copy"
    shutil.copytree(planner_checkpoint, planner_copy)
    torch.manual_seed(0)
    policy = tiny_controller_policy(robot_demos_root, planner_path=str(planner_copy), prompt_dataset_root=str(prompts_root))
    policy.save_pretrained(tmp_path / "train_machine" / "ckpt")
    shutil.rmtree(planner_copy)  # the planner folder is gone on the "other machine"
    moved = tmp_path / "other_machine" / "ckpt"
    shutil.copytree(tmp_path / "train_machine" / "ckpt", moved)
    shutil.rmtree(tmp_path / "train_machine")
    config = json.loads((moved / "config.json").read_text())
    assert config["planner_config"]["type"] == "mimicplay_planner"
    loaded = MimicPlayPolicy.from_pretrained(moved)
    batch = training_batch(loaded, robot_demos_root, batch_size=2, seed=1)
    policy.eval()
    policy.reset()
    obs = observation_from_window(batch)
    assert torch.equal(loaded.select_action(obs), policy.select_action(obs))
    for name, tensor in policy.planner.state_dict().items():
        assert torch.equal(loaded.planner.state_dict()[name], tensor)


def test_checkpoint_missing_planner_weights_is_an_error(controller, tmp_path):
    from safetensors.torch import load_file, save_file

    controller.save_pretrained(tmp_path / "ckpt")
    state = load_file(str(tmp_path / "ckpt" / "model.safetensors"))
    save_file({k: v for k, v in state.items() if not k.startswith("planner.")}, str(tmp_path / "ckpt" / "model.safetensors"))
    with pytest.raises(RuntimeError, match="planner"):
        MimicPlayPolicy.from_pretrained(tmp_path / "ckpt")


def test_wrong_paths_give_clear_errors(robot_demos_root, tmp_path):
    with pytest.raises(ValueError, match="planner_path"):
        tiny_controller_policy(robot_demos_root)
    with pytest.raises(LocalPathError, match="stage-1 planner checkpoint"):
        tiny_controller_policy(robot_demos_root, planner_path=str(tmp_path / "nowhere"))
    with pytest.raises(LocalPathError, match="Hub id"):
        MimicPlayPolicy.from_pretrained("someone/mimicplay-kitchen")


def test_stage_two_checkpoint_is_not_a_planner(controller, robot_demos_root, tmp_path):
    controller.save_pretrained(tmp_path / "stage2")
    with pytest.raises(ValueError, match="stage-1"):
        tiny_controller_policy(robot_demos_root, planner_path=str(tmp_path / "stage2"))


def test_gc_bc_baseline_trains_its_goal_encoders_end_to_end(robot_demos_root, prompts_root):
    torch.manual_seed(0)
    policy = tiny_controller_policy(robot_demos_root, use_planner=False, prompt_dataset_root=str(prompts_root))
    assert policy.planner is None and policy.config.planner_config is None
    batch = training_batch(policy, robot_demos_root, batch_size=2)
    loss, _ = policy(batch)
    loss.backward()
    assert policy.goal_encoders["observation_images_left"].project.weight.grad.abs().sum() > 0
    policy.eval()
    assert policy.select_action(observation_from_window(batch)).shape == (2, 7)


def assert_only_the_last_frames_get_gradient(policy, batch, key: str, grad_frames: int | None) -> None:
    """A training loss reaches the images under `key` in the last `grad_frames` window frames only (all if None)."""
    images = batch[key].clone().requires_grad_(True)
    loss, _ = policy({**batch, key: images})
    loss.backward()
    per_frame = images.grad.abs().flatten(2).sum(-1)  # (B, T)
    t = TINY_CONTROLLER["context_length"]
    trained = t if grad_frames is None else grad_frames
    assert (per_frame[:, t - trained :] > 0).all()
    assert (per_frame[:, : t - trained] == 0).all()


@pytest.mark.parametrize("grad_frames", [None, 2])
def test_gc_bc_view_encoders_learn_through_the_last_frames_only_when_asked(robot_demos_root, prompts_root, grad_frames):
    torch.manual_seed(0)
    policy = tiny_controller_policy(robot_demos_root, use_planner=False, prompt_dataset_root=str(prompts_root),
                                    conditioning_grad_frames=grad_frames)
    batch = training_batch(policy, robot_demos_root, batch_size=2)
    assert_only_the_last_frames_get_gradient(policy, batch, "observation.images.left", grad_frames)
    assert policy.goal_encoders["observation_images_left"].project.weight.grad.abs().sum() > 0

    if grad_frames is None:
        return
    # Where BatchNorm and dropout do not depend on the batch split (eval mode), the loss is the same.
    reference = tiny_controller_policy(robot_demos_root, use_planner=False, prompt_dataset_root=str(prompts_root))
    reference.load_state_dict(policy.state_dict())
    policy.eval(), reference.eval()
    losses = []
    for model in (policy, reference):
        torch.manual_seed(1)  # the same sampled goal frames
        losses.append(model(batch)[0])
    torch.testing.assert_close(losses[0], losses[1])


def test_conditioning_grad_frames_is_for_gc_bc_and_must_fit_the_window():
    with pytest.raises(ValueError, match="conditioning_grad_frames applies to GC-BC"):
        MimicPlayConfig(conditioning_grad_frames=2)
    with pytest.raises(ValueError, match="conditioning_grad_frames must be between 1 and context_length"):
        MimicPlayConfig(use_planner=False, context_length=4, conditioning_grad_frames=5)


def test_fused_inference_encoders_match_the_trained_ones(controller, robot_demos_root):
    batch = training_batch(controller, robot_demos_root, batch_size=2, seed=2)
    obs = observation_from_window(batch)
    controller.eval()
    controller.config.inference_acceleration = "none"
    plain = controller.select_action(obs)
    controller.reset()
    controller.config.inference_acceleration = "fused"
    controller._invalidate_inference_state()
    fused = controller.select_action(obs)
    torch.testing.assert_close(fused, plain, rtol=1e-3, atol=1e-3)
    assert controller._stand_ins["infer"]["wrist"] is not controller.wrist_encoder


def test_step_decay_schedule():
    model = torch.nn.Linear(1, 1)
    optimizer = torch.optim.SGD(model.parameters(), lr=1.0)
    scheduler = StepDecaySchedulerConfig().build(optimizer, num_training_steps=100)
    lrs = []
    for _ in range(100):
        lrs.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    assert lrs[0] == 1.0 and lrs[29] == 1.0 and lrs[30] == pytest.approx(0.1) and lrs[60] == pytest.approx(0.01)
    assert MimicPlayConfig(device="cpu").get_scheduler_preset().milestones == [0.3, 0.6]


def test_paper_size_controller_shapes(planner_checkpoint):
    from lerobot.configs import FeatureType, PolicyFeature

    config = MimicPlayConfig(device="cpu", use_planner=False)
    config.input_features = {
        k: PolicyFeature(FeatureType.VISUAL, (3, 84, 84))
        for k in ("observation.images.left", "observation.images.right", "observation.images.wrist")
    } | {OBS_ROBOT_STATE: PolicyFeature(FeatureType.STATE, (8,))}
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (7,))}
    policy = MimicPlayPolicy(config)
    assert policy.transformer.block_size == 10 and len(policy.transformer.blocks) == 4
    assert policy.token.out_features == 656 and policy.action_head.num_modes == 5
    assert policy.action_head.min_std == 0.01


def test_last_position_shortcut_equals_the_full_transformer():
    from lerobot_mimicplay.policies.mimicplay.gpt import CausalTransformer

    torch.manual_seed(0)
    transformer = CausalTransformer(block_size=6, n_layer=3, n_head=2, n_embd=16, dropout=0.1).eval()
    tokens = torch.randn(3, 6, 16)
    full = transformer(tokens)
    torch.testing.assert_close(transformer(tokens, last_only=True)[:, -1], full[:, -1], rtol=1e-5, atol=1e-5)
    # causality: the first positions do not see later tokens
    changed = tokens.clone()
    changed[:, -1] += 1.0
    torch.testing.assert_close(transformer(changed)[:, :-1], full[:, :-1])


@pytest.mark.slow
def test_compiled_inference_matches_the_trained_modules(controller, robot_demos_root):
    """`inference_acceleration=compile` (TorchInductor) acts like the plain modules (slow: compiles)."""
    batch = training_batch(controller, robot_demos_root, batch_size=1, seed=2)
    obs = observation_from_window(batch)
    controller.eval()
    controller.config.inference_acceleration = "none"
    plain = [controller.select_action(obs) for _ in range(3)]
    controller.reset()
    controller.config.inference_acceleration = "compile"
    controller._invalidate_inference_state()
    with torch.inference_mode():
        compiled = [controller.select_action(obs) for _ in range(3)]
    for a, b in zip(compiled, plain):
        torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-3)


def test_a_few_steps_reduce_the_action_loss(controller, robot_demos_root):
    batch = training_batch(controller, robot_demos_root, batch_size=4, seed=6)
    optimizer = torch.optim.Adam(controller.get_optim_params(), lr=3e-3)
    losses = []
    for _ in range(8):
        controller.train()
        torch.manual_seed(7)  # same goals and dropout each step: a pure fit of one batch
        loss, _ = controller(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] - 1.0


@pytest.mark.parametrize("grad_frames", [None, 2])
def test_wrist_encoder_learns_through_the_last_frames_only_when_asked(robot_demos_root, planner_checkpoint, grad_frames):
    torch.manual_seed(0)
    policy = tiny_controller_policy(robot_demos_root, planner_path=str(planner_checkpoint), wrist_grad_frames=grad_frames)
    batch = training_batch(policy, robot_demos_root, batch_size=3)
    assert_only_the_last_frames_get_gradient(policy, batch, "observation.images.wrist", grad_frames)
    assert policy.wrist_encoder.project.weight.grad.abs().sum() > 0


def test_wrist_images_are_shifted_in_training_only(robot_demos_root, planner_checkpoint):
    torch.manual_seed(0)
    policy = tiny_controller_policy(robot_demos_root, planner_path=str(planner_checkpoint), wrist_random_shift_px=2)
    batch = training_batch(policy, robot_demos_root, batch_size=3)
    seen = []
    hook = policy.wrist_encoder.register_forward_pre_hook(lambda module, args: seen.append(args[0].detach()))
    try:
        policy.train()
        policy(batch)
        shifted = torch.cat(seen)
        seen.clear()
        policy.eval()
        with torch.no_grad():
            policy(batch)
        plain = torch.cat(seen)
    finally:
        hook.remove()
    original = batch["observation.images.wrist"].flatten(0, 1)
    assert torch.equal(plain.sort(0).values, original.sort(0).values)  # eval: the images as they are
    assert shifted.shape == original.shape and not torch.equal(shifted.sort(0).values, original.sort(0).values)
    with pytest.raises(ValueError, match="wrist_random_shift_px must be >= 0"):
        MimicPlayConfig(wrist_random_shift_px=-1)


def test_observation_dropout_leaves_some_windows_only_their_plan(robot_demos_root, planner_checkpoint):
    """A dropped window's loss does not depend on its wrist images or proprioception; a kept one's does;
    evaluation drops nothing."""
    policy = tiny_controller_policy(
        robot_demos_root, planner_path=str(planner_checkpoint), dropout=0.0, observation_dropout=0.5
    )
    batch = training_batch(policy, robot_demos_root, batch_size=8, seed=1)
    changed = {
        **batch,
        "observation.images.wrist": batch["observation.images.wrist"].flip(-1),
        OBS_ROBOT_STATE: batch[OBS_ROBOT_STATE] + 0.5,
    }

    def per_window(inputs):
        torch.manual_seed(7)  # the same goals and the same dropped windows in both calls
        with torch.no_grad():
            return policy(inputs, reduction="none")

    policy.train()
    (plain, info), (moved, _) = per_window(batch), per_window(changed)
    same = torch.isclose(plain, moved, rtol=0, atol=1e-6)
    assert 0 < info["observation_dropped"] < 8
    assert int(same.sum()) == info["observation_dropped"]  # exactly the dropped windows ignore the change
    policy.eval()
    (plain, info), (moved, _) = per_window(batch), per_window(changed)
    assert "observation_dropped" not in info
    assert not torch.isclose(plain, moved, rtol=0, atol=1e-6).any()
    with pytest.raises(ValueError, match="observation_dropout is the fraction"):
        MimicPlayConfig(observation_dropout=1.0)


def test_episode_start_weight_weighs_the_first_frames_of_each_episode_in_training(robot_demos_root, planner_checkpoint):
    """Training loss: the weighted mean of every position's NLL, weight 5 on the episode's first 3
    frames; the logged action_nll and evaluation keep every position alike."""
    from lerobot.utils.constants import ACTION

    from lerobot_mimicplay.policies.common.gmm import mixture_log_prob

    policy = tiny_controller_policy(
        robot_demos_root, planner_path=str(planner_checkpoint), dropout=0.0,
        episode_start_weight=5.0, episode_start_frames=3,
    )
    batch = training_batch(policy, robot_demos_root, batch_size=4, seed=2)
    assert "frame_index" not in batch  # LeRobot's pre-processor drops it: positions come from index
    first, end = policy._training_frames().episode_bounds(torch.zeros(4, dtype=torch.long))
    assert int(end[0] - first[0]) > 30
    batch["episode_index"] = torch.zeros(4, dtype=torch.long)  # episode 0's frames 0, 1, 4 and 30:
    batch["index"] = first + torch.tensor([0, 1, 4, 30])  # window positions -2..0, -1..1, 2..4, 28..30

    def run(function):
        torch.manual_seed(7)  # the same sampled goals in every call
        with torch.no_grad():
            return function(batch)

    policy.train()
    loss, info = run(policy)
    params, _ = run(policy.window_mixture)
    nll = -mixture_log_prob(params, batch[ACTION])
    keep = (~batch["action_is_pad"]).float()
    weight = torch.tensor([[1.0, 1.0, 5.0], [1.0, 5.0, 5.0], [5.0, 1.0, 1.0], [1.0, 1.0, 1.0]])  # 5 at 0 <= position < 3
    plain = (nll * keep).sum() / keep.sum()
    weighted = (nll * keep * weight).sum() / (keep * weight).sum()
    assert not torch.isclose(plain, weighted, rtol=0, atol=1e-4)  # the weights matter for this batch
    assert torch.isclose(loss, weighted, rtol=1e-5, atol=1e-5)
    assert info["action_nll"] == pytest.approx(plain.item(), abs=1e-5)
    policy.eval()
    loss, _ = run(policy)
    params, _ = run(policy.window_mixture)
    nll = -mixture_log_prob(params, batch[ACTION])
    assert torch.isclose(loss, (nll * keep).sum() / keep.sum(), rtol=1e-5, atol=1e-5)  # unweighted
    for bad in (0.0, float("nan")):
        with pytest.raises(ValueError, match="episode_start_weight is the loss weight"):
            MimicPlayConfig(episode_start_weight=bad)
    with pytest.raises(ValueError, match="episode_start_frames must be >= 1"):
        MimicPlayConfig(episode_start_frames=0)


def test_oracle_task_input_appends_the_goal_tasks_one_hot(robot_demos_root, planner_checkpoint, prompts_root, tmp_path):
    """The diagnostic one-hot: the training dataset's tasks in order, hot at the task of each window's
    goal frame (training, given goals) or of the prompt episode (select_action), saved with the policy."""
    import dataclasses

    from policy_data import TASKS

    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import GOAL_INDEX

    torch.manual_seed(0)
    plain = tiny_controller_policy(robot_demos_root, planner_path=str(planner_checkpoint))
    policy = tiny_controller_policy(
        robot_demos_root, planner_path=str(planner_checkpoint), prompt_dataset_root=str(prompts_root),
        oracle_task_input=True, dropout=0.0,
    )
    assert policy.config.oracle_tasks == sorted(TASKS)
    assert policy.token.in_features == plain.token.in_features + len(TASKS)
    seen: list[torch.Tensor] = []
    policy.token.register_forward_pre_hook(lambda module, args: seen.append(args[0][..., -len(TASKS):].clone()))

    policy.eval()
    batch = training_batch(policy, robot_demos_root, batch_size=4, seed=5)
    frames = policy._training_frames()
    starts, _ = frames.episode_bounds(torch.arange(len(TASKS)))
    goals = starts[torch.tensor([2, 0, 1, 2])]  # first frames of episodes 2, 0, 1, 2
    expected = torch.zeros(4, len(TASKS))
    for row, tasks in enumerate(frames.frame_tasks(goals)):
        expected[row, sorted(TASKS).index(tasks[0])] = 1.0
    assert len({tuple(r.tolist()) for r in expected}) == 3  # three different tasks among the goals
    with torch.no_grad():
        own, _ = policy({**batch, GOAL_INDEX: goals}, reduction="none")
    assert torch.equal(seen[-1], expected[:, None].expand_as(seen[-1]))  # every position, its window's goal task
    with torch.no_grad():
        policy.token.weight[:, -len(TASKS):] += torch.randn(policy.token.out_features, len(TASKS))  # reaches the action
        moved, _ = policy({**batch, GOAL_INDEX: goals}, reduction="none")
    assert not torch.allclose(own, moved)
    assert torch.equal(
        policy._with_oracle_task(torch.zeros(2, 5), [["not a trained task"], ["x", TASKS[1]]]),
        torch.tensor([[0.0] * 5 + [0.0, 0.0, 0.0], [0.0] * 5 + [0.0, 1.0, 0.0]]),
    )

    obs = observation_from_window(batch)
    policy.reset()
    actions = [policy.select_action(obs) for _ in range(2)]
    library = policy._prompt_library()
    for row, task in enumerate(obs["task"]):
        hot = sorted(TASKS).index(next(t for t in library.task_strings(library.episode_for(task)) if t in TASKS))
        step = seen[-1].reshape(len(obs["task"]), -1, len(TASKS))[row, -1]  # the newest step's token
        assert step.tolist() == [float(i == hot) for i in range(len(TASKS))]
    policy.save_pretrained(tmp_path / "oracle")
    loaded = MimicPlayPolicy.from_pretrained(tmp_path / "oracle")
    assert loaded.config.oracle_tasks == sorted(TASKS)
    loaded.reset()
    assert all(torch.equal(loaded.select_action(obs), expected_action) for expected_action in actions)
    with pytest.raises(ValueError, match="oracle_task_input=true needs its task list"):
        MimicPlayPolicy(dataclasses.replace(policy.config, oracle_tasks=[]))
    with pytest.raises(ValueError, match="oracle_tasks names a task twice"):
        MimicPlayConfig(oracle_tasks=["a", "a"])


def test_conditioning_to_head_gives_the_head_each_positions_plan(robot_demos_root, planner_checkpoint, tmp_path):
    """The head's extra input is the conditioning of the same position, so the plan reaches the
    action even where the transformer's output does not change; saved and loaded with the policy."""
    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import GOAL_INDEX

    torch.manual_seed(0)
    plain = tiny_controller_policy(robot_demos_root, planner_path=str(planner_checkpoint))
    policy = tiny_controller_policy(
        robot_demos_root, planner_path=str(planner_checkpoint), conditioning_to_head=True, dropout=0.0
    )
    plan_dim = policy.planner.config.latent_plan_dim
    first = policy.head[0]
    assert first.in_features == plain.head[0].in_features + plan_dim
    token_inputs: list[torch.Tensor] = []
    head_inputs: list[torch.Tensor] = []
    policy.token.register_forward_pre_hook(lambda module, args: token_inputs.append(args[0].clone()))
    first.register_forward_pre_hook(lambda module, args: head_inputs.append(args[0].clone()))
    policy.eval()
    batch = training_batch(policy, robot_demos_root, batch_size=4, seed=5)
    frames = policy._training_frames()
    starts, _ = frames.episode_bounds(torch.arange(3))
    goals = starts[torch.tensor([2, 0, 1, 2])]
    with torch.no_grad():
        policy({**batch, GOAL_INDEX: goals}, reduction="none")  # fills the two hooks
    assert torch.equal(head_inputs[-1][..., -plan_dim:], token_inputs[-1][..., -plan_dim:])  # c_t, position by position
    with torch.no_grad():
        policy.transformer.register_forward_hook(lambda module, args, out: torch.zeros_like(out))
        blind, _ = policy({**batch, GOAL_INDEX: goals}, reduction="none")
        other, _ = policy({**batch, GOAL_INDEX: goals.flip(0)}, reduction="none")
    assert not torch.allclose(blind, other)  # with the transformer's output fixed, the goal still moves the action
    policy.train()
    loss, _ = policy(batch)
    loss.backward()
    assert first.weight.grad[:, -plan_dim:].abs().sum() > 0
    policy.eval()
    policy.save_pretrained(tmp_path / "to_head")
    loaded = MimicPlayPolicy.from_pretrained(tmp_path / "to_head")
    assert loaded.config.conditioning_to_head and loaded.head[0].in_features == first.in_features


def test_goal_contrast_partners_are_of_another_task():
    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import contrast_partners

    tasks = [["a"], ["b"], ["a"], ["c"], ["a"]]
    for seed in range(5):
        partner, paired = contrast_partners(tasks, generator=torch.Generator().manual_seed(seed))
        assert paired.all()
        assert all(tasks[j] != tasks[i] for i, j in enumerate(partner.tolist()))
    seen = {int(contrast_partners(tasks, generator=torch.Generator().manual_seed(s))[0][0]) for s in range(20)}
    assert seen == {1, 3}  # drawn among every window of another task
    _, paired = contrast_partners([["a"], ["a"], ["a"]])
    assert not paired.any()  # one task in the batch: nothing to contrast
    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import goal_contrast_term

    nll = torch.randn(3, 4)
    term, per_window, gap = goal_contrast_term(nll, nll + 2.0, torch.zeros(3, 4))
    assert term.item() == 0.0 and gap == 0.0 and not per_window.any()  # no pair adds nothing
    term, _, gap = goal_contrast_term(nll, nll + 2.0, torch.ones(3, 4))
    assert term.item() == pytest.approx(torch.nn.functional.softplus(torch.tensor(-2.0)).item()) and gap == pytest.approx(2.0)


def test_goal_contrast_adds_the_logistic_loss_of_own_against_another_tasks_goal(robot_demos_root, planner_checkpoint):
    """In training the loss is the NLL plus w * mean softplus(NLL_own - NLL_other), NLL_other being the
    same windows scored with the goal of a window of another task; evaluation keeps the NLL alone."""
    from lerobot.utils.constants import ACTION

    from lerobot_mimicplay.policies.common.gmm import mixture_log_prob
    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import GOAL_INDEX, contrast_partners

    torch.manual_seed(0)
    policy = tiny_controller_policy(robot_demos_root, planner_path=str(planner_checkpoint), dropout=0.0, goal_contrast_weight=0.5)
    batch = training_batch(policy, robot_demos_root, batch_size=4, seed=5)
    frames = policy._training_frames()
    starts, _ = frames.episode_bounds(torch.arange(3))
    goals = starts[torch.tensor([2, 0, 1, 2])]  # episodes of three different tasks
    tasks = frames.frame_tasks(goals)
    assert tasks[0] == tasks[3] and len({tuple(t) for t in tasks}) == 3

    def nll_with(goal_index: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            params, _ = policy.window_mixture({**batch, GOAL_INDEX: goal_index})
        return -mixture_log_prob(params, batch[ACTION])

    policy.train()
    torch.manual_seed(3)
    with torch.no_grad():
        loss, info = policy({**batch, GOAL_INDEX: goals})
    torch.manual_seed(3)
    partner, paired = contrast_partners(tasks)
    assert paired.all()
    own, other = nll_with(goals), nll_with(goals[partner])
    keep = (~batch["action_is_pad"]).float()
    plain = (own * keep).sum() / keep.sum()
    term = (torch.nn.functional.softplus(own - other) * keep).sum() / keep.sum()
    assert not torch.allclose(own, other)  # the other goal changes the actions' likelihood
    assert torch.isclose(loss, plain + 0.5 * term, rtol=1e-5, atol=1e-5)
    assert info["action_nll"] == pytest.approx(plain.item(), abs=1e-5)
    assert info["goal_contrast"] == pytest.approx(term.item(), abs=1e-5)
    assert info["goal_contrast_gap"] == pytest.approx((((other - own) * keep).sum() / keep.sum()).item(), abs=1e-4)
    assert info["goal_contrast_pairs"] == 4.0
    policy.eval()
    with torch.no_grad():
        loss, info = policy({**batch, GOAL_INDEX: goals})
    assert torch.isclose(loss, (nll_with(goals) * keep).sum() / keep.sum(), rtol=1e-5, atol=1e-5)
    assert "goal_contrast" not in info
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="goal_contrast_weight is the weight"):
            MimicPlayConfig(goal_contrast_weight=bad)
    with pytest.raises(ValueError, match="needs use_planner=true"):
        MimicPlayConfig(goal_contrast_weight=1.0, use_planner=False)


def test_wrist_grad_frames_must_fit_the_window():
    with pytest.raises(ValueError, match="wrist_grad_frames must be between 1 and context_length"):
        MimicPlayConfig(context_length=4, wrist_grad_frames=5)


def test_a_goal_index_in_the_batch_replaces_the_sampled_goal(robot_demos_root, planner_checkpoint):
    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import GOAL_INDEX

    torch.manual_seed(0)
    policy = tiny_controller_policy(robot_demos_root, planner_path=str(planner_checkpoint), dropout=0.0)
    policy.eval()
    batch = training_batch(policy, robot_demos_root, batch_size=4, seed=3)
    index = batch["index"].reshape(-1)
    near, far = index.clone(), torch.zeros_like(index)  # each window's own frame / the first frame of the data
    with torch.no_grad():
        first, _ = policy({**batch, GOAL_INDEX: near}, reduction="none")
        again, _ = policy({**batch, GOAL_INDEX: near}, reduction="none")
        other, _ = policy({**batch, GOAL_INDEX: far}, reduction="none")
    assert torch.equal(first, again)  # no sampling left once the goals are given
    assert not torch.allclose(first, other)
    with pytest.raises(ValueError, match="one dataset frame index per window"):
        policy({**batch, GOAL_INDEX: index + 10_000})


def test_goal_use_diagnostic_swaps_goals_across_tasks(robot_demos_root, planner_checkpoint, tmp_path):
    import numpy as np

    script = load_benchmark("controller_goal_use")
    bounds = {0: (0, 10), 1: (10, 30), 2: (30, 40), 3: (40, 50)}
    tasks = {0: "a", 1: "a", 2: "b", 3: "c"}
    swapped = script.swapped_goals(np.array([0, 9, 20, 39, 45]), np.array([0, 0, 1, 2, 3]), bounds, tasks)
    # The same fraction of the next episode of another task (episode 1 is task a too); the last wraps around.
    assert swapped.tolist() == [30, 39, 35, 49, 5]
    # Windows spread over the whole dataset, or over the first frames of each episode.
    assert script.window_starts(bounds, 5, None).tolist() == [0, 12, 24, 37, 49]
    assert script.window_starts(bounds, 8, 5).tolist() == [0, 4, 10, 14, 30, 34, 40, 44]
    # Or over the frames after each subgoal but a task's last: counts rise at 3 and 7 in episode 0, whose
    # task has 2 subgoals (7 completes it), at 15, 20 and 25 in episode 1, of 4 subgoals (its last
    # completion is not stored); episodes 2 and 3 complete nothing.
    completed = np.zeros(50, dtype=np.int64)
    completed[3:7], completed[7:10] = 1, 2
    completed[15:20], completed[20:25], completed[25:30] = 1, 2, 3
    transitions = script.subgoal_transitions(completed, bounds, {0: 2, 1: 4, 2: 3, 3: 3})
    assert transitions.tolist() == [[3, 10], [15, 30], [20, 30], [25, 30]]  # (frame, its episode's end)
    transitions = transitions[:3]
    assert script.window_starts(bounds, 6, None, transitions, after_subgoal=20).tolist() == [3, 9, 15, 29, 20, 29]
    with pytest.raises(ValueError, match="subgoal other than the last"):
        script.window_starts(bounds, 6, None, transitions[:0], after_subgoal=20)

    folder = saved_controller_checkpoint(robot_demos_root, planner_checkpoint, tmp_path / "pretrained_model")
    loaded, loaded_pre = script.load_controller(folder)
    result = script.goal_use(loaded, loaded_pre, robot_demos_root, windows=12, batch_size=4, seed=0)
    assert result["windows"] == 12 and result["episodes"] >= 2
    assert np.isfinite([result["nll_own_goal"], result["nll_other_task_goal"]]).all()
    assert result["nll_gap"] == pytest.approx(result["nll_other_task_goal"] - result["nll_own_goal"])
    per_task = result["by_task"]
    assert len(per_task) >= 2 and sum(t["windows"] for t in per_task.values()) == 12
    assert all(t["trained"] for t in per_task.values())  # the controller trained on these very demos
    weighted = sum(t["windows"] * t["nll_gap"] for t in per_task.values()) / 12
    assert weighted == pytest.approx(result["nll_gap"])  # the tasks' windows make up the whole
    assert script.by_task(np.array([1.0, 2.0, 3.0]), np.array([2.0, 2.0, 5.0]), np.array(["b", "a", "b"])) == {
        "a": {"windows": 1, "nll_own_goal": 2.0, "nll_other_task_goal": 2.0, "nll_gap": 0.0,
              "windows_worse_with_other_goal": 0.0},
        "b": {"windows": 2, "nll_own_goal": 2.0, "nll_other_task_goal": 3.5, "nll_gap": 1.5,
              "windows_worse_with_other_goal": 1.0},
    }
    with pytest.raises(ValueError, match="no 'subgoals_completed' feature"):  # these tiny demos record none
        script.goal_use(loaded, loaded_pre, robot_demos_root, windows=12, batch_size=4, seed=0, after_subgoal=10)


def _window_of(policy, batch) -> torch.Tensor:
    """The dataset frame index of every window position, as forward computes it."""
    frames = policy._training_frames()
    index = batch["index"].reshape(-1).long()
    start, _ = frames.episode_bounds(batch["episode_index"].reshape(-1))
    return window_frame_indices(index, start, policy.config.context_length)


def test_wrist_encoder_freezes_after_its_training_steps(robot_demos_root, planner_checkpoint, tmp_path):
    torch.manual_seed(0)
    policy = tiny_controller_policy(
        robot_demos_root, planner_path=str(planner_checkpoint), wrist_encoder_train_steps=2, dropout=0.0
    )
    batches = [training_batch(policy, robot_demos_root, batch_size=4, seed=s) for s in (1, 2, 3)]
    batches.append(batches[-1])  # the last batch twice: its second pass finds every frame cached
    optimizer = torch.optim.Adam(policy.get_optim_params(), lr=1e-2)
    wrist_moved, token_moved, encoded = [], [], []
    for batch in batches:
        wrist_before = policy.wrist_encoder.project.weight.detach().clone()
        token_before = policy.token.weight.detach().clone()
        policy.train()
        loss, info = policy(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        wrist_moved.append(not torch.equal(wrist_before, policy.wrist_encoder.project.weight))
        token_moved.append(not torch.equal(token_before, policy.token.weight))
        encoded.append(info["wrist_frames_encoded"])
    assert wrist_moved == [True, True, False, False]
    assert token_moved == [True, True, True, True]
    assert int(policy.wrist_encoder_steps) == 2 and policy.wrist_encoder_frozen
    policy.train()
    assert not policy.wrist_encoder.training  # BatchNorm statistics fixed from the freeze on
    t = TINY_CONTROLLER["context_length"]
    assert encoded[:2] == [4 * t, 4 * t]  # trained: every window frame through the encoder
    assert 0 < encoded[2] <= 4 * t and encoded[3] == 0

    policy.save_pretrained(tmp_path / "frozen")
    loaded = MimicPlayPolicy.from_pretrained(tmp_path / "frozen")
    assert int(loaded.wrist_encoder_steps) == 2 and loaded.wrist_encoder_frozen
    loaded.train()
    assert not loaded.wrist_encoder.training


def test_cached_wrist_features_are_the_frozen_encoders_output(robot_demos_root, planner_checkpoint):
    torch.manual_seed(0)
    policy = tiny_controller_policy(robot_demos_root, planner_path=str(planner_checkpoint), wrist_encoder_train_steps=0)
    policy.train()
    frames = policy._training_frames()
    first, second = (training_batch(policy, robot_demos_root, batch_size=6, seed=s) for s in (4, 5))
    key = "observation.images.wrist"
    policy._wrist_window_features(first[key], _window_of(policy, first), frames)  # fills the cache
    cached, encoded = policy._wrist_window_features(second[key], _window_of(policy, second), frames)
    with torch.no_grad():
        direct = policy.wrist_encoder(second[key].flatten(0, 1)).unflatten(0, cached.shape[:2])
    assert encoded < cached.shape[0] * cached.shape[1]  # some frames came from the first batch's pass
    torch.testing.assert_close(cached, direct, atol=1e-4, rtol=1e-4)


def _train_two_steps_and_checkpoint(robot_demos_root, planner_checkpoint, folder, **overrides):
    """A tiny controller with a frozen wrist encoder whose two training steps fill both feature
    caches, saved as lerobot-train saves a checkpoint; the batches and their losses."""
    torch.manual_seed(0)
    policy = tiny_controller_policy(
        robot_demos_root, planner_path=str(planner_checkpoint), wrist_encoder_train_steps=0, dropout=0.0, **overrides
    )
    policy.train()
    batches = [training_batch(policy, robot_demos_root, batch_size=4, seed=s) for s in (1, 2)]
    losses = []
    for seed, batch in enumerate(batches):
        torch.manual_seed(seed)
        losses.append(policy(batch)[0].item())
    policy.save_pretrained(folder)
    return policy, batches, losses


def _resumed(folder, robot_demos_root):
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(f"local/{robot_demos_root.name}", root=robot_demos_root)
    policy = MimicPlayPolicy.from_pretrained(folder, dataset_meta=meta)
    policy.train()
    return policy


def test_a_checkpoints_feature_caches_are_saved_beside_it_and_read_back_on_resume(
    robot_demos_root, planner_checkpoint, tmp_path, caplog
):
    folder = tmp_path / "run" / "checkpoints" / "000002" / "pretrained_model"
    trained, batches, losses = _train_two_steps_and_checkpoint(robot_demos_root, planner_checkpoint, folder)
    caches = folder.parent / "feature_cache"
    assert sorted(p.name for p in caches.iterdir()) == ["planner.safetensors", "wrist.safetensors"]
    trained.save_pretrained(tmp_path / "exported")  # not a training checkpoint: no caches, same model files
    assert not (tmp_path / "feature_cache").exists()
    assert sorted(p.name for p in folder.iterdir()) == sorted(p.name for p in (tmp_path / "exported").iterdir())

    with caplog.at_level(logging.INFO, logger="lerobot_mimicplay"):
        resumed = _resumed(folder, robot_demos_root)
        for seed, batch in enumerate(batches):
            torch.manual_seed(seed)
            loss, info = resumed(batch)
            assert info["planner_frames_encoded"] == 0 and info["wrist_frames_encoded"] == 0  # all from the files
            assert loss.item() == pytest.approx(losses[seed], rel=1e-5, abs=1e-5)
    assert "planner feature cache resumed" in caplog.text and "wrist feature cache resumed" in caplog.text
    for name, cache in (("planner", resumed._caches), ("wrist", resumed._wrist_caches)):
        before = (trained._caches if name == "planner" else trained._wrist_caches)[str(robot_demos_root)]
        torch.testing.assert_close(next(iter(cache.values())).features, before.features)


def test_a_feature_cache_that_no_longer_matches_is_not_used(robot_demos_root, planner_checkpoint, tmp_path, caplog):
    from safetensors.torch import load_file, save_file

    folder = tmp_path / "run" / "checkpoints" / "000002" / "pretrained_model"
    _, batches, _ = _train_two_steps_and_checkpoint(robot_demos_root, planner_checkpoint, folder)
    path = folder.parent / "feature_cache" / "planner.safetensors"
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as file:
        metadata = file.metadata()
    tensors = load_file(path)
    save_file({"index": tensors["index"], "features": tensors["features"] + 0.5}, str(path), metadata)  # other weights
    (path.parent / "wrist.safetensors").write_bytes(b"not a safetensors file")  # unreadable
    with caplog.at_level(logging.INFO, logger="lerobot_mimicplay"):
        resumed = _resumed(folder, robot_demos_root)
        torch.manual_seed(0)
        _, info = resumed(batches[0])
    assert info["planner_frames_encoded"] > 0 and info["wrist_frames_encoded"] > 0
    assert "planner feature cache starts empty" in caplog.text and "encode differently now" in caplog.text
    assert "wrist feature cache starts empty" in caplog.text and "cannot be read" in caplog.text

    other = tmp_path / "other_demos"
    shutil.copytree(robot_demos_root, other)  # the same frames under another folder: made for another dataset
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="lerobot_mimicplay"):
        elsewhere = _resumed(folder, other)
        torch.manual_seed(0)
        _, info = elsewhere(training_batch(elsewhere, other, batch_size=4, seed=1))
    assert info["planner_frames_encoded"] > 0 and info["wrist_frames_encoded"] > 0
    assert "made for another dataset or model" in caplog.text


def test_persist_feature_caches_false_writes_none(robot_demos_root, planner_checkpoint, tmp_path):
    folder = tmp_path / "run" / "checkpoints" / "000002" / "pretrained_model"
    _train_two_steps_and_checkpoint(robot_demos_root, planner_checkpoint, folder, persist_feature_caches=False)
    assert (folder / "model.safetensors").is_file() and not (folder.parent / "feature_cache").exists()


def test_frozen_wrist_encoder_settings_are_checked():
    with pytest.raises(ValueError, match="wrist_encoder_train_steps must be >= 0"):
        MimicPlayConfig(wrist_encoder_train_steps=-1)
    with pytest.raises(ValueError, match="set one of them only"):
        MimicPlayConfig(wrist_encoder_train_steps=100, wrist_random_shift_px=2)


def test_a_subset_of_episodes_trains_on_the_same_windows_as_the_whole_dataset(robot_demos_root, planner_checkpoint):
    """`--dataset.episodes=[...]` (e.g. one task's demos): LeRobot's subset dataset keeps each frame's
    absolute index, which the controller's own frame source (the whole dataset) looks its goal
    frames and planner views up by. The same frames drawn from the subset or from the whole dataset
    give the same loss, and the subset's frames keep their episode and absolute index."""
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.factory import resolve_delta_timestamps

    policy = tiny_controller_policy(robot_demos_root, planner_path=str(planner_checkpoint), dropout=0.0)
    repo_id = f"local/{robot_demos_root.name}"
    delta = resolve_delta_timestamps(policy.config, LeRobotDataset(repo_id, root=robot_demos_root).meta)
    whole = LeRobotDataset(repo_id, root=robot_demos_root, return_uint8=True, delta_timestamps=delta)
    last = whole.meta.total_episodes - 1
    subset = LeRobotDataset(repo_id, root=robot_demos_root, episodes=[last], return_uint8=True, delta_timestamps=delta)
    first = int(whole.meta.episodes["dataset_from_index"][last])
    assert len(subset) == int(whole.meta.episodes["dataset_to_index"][last]) - first

    def batch_of(dataset, rows):
        return preprocessed(policy, whole, torch.utils.data.default_collate([dataset[row] for row in rows]))

    def loss_of(batch):
        torch.manual_seed(3)  # the same sampled goal horizons in both calls
        with torch.no_grad():
            return policy(batch)[0]

    rows = [0, 2, len(subset) - 1]
    from_subset = batch_of(subset, rows)
    from_whole = batch_of(whole, [first + row for row in rows])
    assert from_subset["index"].tolist() == [first + row for row in rows]
    assert (from_subset["episode_index"] == last).all()
    policy.eval()
    subset_loss = loss_of(from_subset)
    assert torch.equal(subset_loss, loss_of(from_whole))
    # a window from another episode gives another loss: the comparison can fail
    assert not torch.equal(subset_loss, loss_of(batch_of(whole, [0, 2, 3])))


def test_a_one_step_context_trains_freezes_and_acts(planner_checkpoint, prompts_root, tmp_path):
    """context_length 1 (no history: the copycat check, docs/benchmark.md) through every path, on
    video data: LeRobot drops the time axis of video frames queried at one timestamp."""
    from policy_data import make_robot_demos

    video_root = make_robot_demos(tmp_path / "robot_demos", episodes=2, frames_per_episode=20, use_videos=True)
    torch.manual_seed(0)
    policy = tiny_controller_policy(
        video_root, planner_path=str(planner_checkpoint), prompt_dataset_root=str(prompts_root),
        context_length=1, wrist_grad_frames=1, wrist_encoder_train_steps=1,
    )
    optimizer = torch.optim.Adam(policy.get_optim_params(), lr=1e-2)
    encoded = []
    for seed in (1, 2):
        batch = training_batch(policy, video_root, batch_size=4, seed=seed)
        assert batch["observation.images.wrist"].ndim == 4  # (B, C, H, W), as lerobot-train passes it
        policy.train()
        loss, info = policy(batch)
        assert torch.isfinite(loss)
        encoded.append(info["wrist_frames_encoded"])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert policy.wrist_encoder_frozen
    assert encoded[0] == 4.0 and 0 <= encoded[1] <= 4.0  # one frame per window; then the frozen cache
    policy.eval()
    policy.reset()
    obs = observation_from_window(batch)
    actions = [policy.select_action(obs) for _ in range(3)]
    assert all(a.shape == (4, 7) and torch.isfinite(a).all() for a in actions)


def test_a_standardised_plan_is_gathered_in_training_saved_and_used_at_inference(
    robot_demos_root, planner_checkpoint, prompts_root, tmp_path, caplog
):
    torch.manual_seed(0)
    policy = tiny_controller_policy(
        robot_demos_root, planner_path=str(planner_checkpoint), prompt_dataset_root=str(prompts_root),
        plan_normalization="standard", plan_stats_steps=2,
    )
    batches = [training_batch(policy, robot_demos_root, batch_size=4, seed=s) for s in (1, 2, 3)]
    policy.save_pretrained(tmp_path / "before_training")  # no statistics gathered yet
    optimizer = torch.optim.Adam(policy.get_optim_params(), lr=1e-3)
    for batch in batches:
        policy.train()
        loss, _ = policy(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    norm = policy.plan_normalizer
    t = TINY_CONTROLLER["context_length"]
    assert int(norm.batches_seen) == 2 and float(norm.count) == 2 * 4 * t  # the third batch did not count
    mean, std = norm.statistics()
    assert float(mean.abs().max()) > 0 and float(std.min()) > 0
    # The token reads the standardised plan: the same goal gives (plan - mean) / std.
    current = torch.randn(3, len(policy.conditioning_keys), policy.view_feature_dim)
    effector = torch.randn(3, 3)
    with torch.no_grad():
        raw = policy.planner.plan(current, current, effector)
        assert torch.allclose(policy._conditioning(current, current, effector), (raw - mean) / std, atol=1e-5)

    policy.eval()
    with torch.no_grad():  # inference standardises with the same, now fixed, statistics
        assert torch.allclose(policy._conditioning(current, current, effector), (raw - mean) / std, atol=1e-5)
    assert int(norm.batches_seen) == 2
    obs = observation_from_window(batches[0])
    actions = [policy.select_action(obs) for _ in range(3)]
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = MimicPlayPolicy.from_pretrained(tmp_path / "ckpt")
    assert int(loaded.plan_normalizer.batches_seen) == 2 and not loaded.plan_normalizer.gathering
    loaded.reset()
    for expected in actions:
        assert torch.equal(loaded.select_action(obs), expected)
    loaded.plan_normalizer = None  # the raw plan gives other actions: select_action did read the standardised one
    loaded.reset()
    assert not torch.allclose(loaded.select_action(obs), actions[0])

    with caplog.at_level(logging.WARNING):
        early = MimicPlayPolicy.from_pretrained(tmp_path / "before_training")
    assert int(early.plan_normalizer.batches_seen) == 0
    assert "cover 0 of plan_stats_steps=2" in caplog.text
    # The option must match the checkpoint: a clear error, not a bare missing/unexpected-key list.
    mismatched = MimicPlayConfig.from_pretrained(tmp_path / "ckpt")
    mismatched.plan_normalization = "none"
    with pytest.raises(ValueError, match="plan standardisation does not match"):
        MimicPlayPolicy.from_pretrained(tmp_path / "ckpt", config=mismatched)


def test_plan_normalization_is_checked():
    with pytest.raises(ValueError, match="plan_normalization must be one of"):
        MimicPlayConfig(plan_normalization="layer")
    with pytest.raises(ValueError, match="GC-BC"):
        MimicPlayConfig(use_planner=False, plan_normalization="standard")
    with pytest.raises(ValueError, match="plan_normalization must be one of"):
        MimicPlayConfig(use_planner=False, plan_normalization="layer")  # the bad value first, not "GC-BC has none"
    with pytest.raises(ValueError, match="plan_stats_steps"):
        MimicPlayConfig(plan_stats_steps=0)


def test_plan_signal_path_follows_the_goals_change_through_the_layers(robot_demos_root, planner_checkpoint, tmp_path):
    """The diagnostic's per-stage relative changes: exact on hand-made tensors; end to end, the
    conditioning and token change with another task's goal and the figures reach the action."""
    script = load_benchmark("plan_signal_path")
    own = {"a": torch.tensor([[3.0, 4.0], [0.0, 5.0]]), "b": torch.ones(2, 3)}
    other = {"a": torch.tensor([[3.0, 4.0], [3.0, 9.0]]), "b": torch.ones(2, 3)}
    assert script.relative_changes(own, other) == pytest.approx({"a": 0.5, "b": 0.0})  # mean change 2.5 / mean norm 5

    folder = saved_controller_checkpoint(robot_demos_root, planner_checkpoint, tmp_path / "pretrained_model")
    policy, pre = script.load_controller(folder)
    result = script.signal_path(policy, pre, robot_demos_root, windows=8, batch_size=4, seed=0, first_frames=None)
    change = result["relative_change"]
    assert list(change) == list(script.STAGES) and result["windows"] == 8
    assert change["conditioning"] > 0 and change["token conditioning part"] > 0 and change["action (heaviest-mode mean)"] > 0
    batch = training_batch(policy, robot_demos_root, batch_size=4, seed=5)
    frames = policy._training_frames()
    starts, _ = frames.episode_bounds(torch.arange(3))
    first = script.stage_outputs(policy, batch, starts[torch.tensor([2, 0, 1, 2])])
    second = script.stage_outputs(policy, batch, starts[torch.tensor([0, 1, 2, 0])])
    delta_token = second["token"] - first["token"]  # the observation part is the same for both goals
    assert delta_token.abs().max() > 0
    torch.testing.assert_close(delta_token, second["token conditioning part"] - first["token conditioning part"], rtol=1e-4, atol=1e-5)
