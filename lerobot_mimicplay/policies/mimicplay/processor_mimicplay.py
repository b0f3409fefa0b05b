"""Pre/post-processors of stage 2: LeRobot's standard steps (rename -> batch -> device ->
normalise; unnormalise -> cpu) with one deliberate restriction.

Only proprioception (and the action) is normalised. The effector position is the frozen planner's
input and must reach it in the world-frame metres the planner was trained on; normalising it
with the robot dataset's statistics would feed the planner numbers it never saw. The restriction is
`normalize_observation_keys`, which is saved in the processor's JSON, so it survives
`lerobot-train --resume` and loading the checkpoint in lerobot-eval.

One step of our own, `mimicplay_split_packed_state` (after the batch step, before the device and the
normaliser): LeRobot's `lerobot-rollout` (0.6.1, `rollout/context.py`) hands a robot's scalars to
the policy packed into one `observation.state`, in the robot's feature order and without their
names, so there is no `observation.effector_position`. The step cuts that vector into the state and
the effector position by the layout of `MimicPlayConfig.packed_state_indices` /
`packed_effector_indices` (saved in policy_preprocessor.json). Batches that have the effector
position already (lerobot-train, lerobot-eval) pass through untouched.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    EnvTransition,
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStep,
    ProcessorStepRegistry,
    TransitionKey,
)
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines

from lerobot_mimicplay.constants import OBS_EFFECTOR_POSITION, OBS_ROBOT_STATE, ROBOT_STATE_DIM

from .configuration_mimicplay import EFFECTOR_DIM, MimicPlayConfig, check_packed_layout

SPLIT_PACKED_STATE_STEP = "mimicplay_split_packed_state"
# Complementary-data entry a split leaves in the batch: the layout it used, so the policy can refuse a
# `--policy.packed_*` override that the saved step does not know about.
PACKED_LAYOUT_KEY = "mimicplay_packed_layout"


def packed_layout(state_indices: list[int] | None, effector_indices: list[int] | None) -> dict:
    return {"packed_state_indices": state_indices, "packed_effector_indices": effector_indices}


@ProcessorStepRegistry.register(name=SPLIT_PACKED_STATE_STEP)
@dataclass
class SplitPackedStateStep(ProcessorStep):
    """`observation.state` (..., N > state_dim) without `observation.effector_position` -> both keys.

    Layout: `state_indices` / `effector_indices` (positions inside the packed vector), or unset: the
    packed vector is exactly [state (state_dim values), effector x, y, z].
    """

    state_key: str = OBS_ROBOT_STATE
    effector_key: str = OBS_EFFECTOR_POSITION
    state_dim: int = ROBOT_STATE_DIM
    state_indices: list[int] | None = None
    effector_indices: list[int] | None = None

    def __post_init__(self) -> None:
        if (self.state_indices is None) != (self.effector_indices is None):
            raise ValueError("Set packed_state_indices and packed_effector_indices together, or neither.")
        if self.state_indices is not None:
            check_packed_layout(self.state_indices, self.effector_indices, self.state_dim)

    def _indices(self, size: int) -> tuple[list[int], list[int]]:
        if self.state_indices is None:
            expected = self.state_dim + EFFECTOR_DIM
            if size != expected:
                raise ValueError(
                    f"'{self.state_key}' has {size} values and the observation has no '{self.effector_key}'. Without "
                    f"packed_state_indices / packed_effector_indices the packed vector must be exactly {expected} "
                    f"values: the state ({self.state_dim}) then the effector position ({EFFECTOR_DIM}, world frame). "
                    "Have the robot expose exactly those scalars in that order, or train with "
                    "--policy.packed_state_indices=[...] --policy.packed_effector_indices=[...] (or set them in the "
                    f"'{SPLIT_PACKED_STATE_STEP}' entry of the checkpoint's policy_preprocessor.json)."
                )
            return list(range(self.state_dim)), list(range(self.state_dim, expected))
        needed = max(self.state_indices + self.effector_indices) + 1
        if size < needed:
            raise ValueError(
                f"'{self.state_key}' has {size} values, but packed_state_indices={self.state_indices} and "
                f"packed_effector_indices={self.effector_indices} need at least {needed}: the layout does not "
                f"match this robot's packed state; fix both lists (policy_preprocessor.json, '{SPLIT_PACKED_STATE_STEP}')."
            )
        return list(self.state_indices), list(self.effector_indices)

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        observation = transition.get(TransitionKey.OBSERVATION)
        if not isinstance(observation, dict) or self.effector_key in observation:
            return transition
        packed = observation.get(self.state_key)
        if packed is None or packed.shape[-1] <= self.state_dim:
            return transition  # nothing packed: the policy names what is missing
        state_indices, effector_indices = self._indices(packed.shape[-1])
        new_transition = transition.copy()
        new_transition[TransitionKey.OBSERVATION] = {
            **observation,
            self.state_key: packed[..., state_indices],
            self.effector_key: packed[..., effector_indices],
        }
        new_transition[TransitionKey.COMPLEMENTARY_DATA] = {
            **(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}),
            PACKED_LAYOUT_KEY: packed_layout(self.state_indices, self.effector_indices),
        }
        return new_transition

    def get_config(self) -> dict[str, Any]:
        return {
            "state_key": self.state_key,
            "effector_key": self.effector_key,
            "state_dim": self.state_dim,
            "state_indices": self.state_indices,
            "effector_indices": self.effector_indices,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        observation = features.get(PipelineFeatureType.OBSERVATION, {})
        state = observation.get(self.state_key)
        if self.effector_key in observation or state is None or state.shape[-1] <= self.state_dim:
            return features
        return {
            **features,
            PipelineFeatureType.OBSERVATION: {
                **observation,
                self.state_key: PolicyFeature(type=FeatureType.STATE, shape=(self.state_dim,)),
                self.effector_key: PolicyFeature(type=FeatureType.STATE, shape=(EFFECTOR_DIM,)),
            },
        }


def make_mimicplay_pre_post_processors(
    config: MimicPlayConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    steps = make_default_policy_processor_steps(config, dataset_stats)
    steps.normalize.normalize_observation_keys = {config.state_key}
    split = SplitPackedStateStep(
        state_key=config.state_key,
        effector_key=config.effector_key,
        state_dim=config.input_features[config.state_key].shape[0],
        state_indices=config.packed_state_indices,
        effector_indices=config.packed_effector_indices,
    )
    return make_policy_processor_pipelines(
        input_steps=[steps.rename_observations, steps.add_batch_dim, split, steps.to_device, steps.normalize],
        output_steps=[steps.unnormalize, steps.to_cpu],
    )
