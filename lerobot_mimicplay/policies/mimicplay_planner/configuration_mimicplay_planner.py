"""Configuration of MimicPlay's stage 1: the goal-conditioned latent planner.

Defaults are the paper's (appendix "Training hyperparameters" / "Network Architecture"): one
ResNet-18 per third-person view, image feature dim 64, MLP [400, 400], a GMM with 5 modes
(min std 1e-4, softplus) over the future 3D effector trajectory (10 points), batch 16, lr 1e-4,
KL weight 1000 between human and robot visual-feature statistics.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig

from lerobot_mimicplay.constants import OBS_EFFECTOR_POSITION, OBS_EFFECTOR_VALID, OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT


@PreTrainedConfig.register_subclass("mimicplay_planner")
@dataclass
class MimicPlayPlannerConfig(PreTrainedConfig):
    # Inputs (the data contract, docs/architecture.md).
    image_keys: list[str] = field(default_factory=lambda: [OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT])
    effector_key: str = OBS_EFFECTOR_POSITION
    effector_valid_key: str = OBS_EFFECTOR_VALID

    # Goal: the frame H steps ahead in the same stream, H ~ U[goal_horizon_min, goal_horizon_max].
    goal_horizon_min: int = 200
    goal_horizon_max: int = 600

    # Target: the future effector trajectory, `trajectory_points` points `trajectory_stride` frames apart.
    trajectory_points: int = 10
    trajectory_stride: int = 1

    # Network.
    vision_backbone: str = "resnet18"
    pretrained_backbone_weights: str | None = None
    image_feature_dim: int = 64
    mlp_hidden_dims: list[int] = field(default_factory=lambda: [400, 400])
    latent_plan_dim: int = 400
    use_gmm: bool = True  # False: the "w/o GMM" ablation (MSE trajectory head)
    gmm_modes: int = 5
    gmm_min_std: float = 1e-4
    gmm_std_activation: str = "softplus"

    # Human-robot visual gap: KL(Q_robot || Q_human) on per-batch feature statistics.
    kl_weight: float = 1000.0
    kl_robot_dataset_repo_id: str | None = None
    kl_robot_dataset_root: str | None = None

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
        missing = [key for key in (*self.image_keys, self.effector_key) if key not in self.input_features]
        if missing:
            raise ValueError(
                f"mimicplay_planner needs the dataset features {missing}, which this dataset lacks. "
                "Human-play and robot datasets from `mimicplay-generate` / `mimicplay-track` have them; "
                "see docs/architecture.md for the schema."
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
