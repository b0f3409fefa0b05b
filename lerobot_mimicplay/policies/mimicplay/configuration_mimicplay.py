"""Configuration of MimicPlay's stage 2: the plan-guided GPT controller.

Defaults are the paper's: tokens [wrist-image feature, proprioception feature, latent plan] over
T = 10 steps, a GPT with 4 layers, 4 heads, embedding 656, dropout 0.1, a two-layer MLP head and a
5-mode GMM over the 7-d action (min std 0.01), lr 1e-4 decayed by 0.1 at the schedule points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig

from lerobot_mimicplay.constants import OBS_IMAGE_WRIST, OBS_ROBOT_STATE


@PreTrainedConfig.register_subclass("mimicplay")
@dataclass
class MimicPlayConfig(PreTrainedConfig):
    # Stage-1 checkpoint folder (frozen). None only for the GC-BC baseline (`use_planner=False`).
    planner_path: str | None = None
    use_planner: bool = True

    wrist_image_key: str = OBS_IMAGE_WRIST
    state_key: str = OBS_ROBOT_STATE

    goal_horizon_min: int = 200
    goal_horizon_max: int = 600

    # GPT over the last `context_length` steps.
    context_length: int = 10
    n_layer: int = 4
    n_head: int = 4
    n_embd: int = 656
    dropout: float = 0.1
    head_hidden_dims: list[int] = field(default_factory=lambda: [400, 400])
    gmm_modes: int = 5
    gmm_min_std: float = 0.01

    # Video prompting at inference: a prompt dataset (robot or human videos tagged with task strings).
    prompt_dataset_repo_id: str | None = None
    prompt_dataset_root: str | None = None

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MIN_MAX,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )

    optimizer_lr: float = 1e-4
    optimizer_weight_decay: float = 0.0

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        missing = [key for key in (self.wrist_image_key, self.state_key) if key not in self.input_features]
        if missing:
            raise ValueError(
                f"mimicplay needs the dataset features {missing}, which this dataset lacks; robot demos from "
                "`mimicplay-generate robot-demos` have them (docs/architecture.md)."
            )

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None
