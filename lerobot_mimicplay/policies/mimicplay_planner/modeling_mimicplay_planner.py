"""MimicPlay stage 1: the goal-conditioned latent planner, as a LeRobot policy.

(current left/right images, goal left/right images, effector position) -> per-view ResNet features
-> MLP -> latent plan p_t -> GMM over the next `trajectory_points` effector positions.

Training reads what LeRobot's loader cannot deliver by itself (see common/frames.py): the goal
frame H ~ U[min, max] steps ahead and the future trajectory, by absolute frame index of the
training dataset (whose folder LeRobot hands to the policy as `dataset_meta`), and, for the KL
term, random frames of the robot dataset named in the config.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot_mimicplay.constants import DATA_KIND_ROBOT_DEMOS, MIMICPLAY_META_FILE
from lerobot_mimicplay.policies.common.frames import DatasetFrames, future_indices, sample_goal_indices
from lerobot_mimicplay.policies.common.gmm import (
    GaussianMixtureHead,
    MixtureParams,
    mixture_log_prob,
    mixture_most_likely_mean,
)
from lerobot_mimicplay.policies.common.kl import domain_feature_kl
from lerobot_mimicplay.policies.common.vision import ImageEncoder, inference_copy

from .configuration_mimicplay_planner import MimicPlayPlannerConfig

logger = logging.getLogger(__name__)


def module_key(feature_key: str) -> str:
    """`nn.ModuleDict` keys cannot contain dots."""
    return feature_key.replace(".", "_")


def mlp(in_dim: int, hidden_dims: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden_dims:
        layers += [nn.Linear(in_dim, width), nn.ReLU()]
        in_dim = width
    return nn.Sequential(*layers)


class LatentPlanner(nn.Module):
    """The planner network, shared by stage 1 (trained) and stage 2 (frozen, embedded)."""

    def __init__(self, config: MimicPlayPlannerConfig) -> None:
        super().__init__()
        self.config = config
        self.image_keys = list(config.image_keys)
        self.encoders = nn.ModuleDict(
            {
                module_key(key): ImageEncoder(
                    config.image_feature_dim,
                    config.vision_backbone,
                    config.pretrained_backbone_weights,
                    config.spatial_softmax_keypoints,
                    config.vision_resnet_stages,
                )
                for key in self.image_keys
            }
        )
        views = len(self.image_keys)
        self.mlp = mlp(2 * views * config.image_feature_dim + 3, config.mlp_hidden_dims)
        if config.use_gmm:
            self.head: nn.Module = GaussianMixtureHead(
                config.latent_plan_dim,
                config.trajectory_dim,
                config.gmm_modes,
                config.gmm_min_std,
                config.gmm_std_activation,
            )
        else:
            self.head = nn.Linear(config.latent_plan_dim, config.trajectory_dim)

    # ------------------------------------------------------------------------------------ encoders
    def encode_view(self, key: str, images: Tensor, stand_ins: dict[str, nn.Module] | None = None) -> Tensor:
        """(N, 3, H, W) -> (N, F) with the encoder of view `key`, or with its gradient-free stand-in
        (fused / compiled copy, see common/vision.py) when one is given and no gradient is needed."""
        if stand_ins is not None and not torch.is_grad_enabled():
            return stand_ins[key](images)
        return self.encoders[module_key(key)](images)

    def encode(self, images: dict[str, Tensor], stand_ins: dict[str, nn.Module] | None = None) -> Tensor:
        """{view: (N, 3, H, W)} -> (N, V, F), views in `image_keys` order."""
        return torch.stack([self.encode_view(key, images[key], stand_ins) for key in self.image_keys], dim=-2)

    def stand_in_encoders(self, acceleration: str) -> dict[str, nn.Module]:
        """Gradient-free copies of the view encoders built from the current weights."""
        return {key: inference_copy(self.encoders[module_key(key)], acceleration) for key in self.image_keys}

    # --------------------------------------------------------------------------------------- plans
    def plan(self, current: Tensor, goal: Tensor, effector: Tensor) -> Tensor:
        """Latent plan from per-view features of the current (..., V, F) and goal (..., V, F) frames
        and the effector position (..., 3) in world-frame metres."""
        inputs = torch.cat([current.flatten(-2), goal.flatten(-2), effector], dim=-1)
        return self.mlp(inputs)

    def trajectory_distribution(self, plan: Tensor, effector: Tensor) -> MixtureParams | Tensor:
        """GMM parameters over the flattened future trajectory (3 * points) in world-frame metres,
        or the MSE head's prediction, for latent plans (..., D) made at effector positions (..., 3).

        The head itself works in the config's `trajectory_frame` (offsets from `effector` by default)
        and `trajectory_scale` units; this maps its output back, exactly (an affine map of a diagonal
        GMM is a diagonal GMM), so the loss, the figures and callers all see world metres."""
        out = self.head(plan)
        scale = self.config.trajectory_scale
        if self.config.trajectory_frame == "relative":
            offset = effector.float().repeat(*([1] * (effector.dim() - 1)), self.config.trajectory_points)
        else:
            offset = torch.zeros(plan.shape[:-1] + (self.config.trajectory_dim,), device=plan.device)
        if isinstance(out, MixtureParams):
            return MixtureParams(out.logits, out.means / scale + offset.unsqueeze(-2), out.stds / scale)
        return out.float() / scale + offset

    def predict_trajectory(self, plan: Tensor, effector: Tensor) -> Tensor:
        """A point estimate of the future trajectory, (..., points, 3) in world metres: the heaviest
        mode's mean (the MSE head's output without GMM)."""
        out = self.trajectory_distribution(plan, effector)
        flat = mixture_most_likely_mean(out) if isinstance(out, MixtureParams) else out
        return flat.unflatten(-1, (self.config.trajectory_points, 3))


class MimicPlayPlannerPolicy(PreTrainedPolicy):
    """Stage 1 as a LeRobot policy: `lerobot-train --policy.type=mimicplay_planner` trains it.

    It predicts effector trajectories, not robot actions: roll it out through stage 2 (`mimicplay`).
    """

    config_class = MimicPlayPlannerConfig
    name = "mimicplay_planner"

    def __init__(self, config: MimicPlayPlannerConfig, dataset_meta: Any | None = None, **kwargs: Any) -> None:
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.planner = LatentPlanner(config)
        self._train_root: Path | None = None
        self._train_repo_id: str | None = None
        self._train_frames: DatasetFrames | None = None
        self._kl_frames: DatasetFrames | None = None
        self._kl_disabled_reason: str | None = None
        if dataset_meta is not None:
            self.attach_dataset(dataset_meta.root, dataset_meta.repo_id)

    # ------------------------------------------------------------------------------- data sources
    def attach_dataset(self, root: str | Path, repo_id: str | None = None) -> None:
        """Name the training dataset whose goal frames and future trajectories `forward` reads.
        lerobot-train does this through `dataset_meta`; call it yourself when training by hand."""
        self._train_root, self._train_repo_id = Path(root), repo_id
        self._train_frames = None

    def _training_frames(self) -> DatasetFrames:
        if self._train_frames is None:
            if self._train_root is None:
                raise RuntimeError(
                    "mimicplay_planner.forward needs the training dataset to read goal frames and future "
                    "trajectories: it is set by lerobot-train (dataset_meta) or by `policy.attach_dataset(root)`."
                )
            keys = [self.config.effector_key]
            if self._has_valid_column(self._train_root):
                keys.append(self.config.effector_valid_key)
            self._train_frames = DatasetFrames(
                self._train_root, self._train_repo_id, tuple(keys), self.config.video_backend
            )
        return self._train_frames

    def _has_valid_column(self, root: Path) -> bool:
        import json

        info = json.loads((Path(root) / "meta" / "info.json").read_text())
        return self.config.effector_valid_key in info.get("features", {})

    def _kl_source(self) -> DatasetFrames | None:
        """The robot dataset of the KL term, or None where the term is off (weight 0 or robot-only)."""
        if self.config.kl_weight == 0 or self._kl_disabled_reason is not None:
            return None
        if self._kl_frames is not None:
            return self._kl_frames
        if self.config.kl_robot_dataset_root is None:
            kind = _dataset_kind(self._train_root)
            if kind == DATA_KIND_ROBOT_DEMOS:
                # Training on robot data ("0% human"): robot and training frames are the same domain.
                self._kl_disabled_reason = "the training data is robot demos"
                logger.warning("mimicplay_planner: KL term skipped because %s.", self._kl_disabled_reason)
                return None
            raise ValueError(
                f"mimicplay_planner has kl_weight={self.config.kl_weight} but no robot dataset for the KL term: "
                "pass `--policy.kl_robot_dataset_root=DIR` (robot demos, e.g. from `mimicplay-generate "
                "robot-demos`) or switch the term off with `--policy.kl_weight=0`."
            )
        self._kl_frames = DatasetFrames(
            self.config.kl_robot_dataset_root, self.config.kl_robot_dataset_repo_id, (), self.config.video_backend
        )
        missing = [key for key in self.config.image_keys if key not in self._kl_frames.meta.camera_keys]
        if missing:
            raise ValueError(
                f"KL robot dataset '{self.config.kl_robot_dataset_root}' lacks the planner's cameras {missing}."
            )
        for key in self.config.image_keys:
            robot_hw = tuple(self._kl_frames.meta.features[key]["shape"][:2])
            human_hw = tuple(self.config.input_features[key].shape[-2:])
            if robot_hw != human_hw:
                raise ValueError(
                    f"KL robot dataset '{self.config.kl_robot_dataset_root}' has {key} frames of size {robot_hw}, the "
                    f"training data {human_hw}: generate both at the same image size."
                )
        return self._kl_frames

    # ------------------------------------------------------------------------------------ training
    def get_optim_params(self) -> Any:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        """Stateless between steps: nothing to clear."""

    def forward(self, batch: dict[str, Any], reduction: str = "mean") -> tuple[Tensor, dict[str, float]]:
        cfg = self.config
        frames = self._training_frames()
        device = batch[cfg.effector_key].device
        index = batch["index"].reshape(-1).long().cpu()
        _, episode_end = frames.episode_bounds(batch["episode_index"].reshape(-1))

        goal_index = sample_goal_indices(index, episode_end, cfg.goal_horizon_min, cfg.goal_horizon_max)
        trajectory_index, inside = future_indices(index, episode_end, cfg.trajectory_points, cfg.trajectory_stride)
        target = frames.lowdim(cfg.effector_key, trajectory_index).to(device)  # (B, N, 3)
        point_valid = inside.clone()
        sample_valid = torch.ones(len(index), dtype=torch.bool)
        if frames.has_lowdim(cfg.effector_valid_key):
            point_valid &= frames.lowdim(cfg.effector_valid_key, trajectory_index)[..., 0] > 0.5
            sample_valid &= frames.lowdim(cfg.effector_valid_key, index)[..., 0] > 0.5
        sample_valid &= point_valid.any(dim=1)

        kl_source = self._kl_source()
        robot_index = None
        if kl_source is not None:
            robot_index = kl_source.random_indices(cfg.kl_batch_size or len(index))

        # One encoder call per view over [current | goal | robot] frames, so BatchNorm sees both
        # domains in one batch and the KL compares features computed the same way.
        batch_size = len(index)
        current_feats, goal_feats, robot_feats = [], [], []
        for key in cfg.image_keys:
            parts = [batch[key], frames.images(key, goal_index).to(device)]
            if robot_index is not None:
                parts.append(kl_source.images(key, robot_index).to(device))
            feats = self.planner.encode_view(key, torch.cat(parts))
            current_feats.append(feats[:batch_size])
            goal_feats.append(feats[batch_size : 2 * batch_size])
            robot_feats.append(feats[2 * batch_size :])

        effector = batch[cfg.effector_key]
        plan = self.planner.plan(torch.stack(current_feats, 1), torch.stack(goal_feats, 1), effector)
        out = self.planner.trajectory_distribution(plan, effector)
        flat_target = target.flatten(1)
        dim_mask = point_valid.to(device).repeat_interleave(3, dim=1).float()
        if isinstance(out, MixtureParams):
            per_sample = -mixture_log_prob(out, flat_target, dim_mask)
        else:
            per_sample = ((out - flat_target).square() * dim_mask).sum(1) / dim_mask.sum(1).clamp(min=1)
        weight = sample_valid.to(device).float()
        trajectory_loss = (per_sample * weight).sum() / weight.sum().clamp(min=1)

        kl = torch.zeros((), device=device)
        if robot_index is not None and batch_size >= 2:  # a last, single-sample batch has no variance
            kl = torch.stack([domain_feature_kl(r, h) for r, h in zip(robot_feats, current_feats)]).mean()
        loss = trajectory_loss + cfg.kl_weight * kl
        info = {
            "trajectory_loss": trajectory_loss.item(),
            "kl": kl.item(),
            "valid_fraction": weight.mean().item(),
        }
        if reduction == "none":
            return per_sample * weight + cfg.kl_weight * kl, info
        return loss, info

    # ----------------------------------------------------------------------------------- inference
    @torch.no_grad()
    def predict_trajectory(self, batch: dict[str, Tensor], goal_images: dict[str, Tensor]) -> Tensor:
        """Future effector trajectory (B, points, 3) for current observations and goal images."""
        current = self.planner.encode({k: batch[k] for k in self.config.image_keys})
        goal = self.planner.encode(goal_images)
        effector = batch[self.config.effector_key]
        return self.planner.predict_trajectory(self.planner.plan(current, goal, effector), effector)

    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        raise NotImplementedError(
            "mimicplay_planner is MimicPlay's stage 1: it predicts effector trajectories, not robot actions. "
            "Train stage 2 on top of it (`--policy.type=mimicplay --policy.planner_path=...`) and evaluate that; "
            "use `predict_trajectory` to inspect the planner."
        )

    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        return self.predict_action_chunk(batch)


def _dataset_kind(root: Path | None) -> str | None:
    """`kind` from the dataset's meta/mimicplay.json, when there is one."""
    import json

    if root is None or not (Path(root) / MIMICPLAY_META_FILE).is_file():
        return None
    return json.loads((Path(root) / MIMICPLAY_META_FILE).read_text()).get("kind")
