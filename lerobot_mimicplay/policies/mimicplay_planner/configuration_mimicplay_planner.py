"""Configuration of MimicPlay's stage 1: the goal-conditioned latent planner.

Network defaults are the paper's (appendix "Training hyperparameters" / "Network Architecture"):
one ResNet-18 per third-person view (spatial softmax, 64-d feature), MLP [400, 400] whose output is
the latent plan, a 5-mode GMM (min std 1e-4, softplus) over the next 10 effector positions, batch
16, lr 1e-4 without decay, KL weight 1000 between human and robot visual-feature statistics.

The goal horizon is scaled to the data's timescale (docs/policies.md, "Goal horizon"): the paper's
H in [200, 600] frames is 10-30 s of 20 Hz robot time, about one to three subgoals of its tasks
(and of our sim kitchen's demos, ~225 robot steps per subgoal). The planner trains on human play,
recorded at 20 fps by a sim hand 3x faster than the robot expert, so the same task progress is
a third of the frames: defaults [70, 200]. A planner trained on robot demos ("0% human") uses
[200, 600] (its recipe sets it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig

from lerobot_mimicplay.constants import OBS_EFFECTOR_POSITION, OBS_EFFECTOR_VALID, OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT
from lerobot_mimicplay.policies.common.amp import disable_emulated_cpu_amp

TRAJECTORY_FRAMES = ("relative", "absolute")


@PreTrainedConfig.register_subclass("mimicplay_planner")
@dataclass
class MimicPlayPlannerConfig(PreTrainedConfig):
    # Inputs (the data contract, docs/architecture.md). The goal is one frame of the same views.
    image_keys: list[str] = field(default_factory=lambda: [OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT])
    effector_key: str = OBS_EFFECTOR_POSITION
    effector_valid_key: str = OBS_EFFECTOR_VALID

    # Goal: the frame H steps ahead in the same episode, H ~ U[goal_horizon_min, goal_horizon_max]
    # (frames of the training data; clamped to the episode's last frame).
    goal_horizon_min: int = 70
    goal_horizon_max: int = 200

    # Target: the future effector trajectory, `trajectory_points` points `trajectory_stride` frames
    # apart, in world-frame metres. The head models it as offsets from the current effector position
    # (`trajectory_frame="relative"`, so that staying put is its zero output; "absolute" models the
    # positions themselves) in units of 1/`trajectory_scale` metres (10: decimetres, where the motion
    # within the horizon and the head's initial std are of the same size). Outputs are mapped back to
    # world metres (docs/policies.md, "Trajectory target").
    # The points are 5 frames apart: the authors' release takes 10 points 15 frames apart from 20 Hz
    # robot data (7.5 s ahead), and the sim hand plays 3x faster than the robot, so 5 frames of
    # human play cover the same task progress (as the goal horizon below); robot-data planners
    # ("0 percent human") use 15. With 1 frame apart (0.5 s) the target is local motion that the goal
    # hardly informs, and the study's planner learnt to ignore its goal (docs/policies.md).
    trajectory_points: int = 10
    trajectory_stride: int = 5
    trajectory_frame: str = "relative"
    trajectory_scale: float = 10.0

    # Network.
    vision_backbone: str = "resnet18"
    pretrained_backbone_weights: str | None = None
    image_feature_dim: int = 64
    vision_resnet_stages: int = 4  # residual stages kept (4 = the whole trunk; tests use 2 at 32 px)
    spatial_softmax_keypoints: int = 32
    mlp_hidden_dims: list[int] = field(default_factory=lambda: [400, 400])  # last = latent plan size
    use_gmm: bool = True  # False: the "w/o GMM" ablation (MSE trajectory head)
    gmm_modes: int = 5
    gmm_min_std: float = 1e-4
    gmm_std_activation: str = "softplus"

    # Human-robot visual gap: lambda * KL(Q_robot || Q_human) of per-batch feature statistics. Robot
    # frames are drawn by the policy itself from this dataset (`kl_batch_size` per step, None = the
    # training batch size). kl_weight = 0 is the "w/o KL" ablation and the robot-only recipes.
    kl_weight: float = 1000.0
    kl_robot_dataset_repo_id: str | None = None
    kl_robot_dataset_root: str | None = None
    kl_batch_size: int | None = None

    # Decoder for the frames the policy reads itself (goal frames, KL robot frames); None = LeRobot's.
    video_backend: str | None = None

    # Images are used as [0, 1] floats (ImageNet statistics are applied inside the encoder); the
    # effector position stays in world-frame metres, the frame human and robot data share.
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    optimizer_lr: float = 1e-4
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0

    def __post_init__(self) -> None:
        super().__post_init__()
        disable_emulated_cpu_amp(self)
        if not 1 <= self.goal_horizon_min <= self.goal_horizon_max:
            raise ValueError(
                f"Need 1 <= goal_horizon_min <= goal_horizon_max, got [{self.goal_horizon_min}, "
                f"{self.goal_horizon_max}]."
            )
        if self.trajectory_points < 1 or self.trajectory_stride < 1:
            raise ValueError("trajectory_points and trajectory_stride must be >= 1.")
        if self.trajectory_frame not in TRAJECTORY_FRAMES:
            raise ValueError(f"trajectory_frame must be one of {TRAJECTORY_FRAMES}, got '{self.trajectory_frame}'.")
        if not self.trajectory_scale > 0:
            raise ValueError(f"trajectory_scale must be > 0 (head units per metre), got {self.trajectory_scale}.")
        if not self.mlp_hidden_dims:
            raise ValueError("mlp_hidden_dims needs at least one layer: its last size is the latent plan size.")
        if self.kl_weight < 0:
            raise ValueError(f"kl_weight must be >= 0, got {self.kl_weight}.")
        if self.kl_batch_size is not None and self.kl_batch_size < 2:
            raise ValueError("kl_batch_size must be >= 2 (a variance needs two frames) or null.")
        state_mode = NormalizationMode(self.normalization_mapping.get("STATE", NormalizationMode.IDENTITY))
        if state_mode is not NormalizationMode.IDENTITY:
            raise ValueError(
                "mimicplay_planner keeps the effector position in world-frame metres (STATE: IDENTITY): human "
                "and robot data share that frame, while per-dataset statistics would differ between the "
                "human-play and the robot datasets and break the transfer to stage 2."
            )

    @property
    def latent_plan_dim(self) -> int:
        return self.mlp_hidden_dims[-1]

    @property
    def trajectory_dim(self) -> int:
        return 3 * self.trajectory_points

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> None:
        return None  # the paper trains the planner without LR decay

    def validate_features(self) -> None:
        missing = [key for key in (*self.image_keys, self.effector_key) if key not in self.input_features]
        if missing:
            raise ValueError(
                f"mimicplay_planner needs the dataset features {missing}, which this dataset lacks. "
                "Human-play and robot datasets from `mimicplay-generate` / `mimicplay-track` have them; "
                "see docs/architecture.md for the schema."
            )
        not_images = [key for key in self.image_keys if self.input_features[key].type is not FeatureType.VISUAL]
        if not_images:
            raise ValueError(f"image_keys {not_images} are not camera features of this dataset.")

    @property
    def observation_delta_indices(self) -> None:
        return None  # goal frames and future trajectories are read by the policy (common/frames.py)

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None
