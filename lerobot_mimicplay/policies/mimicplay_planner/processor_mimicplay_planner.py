"""Pre/post-processors of stage 1: LeRobot's standard pipeline (rename -> batch -> device ->
normalise; unnormalise -> cpu).

With the planner's normalisation mapping (identity for images and the effector position, see
the config) the normaliser passes values through; it is kept so the checkpoint has LeRobot's usual
processor files and dataset statistics, and so a later mapping change needs no code change.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from .configuration_mimicplay_planner import MimicPlayPlannerConfig


def make_mimicplay_planner_pre_post_processors(
    config: MimicPlayPlannerConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    return make_default_pre_post_processors(config, dataset_stats)
