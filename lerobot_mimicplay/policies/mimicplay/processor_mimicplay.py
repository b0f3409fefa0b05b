"""Pre/post-processors of stage 2: LeRobot's standard steps (rename -> batch -> device ->
normalise; unnormalise -> cpu) with one deliberate restriction.

Only proprioception (and the action) is normalised. The effector position is the frozen planner's
input and must reach it in the world-frame metres the planner was trained on; normalising it
with the robot dataset's statistics would feed the planner numbers it never saw. The restriction is
`normalize_observation_keys`, which is saved in the processor's JSON, so it survives
`lerobot-train --resume` and loading the checkpoint in lerobot-eval.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines

from .configuration_mimicplay import MimicPlayConfig


def make_mimicplay_pre_post_processors(
    config: MimicPlayConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    steps = make_default_policy_processor_steps(config, dataset_stats)
    steps.normalize.normalize_observation_keys = {config.state_key}
    return make_policy_processor_pipelines(
        input_steps=[steps.rename_observations, steps.add_batch_dim, steps.to_device, steps.normalize],
        output_steps=[steps.unnormalize, steps.to_cpu],
    )
