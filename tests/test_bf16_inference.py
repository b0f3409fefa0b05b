"""The "bf16" inference acceleration: grouped encoders equal separate ones, actions stay close."""

from __future__ import annotations

import pytest
import torch
from policy_data import (  # noqa: F401  (fixtures)
    single_thread_torch,
    human_play_root,
    observation_from_window,
    planner_checkpoint,
    prompts_root,
    robot_demos_root,
    tiny_controller_policy,
    training_batch,
)
from torch import nn

from lerobot_mimicplay.policies.common import bf16_inference
from lerobot_mimicplay.policies.common.bf16_inference import (
    Bf16Copy,
    GroupedEncoders,
    can_group,
    resolve_acceleration,
)
from lerobot_mimicplay.policies.common.vision import ImageEncoder


def _encoder(feature_dim: int = 16, stages: int = 2, keypoints: int = 8, seed: int = 0) -> ImageEncoder:
    """An encoder with non-trivial BatchNorm statistics, so folding BN is actually exercised."""
    torch.manual_seed(seed)
    encoder = ImageEncoder(feature_dim, num_keypoints=keypoints, stages=stages).eval()
    for module in encoder.modules():
        if isinstance(module, nn.BatchNorm2d):
            module.running_mean.normal_(0, 0.2)
            module.running_var.uniform_(0.5, 2.0)
            module.weight.data.uniform_(0.5, 1.5)
            module.bias.data.normal_(0, 0.2)
    return encoder


@pytest.mark.parametrize("stages", [2, 4])
def test_grouped_float32_network_equals_the_separate_encoders(stages):
    # Different projection sizes per view (the wrist encoder's may differ from the planner's).
    encoders = [_encoder(12, stages, seed=0), _encoder(12, stages, seed=1), _encoder(16, stages, seed=2)]
    images = [torch.rand(2, 3, 48, 48, generator=torch.Generator().manual_seed(i)) for i in range(3)]
    grouped = GroupedEncoders(encoders, dtype=torch.float32)
    with torch.no_grad():
        expected = [encoder(image) for encoder, image in zip(encoders, images)]
        got = grouped(images)
    assert [g.shape for g in got] == [e.shape for e in expected]
    for g, e in zip(got, expected):
        torch.testing.assert_close(g, e, rtol=1e-4, atol=1e-4)
    assert not any(p.requires_grad for p in grouped.parameters())


def test_grouped_bfloat16_network_stays_close_and_returns_float32():
    encoders = [_encoder(seed=s) for s in range(3)]
    images = [torch.rand(1, 3, 48, 48, generator=torch.Generator().manual_seed(i)) for i in range(3)]
    with torch.no_grad():
        expected = torch.stack([encoder(image) for encoder, image in zip(encoders, images)])
        got = torch.stack(GroupedEncoders(encoders, dtype=torch.bfloat16)(images))
    assert got.dtype == torch.float32
    relative = (got - expected).abs().max() / expected.abs().max()
    assert relative < 0.05, f"bf16 features deviate by {relative:.3f} of their scale"


def test_grouping_refuses_different_trunks_and_wrong_view_counts():
    assert can_group([_encoder(stages=2), _encoder(stages=2, feature_dim=7)])
    assert not can_group([_encoder(stages=2), _encoder(stages=3)])
    assert not can_group([_encoder(keypoints=8), _encoder(keypoints=4)])
    assert not can_group([])
    with pytest.raises(ValueError, match="identical ResNet"):
        GroupedEncoders([_encoder(stages=2), _encoder(stages=3)])
    with pytest.raises(ValueError, match="built for 2 views"):
        GroupedEncoders([_encoder(), _encoder()])([torch.rand(1, 3, 32, 32)])


def test_bf16_copy_casts_in_and_out():
    torch.manual_seed(0)
    layer = nn.Sequential(nn.Linear(8, 16), nn.GELU(), nn.Linear(16, 4))
    copy = Bf16Copy(layer)
    x = torch.randn(3, 8)
    out = copy(x)
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, layer(x).detach(), rtol=5e-2, atol=5e-2)
    assert layer[0].weight.dtype == torch.float32  # the trained module is untouched


def test_auto_picks_bf16_only_where_the_hardware_does_bf16(monkeypatch):
    monkeypatch.setattr(bf16_inference, "native_bf16_available", lambda device: True)
    assert resolve_acceleration("auto", "cpu") == "bf16"
    monkeypatch.setattr(bf16_inference, "native_bf16_available", lambda device: False)
    assert resolve_acceleration("auto", "cpu") == "fused"
    assert resolve_acceleration("compile", "cpu") == "compile"


def test_bf16_controller_acts_like_the_float32_one(robot_demos_root, planner_checkpoint, prompts_root):
    torch.manual_seed(0)
    policy = tiny_controller_policy(
        robot_demos_root, planner_path=str(planner_checkpoint), prompt_dataset_root=str(prompts_root)
    )
    obs = observation_from_window(training_batch(policy, robot_demos_root, batch_size=2, seed=3))
    policy.eval()
    actions = {}
    for acceleration in ("none", "bf16"):
        policy.config.inference_acceleration = acceleration
        policy._invalidate_inference_state()
        policy.reset()
        actions[acceleration] = torch.stack([policy.select_action(obs) for _ in range(3)])
    # The tiny planner's encoders and the wrist encoder have the same trunk: one grouped network.
    assert isinstance(policy._stand_ins["infer"]["grouped"], GroupedEncoders)
    assert isinstance(policy._stand_ins["infer"]["transformer"], Bf16Copy)
    torch.testing.assert_close(actions["bf16"], actions["none"], rtol=0.05, atol=0.05)
    assert not torch.equal(actions["bf16"], actions["none"])  # it really ran another path


def test_unknown_acceleration_is_a_clear_error(robot_demos_root, planner_checkpoint):
    with pytest.raises(ValueError, match="inference_acceleration"):
        tiny_controller_policy(robot_demos_root, planner_path=str(planner_checkpoint), inference_acceleration="fp8")


@pytest.mark.parametrize("acceleration", ["auto", "bf16", "fp8"])
def test_per_module_stand_ins_refuse_policy_level_modes(acceleration):
    """'auto' and 'bf16' are resolved for the whole policy; a per-module copy must not silently
    return the float32 module for them."""
    from lerobot_mimicplay.policies.common.vision import inference_copy

    with pytest.raises(ValueError, match="inference_copy builds one of"):
        inference_copy(nn.Linear(2, 2), acceleration)
