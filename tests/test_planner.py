"""Stage 1 (`mimicplay_planner`): data access, loss terms, shapes, errors, save/load."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from policy_data import (  # noqa: F401  (fixtures)
    single_thread_torch,
    TINY_PLANNER,
    human_play_root,
    make_robot_demos,
    robot_demos_root,
    tiny_planner_policy,
    training_batch,
)
from torch import distributions as D

from lerobot_mimicplay.constants import OBS_EFFECTOR_POSITION, OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT
from lerobot_mimicplay.policies.common.frames import DatasetFrames, future_indices, sample_goal_indices, video_timestamps
from lerobot_mimicplay.policies.common.kl import VARIANCE_EPS, domain_feature_kl, feature_statistics, gaussian_kl
from lerobot_mimicplay.policies.mimicplay_planner.configuration_mimicplay_planner import MimicPlayPlannerConfig
from lerobot_mimicplay.policies.mimicplay_planner.modeling_mimicplay_planner import MimicPlayPlannerPolicy


# ------------------------------------------------------------------------------------------ KL
def test_gaussian_kl_matches_closed_form_value():
    # KL(N(0, 1) || N(1, 4)) = 0.5 * (ln 4 + (1 + 1) / 4 - 1)
    value = gaussian_kl(torch.tensor(0.0), torch.tensor(1.0), torch.tensor(1.0), torch.tensor(4.0))
    assert value.item() == pytest.approx(0.5 * (math.log(4.0) + 0.5 - 1.0), rel=1e-6)


def test_domain_kl_uses_batch_statistics_in_the_robot_to_human_direction():
    g = torch.Generator().manual_seed(0)
    robot = torch.randn(64, 5, generator=g, dtype=torch.float64) * 0.5 + 1.0
    human = torch.randn(64, 5, generator=g, dtype=torch.float64) * 2.0 - 1.0
    mean_r, var_r = feature_statistics(robot)
    mean_h, var_h = feature_statistics(human)
    expected = D.kl_divergence(D.Normal(mean_r, var_r.sqrt()), D.Normal(mean_h, var_h.sqrt())).mean()
    torch.testing.assert_close(domain_feature_kl(robot, human), expected)
    assert domain_feature_kl(robot, human) != pytest.approx(domain_feature_kl(human, robot).item())
    assert domain_feature_kl(robot, robot.clone()).item() == pytest.approx(0.0, abs=1e-9)


def test_feature_statistics_need_two_frames():
    with pytest.raises(ValueError, match="at least 2 frames"):
        feature_statistics(torch.zeros(1, 3))


# ---------------------------------------------------------------------------------- frame access
def test_goal_and_future_indices_stay_in_the_episode():
    index = torch.tensor([0, 5, 38, 39])
    end = torch.tensor([40, 40, 40, 40])
    goals = torch.stack([sample_goal_indices(index, end, 3, 10) for _ in range(200)])
    assert torch.all(goals >= torch.minimum(index + 3, end - 1)) and torch.all(goals <= end - 1)
    assert torch.all(goals[:, 1] <= 15) and len(goals[:, 1].unique()) == 8  # U[3, 10] -> 8 values
    future, inside = future_indices(index, end, points=4, stride=2)
    assert future[1].tolist() == [7, 9, 11, 13] and inside[1].all()
    assert future[2].tolist() == [39, 39, 39, 39] and inside[2].tolist() == [False] * 4
    assert inside[0].all() and future[3].tolist() == [39] * 4


@pytest.mark.parametrize("use_videos", [False, True])
def test_dataset_frames_match_the_lerobot_loader(tmp_path, use_videos):
    from lerobot.datasets import LeRobotDataset

    root = make_robot_demos(tmp_path / "demos", episodes=2, frames_per_episode=12, use_videos=use_videos)
    frames = DatasetFrames(root, lowdim_keys=(OBS_EFFECTOR_POSITION,))
    loader_ds = LeRobotDataset("local/demos", root=root, return_uint8=True)
    index = torch.tensor([11, 0, 13, 23, 13])
    ours = frames.images(OBS_IMAGE_LEFT, index)
    theirs = torch.stack([loader_ds[i][OBS_IMAGE_LEFT] for i in index.tolist()])
    theirs = theirs.float() / 255.0 if theirs.dtype == torch.uint8 else theirs
    torch.testing.assert_close(ours, theirs)
    positions = torch.stack([loader_ds[i][OBS_EFFECTOR_POSITION] for i in index.tolist()])
    torch.testing.assert_close(frames.lowdim(OBS_EFFECTOR_POSITION, index), positions)
    start, end = frames.episode_bounds(torch.tensor([1, 0]))
    assert start.tolist() == [12, 0] and end.tolist() == [24, 12]


# ---------------------------------------------------------------------------------- the policy
def test_forward_reads_the_right_trajectory_target(human_play_root, monkeypatch):
    """The target the loss scores is the effector position of frames index + k * stride (k = 1..N),
    held at the episode's last frame, read here straight from the stored rows."""
    from lerobot_mimicplay.policies.mimicplay_planner import modeling_mimicplay_planner as planner_module

    torch.manual_seed(0)
    policy = tiny_planner_policy(human_play_root)
    batch = training_batch(policy, human_play_root, batch_size=4)
    captured = {}
    scored = planner_module.mixture_log_prob

    def spy(params, target, *args, **kwargs):
        captured["target"] = target.detach().clone()
        return scored(params, target, *args, **kwargs)

    monkeypatch.setattr(planner_module, "mixture_log_prob", spy)
    loss, info = policy(batch)
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert set(info) == {"trajectory_loss", "kl", "valid_fraction"} and info["kl"] == 0.0

    cfg = policy.config
    rows = policy._training_frames().dataset.hf_dataset
    row_of = {int(i): r for r, i in enumerate(rows["index"])}
    episode_of = {int(i): int(e) for i, e in zip(rows["index"], rows["episode_index"])}
    expected = []
    for index in batch["index"].reshape(-1).tolist():
        last = max(i for i, e in episode_of.items() if e == episode_of[int(index)])
        future = [min(int(index) + k * cfg.trajectory_stride, last) for k in range(1, cfg.trajectory_points + 1)]
        expected.append(np.concatenate([rows[row_of[j]][OBS_EFFECTOR_POSITION].numpy() for j in future]))
    assert captured["target"].shape == (4, 3 * cfg.trajectory_points)
    torch.testing.assert_close(captured["target"], torch.from_numpy(np.stack(expected)))


def test_invalid_effector_frames_are_not_targets(human_play_root):
    """Frames with effector_valid = 0 (lost tracking) are dropped from the target: moving such a
    frame's stored position does not change the loss."""
    torch.manual_seed(0)
    policy = tiny_planner_policy(human_play_root, trajectory_points=6)
    batch = training_batch(policy, human_play_root, batch_size=8, seed=3)
    frames = policy._training_frames()
    cfg = policy.config
    valid = frames._lowdim[cfg.effector_valid_key][:, 0] > 0.5
    _, end = frames.episode_bounds(batch["episode_index"].reshape(-1))
    targets, inside = future_indices(batch["index"].reshape(-1).long(), end, cfg.trajectory_points, cfg.trajectory_stride)
    rows = torch.from_numpy(frames.rows(targets.flatten())).view_as(targets)
    assert (~valid[rows] & inside).any(), "this batch's targets include no invalid frame: the test would prove nothing"
    torch.manual_seed(1)
    loss_a, _ = policy(batch)
    positions = frames._lowdim[OBS_EFFECTOR_POSITION]
    original = positions.clone()
    positions[(~valid).nonzero()[:, 0]] += 100.0
    torch.manual_seed(1)
    loss_b, _ = policy(batch)
    assert loss_a.item() == pytest.approx(loss_b.item(), rel=1e-6)
    # Control: moving a valid target frame the same way does change the loss.
    positions.copy_(original)
    kept_sample = valid[torch.from_numpy(frames.rows(batch["index"].reshape(-1)))]
    positions[rows[kept_sample[:, None] & valid[rows] & inside][0]] += 100.0
    torch.manual_seed(1)
    loss_c, _ = policy(batch)
    assert abs(loss_c.item() - loss_a.item()) > 1e-3


def test_kl_term_reads_robot_frames(human_play_root, robot_demos_root, monkeypatch):
    """The KL's second domain is `kl_batch_size` frames of every view from the robot dataset, and
    what those frames show changes the KL."""
    from pathlib import Path

    torch.manual_seed(0)
    policy = tiny_planner_policy(human_play_root, kl_weight=10.0, kl_robot_dataset_root=str(robot_demos_root), kl_batch_size=6)
    batch = training_batch(policy, human_play_root, batch_size=4)
    source = policy._kl_source()
    assert Path(source.root).resolve() == Path(robot_demos_root).resolve()
    read, blank = [], {"on": False}
    robot_images = source.images

    def spy(key, index):
        read.append((key, len(index)))
        images = robot_images(key, index)
        return torch.zeros_like(images) if blank["on"] else images

    monkeypatch.setattr(source, "images", spy)
    torch.manual_seed(1)
    loss, info = policy(batch)
    assert sorted(read) == sorted((key, 6) for key in policy.config.image_keys)
    blank["on"] = True
    torch.manual_seed(1)
    _, blanked = policy(batch)
    assert abs(blanked["kl"] - info["kl"]) > 1e-4 * max(info["kl"], 1e-6)
    assert info["kl"] > 0.0
    assert loss.item() == pytest.approx(info["trajectory_loss"] + 10.0 * info["kl"], rel=1e-4)
    loss.backward()
    assert policy.planner.encoders["observation_images_left"].project.weight.grad.abs().sum() > 0


def test_kl_without_robot_dataset_is_a_clear_error(human_play_root):
    policy = tiny_planner_policy(human_play_root, kl_weight=1000.0)
    batch = training_batch(policy, human_play_root, batch_size=2)
    with pytest.raises(ValueError, match="kl_robot_dataset_root"):
        policy(batch)


def test_zero_percent_human_is_the_same_policy_on_robot_data(robot_demos_root):
    """Pointed at robot demos (no KL dataset needed: both domains are robot), the planner's loss is
    finite and its KL term is off."""
    torch.manual_seed(0)
    policy = tiny_planner_policy(robot_demos_root, kl_weight=1000.0)
    batch = training_batch(policy, robot_demos_root, batch_size=4)
    loss, info = policy(batch)
    assert torch.isfinite(loss) and info["kl"] == 0.0


def test_mse_ablation_head(human_play_root):
    torch.manual_seed(0)
    policy = tiny_planner_policy(human_play_root, use_gmm=False)
    batch = training_batch(policy, human_play_root, batch_size=4)
    loss, _ = policy(batch)
    assert torch.isfinite(loss) and loss.item() >= 0.0
    assert isinstance(policy.planner.head, torch.nn.Linear)


def test_a_few_steps_reduce_the_loss(human_play_root):
    torch.manual_seed(0)
    policy = tiny_planner_policy(human_play_root)
    batch = training_batch(policy, human_play_root, batch_size=4)
    optimizer = torch.optim.Adam(policy.get_optim_params(), lr=3e-3)
    losses = []
    for _ in range(8):
        torch.manual_seed(7)  # same goals each step: a pure fit of one batch
        loss, _ = policy(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] - 1.0


def test_save_load_round_trip_gives_identical_trajectories(human_play_root, tmp_path):
    torch.manual_seed(0)
    policy = tiny_planner_policy(human_play_root).eval()
    batch = training_batch(policy, human_play_root, batch_size=3)
    goal = {k: batch[k].flip(0) for k in (OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT)}
    before = policy.predict_trajectory(batch, goal)
    assert before.shape == (3, TINY_PLANNER["trajectory_points"], 3)
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = MimicPlayPlannerPolicy.from_pretrained(tmp_path / "ckpt")
    assert isinstance(loaded.config, MimicPlayPlannerConfig)
    assert torch.equal(loaded.predict_trajectory(batch, goal), before)


def test_planner_is_not_a_controller(human_play_root):
    policy = tiny_planner_policy(human_play_root)
    with pytest.raises(NotImplementedError, match="stage 2"):
        policy.select_action({})


def test_config_errors_name_the_problem():
    with pytest.raises(ValueError, match="goal_horizon_min"):
        MimicPlayPlannerConfig(device="cpu", goal_horizon_min=10, goal_horizon_max=5)
    with pytest.raises(ValueError, match="world-frame metres"):
        MimicPlayPlannerConfig(device="cpu", normalization_mapping={"STATE": "MEAN_STD"})
    config = MimicPlayPlannerConfig(device="cpu")
    config.input_features = {}
    with pytest.raises(ValueError, match="observation.images.left"):
        config.validate_features()


def test_paper_size_planner_shapes():
    from lerobot.configs import FeatureType, PolicyFeature

    config = MimicPlayPlannerConfig(device="cpu")
    config.input_features = {
        OBS_IMAGE_LEFT: PolicyFeature(FeatureType.VISUAL, (3, 84, 84)),
        OBS_IMAGE_RIGHT: PolicyFeature(FeatureType.VISUAL, (3, 84, 84)),
        OBS_EFFECTOR_POSITION: PolicyFeature(FeatureType.STATE, (3,)),
    }
    policy = MimicPlayPlannerPolicy(config).eval()
    images = {k: torch.rand(2, 3, 84, 84) for k in (OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT)}
    with torch.no_grad():
        feats = policy.planner.encode(images)
        plan = policy.planner.plan(feats, feats, torch.zeros(2, 3))
        params = policy.planner.trajectory_distribution(plan, torch.zeros(2, 3))
    assert feats.shape == (2, 2, 64) and plan.shape == (2, 400)
    assert params.means.shape == (2, 5, 30) and params.logits.shape == (2, 5)
    assert torch.all(params.stds >= config.gmm_min_std / config.trajectory_scale)


def test_single_sample_batch_skips_the_kl_instead_of_failing(human_play_root, robot_demos_root):
    """lerobot-train keeps the last, possibly single-sample batch of an epoch (drop_last=False)."""
    torch.manual_seed(0)
    policy = tiny_planner_policy(human_play_root, kl_weight=10.0, kl_robot_dataset_root=str(robot_demos_root))
    batch = training_batch(policy, human_play_root, batch_size=1)
    loss, info = policy(batch)
    assert torch.isfinite(loss) and info["kl"] == 0.0


def test_kl_dataset_of_another_image_size_is_a_clear_error(human_play_root, tmp_path):
    robot = make_robot_demos(tmp_path / "big", episodes=1, frames_per_episode=8, image_size=40)
    policy = tiny_planner_policy(human_play_root, kl_weight=10.0, kl_robot_dataset_root=str(robot))
    batch = training_batch(policy, human_play_root, batch_size=2)
    with pytest.raises(ValueError, match="same image size"):
        policy(batch)


def test_far_apart_video_frames_are_decoded_in_separate_runs():
    from lerobot_mimicplay.policies.common.frames import _runs

    times = {0: 0.0, 1: 0.05, 2: 0.1, 7: 3.0, 8: 3.05, 20: 9.0}
    assert _runs(sorted(times), times.get, 0.25) == [[0, 1, 2], [7, 8], [20]]


def test_feature_statistics_are_float32_for_bf16_features():
    torch.manual_seed(0)
    features = torch.randn(64, 8) * 0.01 + 3.0  # small spread around a large mean: bf16 variance would be noise
    mean, var = feature_statistics(features.to(torch.bfloat16))
    assert mean.dtype == var.dtype == torch.float32
    reference = features.to(torch.bfloat16).float().var(dim=0, unbiased=False)
    torch.testing.assert_close(var, reference + VARIANCE_EPS, rtol=1e-3, atol=1e-7)


def test_video_timestamps_stay_exact_deep_into_a_concatenated_file():
    """Found by the first study run: episode 40 of an aggregated 60-demo dataset starts 1160 s into
    its video file; float32 arithmetic put the query 7e-5 s off, and the decoder refused it."""
    stored = np.array([41.95, 0.05], dtype=np.float32)  # timestamps as the dataset stores them
    stamps = video_timestamps(1160.0, stored)
    assert all(isinstance(s, float) for s in stamps)
    np.testing.assert_allclose(stamps, [1201.95, 1160.05], rtol=0, atol=1e-6)
    assert abs(float(np.float32(1160.0) + stored[0]) - 1201.95) > 1e-5  # what float32 gave


@pytest.mark.parametrize("frame", ["relative", "absolute"])
def test_trajectory_head_works_in_offsets_and_reports_world_metres(human_play_root, frame):
    """A head that outputs zeros predicts staying put in the relative frame (the world origin in the
    absolute one), and the world-metre likelihood is the head-unit one moved by the exact Jacobian."""
    from lerobot_mimicplay.policies.common.gmm import mixture_log_prob

    torch.manual_seed(0)
    policy = tiny_planner_policy(human_play_root, trajectory_frame=frame, trajectory_scale=10.0).eval()
    points = policy.config.trajectory_points
    plan = torch.randn(4, TINY_PLANNER["mlp_hidden_dims"][-1])
    effector = torch.tensor([[0.5, -0.1, 1.2], [0.3, 0.2, 1.0], [0.6, 0.0, 1.1], [0.4, 0.1, 0.9]])
    head = policy.planner.head
    with torch.no_grad():
        head.means.weight.zero_()
        head.means.bias.zero_()
        predicted = policy.planner.predict_trajectory(plan, effector)
    expected = effector[:, None].expand(4, points, 3) if frame == "relative" else torch.zeros(4, points, 3)
    torch.testing.assert_close(predicted, expected)

    target = expected.flatten(1) + 0.03 * torch.randn(4, 3 * points)
    with torch.no_grad():
        world = policy.planner.trajectory_distribution(plan, effector)
        units = head(plan)
    offset = expected.flatten(1)
    in_units = mixture_log_prob(units, (target - offset) * 10.0)
    torch.testing.assert_close(mixture_log_prob(world, target), in_units + 3 * points * math.log(10.0))


def test_trajectory_frame_and_scale_are_checked():
    with pytest.raises(ValueError, match="trajectory_frame"):
        MimicPlayPlannerConfig(device="cpu", trajectory_frame="camera")
    with pytest.raises(ValueError, match="trajectory_scale"):
        MimicPlayPlannerConfig(device="cpu", trajectory_scale=0.0)
