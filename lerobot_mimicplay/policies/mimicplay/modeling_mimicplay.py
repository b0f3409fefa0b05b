"""MimicPlay stage 2: the plan-guided GPT controller, as a LeRobot policy.

Per step t a token [wrist feature w_t, proprioception feature e_t, conditioning c_t] is projected
to `n_embd`; a causal transformer runs over the last T tokens; an MLP head and a GMM give the
action. c_t is the frozen planner's latent plan p_t (MimicPlay) or, for the GC-BC (BC-trans)
baseline, trainable features of the current and goal third-person views.

Training windows come from LeRobot's loader (`observation_delta_indices` = the last T steps, so
every camera of the window is decoded by its workers). The goal frame of a window (H ~ U[min, max]
steps after its current step) and the planner features are handled here: see
`planner_feature_reuse` and feature_cache.py.

Inference replans every step: the planner runs on the current views and the goal frame that the
prompt video gives for this step (prompting.py); the tokens of the previous T - 1 steps are kept.
"""

from __future__ import annotations

import logging
from collections import deque
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION
from lerobot_mimicplay.hub import hub_is_offline, require_local_checkpoint
from lerobot_mimicplay.policies.common.augment import random_shift
from lerobot_mimicplay.policies.common.frames import DatasetFrames, sample_goal_indices
from lerobot_mimicplay.policies.common.gmm import (
    GaussianMixtureHead,
    MixtureParams,
    mixture_log_prob,
    mixture_most_likely_mean,
    mixture_sample,
    mixture_sampled_mode_mean,
)
from lerobot_mimicplay.policies.common.vision import ImageEncoder, inference_copy
from lerobot_mimicplay.policies.common.bf16_inference import Bf16Copy, GroupedEncoders, can_group, resolve_acceleration
from lerobot_mimicplay.policies.mimicplay_planner.modeling_mimicplay_planner import LatentPlanner, mlp, module_key

from .configuration_mimicplay import MimicPlayConfig
from .feature_cache import FrameFeatureCache, checkpoint_cache_folder, first_positions
from .gpt import CausalTransformer
from .plan_normalizer import PlanStandardizer
from .planner_checkpoint import freeze, load_planner, planner_config_from_dict, planner_config_to_dict
from .processor_mimicplay import PACKED_LAYOUT_KEY, SPLIT_PACKED_STATE_STEP, packed_layout
from .prompting import PromptLibrary, PromptProgress, prompt_time_scale

logger = logging.getLogger(__name__)

ENCODE_CHUNK = 64  # frames per encoder call when encoding many frames without gradients
CACHE_CHECK_FRAMES = 8  # frames of a saved feature cache encoded again before a resumed run trusts it
# Optional batch entry: the goal frame (dataset index) of each window, instead of sampling one.
# For diagnostics (benchmarks/controller_goal_use.py swaps goals between tasks); training samples.
GOAL_INDEX = "mimicplay.goal_index"


class MimicPlayPolicy(PreTrainedPolicy):
    """Stage 2 (and the GC-BC baseline) for `lerobot-train` / `lerobot-eval` / `lerobot-rollout`."""

    config_class = MimicPlayConfig
    name = "mimicplay"

    def __init__(
        self,
        config: MimicPlayConfig,
        dataset_meta: Any | None = None,
        weights_from_checkpoint: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(config)
        self.config = config
        self.planner: LatentPlanner | None = None
        if config.use_planner:
            self._build_planner(weights_from_checkpoint)
        config.validate_features()

        if config.use_planner:
            self.conditioning_keys = list(self.planner.image_keys)
            self.view_feature_dim = self.planner.config.image_feature_dim
            conditioning_dim = self.planner.config.latent_plan_dim
        else:
            self.conditioning_keys = list(config.goal_image_keys)
            self.goal_encoders = nn.ModuleDict({module_key(k): self._image_encoder() for k in self.conditioning_keys})
            self.view_feature_dim = config.image_feature_dim
            conditioning_dim = 2 * len(self.conditioning_keys) * config.image_feature_dim

        if config.oracle_task_input:
            if not config.oracle_tasks and dataset_meta is not None:
                config.oracle_tasks = episode_task_names(dataset_meta)
            if not config.oracle_tasks:
                raise ValueError(
                    "oracle_task_input=true needs its task list: build the policy with the training dataset "
                    "(lerobot-train does) or set --policy.oracle_tasks='[\"task a\", \"task b\"]'."
                )
        oracle_dim = len(config.oracle_tasks) if config.oracle_task_input else 0
        state_dim = config.input_features[config.state_key].shape[0]
        action_dim = config.output_features[ACTION].shape[0] if ACTION in config.output_features else 7
        self.wrist_encoder = self._image_encoder()
        if config.wrist_encoder_train_steps is not None:
            # Training steps the wrist encoder has had; a weight, so a checkpoint (and --resume) keeps it.
            self.register_buffer("wrist_encoder_steps", torch.zeros((), dtype=torch.long))
        self.plan_normalizer = (
            PlanStandardizer(conditioning_dim, config.plan_stats_steps) if config.plan_normalization == "standard" else None
        )
        self.proprio = nn.Linear(state_dim, config.proprio_feature_dim)
        self.token = nn.Linear(
            config.image_feature_dim + config.proprio_feature_dim + conditioning_dim + oracle_dim, config.n_embd
        )
        self.transformer = CausalTransformer(
            config.context_length, config.n_layer, config.n_head, config.n_embd, config.dropout
        )
        head_input_dim = config.n_embd + (conditioning_dim + oracle_dim if config.conditioning_to_head else 0)
        self.head = mlp(head_input_dim, config.head_hidden_dims)
        self.action_head = GaussianMixtureHead(
            config.head_hidden_dims[-1],
            action_dim,
            config.gmm_modes,
            config.gmm_min_std,
            config.gmm_std_activation,
            tanh_means=True,  # actions are MIN_MAX-normalised to [-1, 1]
        )

        self._train_root: Path | None = None
        self._train_repo_id: str | None = None
        self._train_frames: DatasetFrames | None = None
        self._caches: dict[str, FrameFeatureCache] = {}
        self._resume_caches_from: Path | None = None  # a training checkpoint's feature_cache folder
        self._wrist_caches: dict[str, FrameFeatureCache] = {}  # frozen wrist encoder's features per frame
        self._frozen_wrist: dict[str, nn.Module] = {}  # its fused copy (a dict: not a submodule, not saved)
        self._prompts: PromptLibrary | None = None
        self._prompt_banks: dict[int, Tensor] = {}
        self._unscaled_prompts_warned: set[int] = set()
        # Gradient-free stand-ins of the encoders (and transformer), per purpose: "train" (the frozen
        # planner's encoders during stage-2 training) and "infer" (select_action).
        self._stand_ins: dict[str, dict[str, nn.Module]] = {}
        self.reset()
        if dataset_meta is not None:
            self.attach_dataset(dataset_meta.root, dataset_meta.repo_id)
            if not config.demo_lengths:  # a fresh training run: record the demos' pace per task
                config.demo_lengths = mean_episode_lengths(dataset_meta)

    # ------------------------------------------------------------------------------ construction
    def _image_encoder(self) -> ImageEncoder:
        cfg = self.config
        return ImageEncoder(
            cfg.image_feature_dim,
            cfg.vision_backbone,
            cfg.pretrained_backbone_weights,
            cfg.spatial_softmax_keypoints,
            cfg.vision_resnet_stages,
        )

    def _build_planner(self, weights_from_checkpoint: bool) -> None:
        """Fresh training reads the stage-1 folder and embeds its config; loading a stage-2 checkpoint
        rebuilds the planner from the embedded config (its weights are in this checkpoint)."""
        cfg = self.config
        if weights_from_checkpoint:
            if cfg.planner_config is None:
                raise ValueError(
                    "This mimicplay checkpoint has no embedded planner config (config.json: planner_config); "
                    "it was not written by this version of lerobot-mimicplay. Retrain stage 2."
                )
            planner_cfg = planner_config_from_dict(cfg.planner_config)
            planner_cfg.device = cfg.device
            self.planner = LatentPlanner(planner_cfg)
            freeze(self.planner)
            return
        if cfg.planner_path is None:
            raise ValueError(
                "mimicplay (stage 2) needs the stage-1 planner: pass `--policy.planner_path=DIR` (a "
                "mimicplay_planner checkpoint, e.g. outputs/train/RUN/checkpoints/last/pretrained_model), or "
                "train the GC-BC baseline with `--policy.use_planner=false`."
            )
        planner_cfg, self.planner = load_planner(cfg.planner_path, device="cpu")
        cfg.planner_config = planner_config_to_dict(planner_cfg)

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, **kwargs: Any) -> MimicPlayPolicy:
        """Load a stage-2 folder; it is self-contained (planner config and weights inside).

        Loads strictly: a checkpoint missing any weight (e.g. the planner's) is an error, not a
        silently random module."""
        path = Path(str(pretrained_name_or_path)).expanduser()
        if path.exists() or hub_is_offline():  # a Hub id is only tried when the Hub is on
            pretrained_name_or_path = require_local_checkpoint(path, what="mimicplay (stage-2) checkpoint")
        kwargs.setdefault("strict", True)
        try:
            policy = super().from_pretrained(pretrained_name_or_path, weights_from_checkpoint=True, **kwargs)
        except RuntimeError as err:
            if "plan_normalizer." not in str(err):
                raise
            raise ValueError(
                f"{pretrained_name_or_path}: the checkpoint's plan standardisation does not match "
                "plan_normalization in the config (a run trained with 'none' cannot be loaded or resumed with "
                "'standard', nor the other way round): leave --policy.plan_normalization as the run was trained, "
                "or start a new run."
            ) from err
        policy._resume_caches_from = checkpoint_cache_folder(path) if path.exists() else None
        norm = policy.plan_normalizer
        if norm is not None and norm.gathering:
            logger.warning(
                "%s: its plan statistics cover %d of plan_stats_steps=%d training batches; inference uses them as "
                "they are, and training on from here (--resume) gathers the rest.",
                pretrained_name_or_path, int(norm.batches_seen), norm.steps,
            )
        return policy

    # ----------------------------------------------------------------------------------- modes
    def train(self, mode: bool = True) -> MimicPlayPolicy:
        super().train(mode)
        if self.planner is not None:
            self.planner.eval()  # frozen: dropout off, BatchNorm statistics fixed
        if self.wrist_encoder_frozen:
            self.wrist_encoder.eval()
        if mode:
            # Trainable weights will change: inference copies and (GC-BC) prompt banks go stale. The
            # frozen planner's training copies stay valid (LeRobot calls train() at every step).
            self._invalidate_inference_state(keep_frozen=True)
        return self

    def load_state_dict(self, state_dict: Any, strict: bool = True, assign: bool = False) -> Any:
        result = super().load_state_dict(state_dict, strict=strict, assign=assign)
        self._invalidate_inference_state()
        self._wrist_caches, self._frozen_wrist = {}, {}  # features of the weights before
        if self.wrist_encoder_frozen:
            self.wrist_encoder.eval()
        return result

    @property
    def wrist_encoder_frozen(self) -> bool:
        """Whether the wrist encoder has had its `wrist_encoder_train_steps` and is now fixed."""
        limit = self.config.wrist_encoder_train_steps
        return limit is not None and int(self.wrist_encoder_steps) >= limit

    def _invalidate_inference_state(self, keep_frozen: bool = False) -> None:
        self._stand_ins = {k: v for k, v in self._stand_ins.items() if keep_frozen and k == "train"}
        if not (keep_frozen and self.planner is not None):
            self._prompt_banks = {}  # planner banks depend on the frozen planner only

    def reset(self) -> None:
        """Start of an episode: forget the token history and the prompt progress of every env."""
        self._history: deque[tuple[Tensor, ...]] | None = None
        self._progress: dict[int, tuple[str, PromptProgress]] = {}

    def get_optim_params(self) -> Any:
        return [p for p in self.parameters() if p.requires_grad]

    # ------------------------------------------------------------------------------ data sources
    def attach_dataset(self, root: str | Path, repo_id: str | None = None) -> None:
        """Name the training dataset whose goal frames `forward` reads (lerobot-train does this)."""
        self._train_root, self._train_repo_id = Path(root), repo_id
        self._train_frames = None

    def _training_frames(self) -> DatasetFrames:
        if self._train_frames is None:
            if self._train_root is None:
                raise RuntimeError(
                    "mimicplay.forward needs the training dataset to read goal frames: it is set by lerobot-train "
                    "(dataset_meta) or by `policy.attach_dataset(root)`."
                )
            self._train_frames = DatasetFrames(self._train_root, self._train_repo_id, (), self.config.video_backend)
        return self._train_frames

    # -------------------------------------------------------------------------------- features
    def _stand_ins_for(self, purpose: str) -> dict[str, nn.Module] | None:
        """Gradient-free module copies: for training the frozen planner's encoders (float32, fused
        unless acceleration is "none"); for inference every encoder and the transformer, as
        configured (see `inference_acceleration`)."""
        if purpose in self._stand_ins:
            return self._stand_ins[purpose]
        device = next(self.parameters()).device
        acceleration = resolve_acceleration(self.config.inference_acceleration, device)
        if purpose == "train":
            if self.planner is None or acceleration == "none":
                return None
            acceleration = "fused"  # float32 features; compiled graphs would recompile per frame count
        if purpose == "infer" and acceleration == "bf16":
            self._stand_ins[purpose] = self._bf16_stand_ins()
            return self._stand_ins[purpose]
        if self.planner is not None:
            stand_ins = self.planner.stand_in_encoders(acceleration)
        else:
            stand_ins = {k: inference_copy(self.goal_encoders[module_key(k)], acceleration) for k in self.conditioning_keys}
        if purpose == "infer":
            stand_ins["wrist"] = inference_copy(self.wrist_encoder, acceleration)
            stand_ins["transformer"] = (
                inference_copy(self.transformer, acceleration) if acceleration == "compile" else self.transformer
            )
        self._stand_ins[purpose] = stand_ins
        return self._stand_ins[purpose]

    def _view_encoders(self) -> list[nn.Module]:
        """The conditioning views' encoders (planner's or GC-BC's), in `conditioning_keys` order."""
        source = self.planner.encoders if self.planner is not None else self.goal_encoders
        return [source[module_key(k)] for k in self.conditioning_keys]

    def _bf16_stand_ins(self) -> dict[str, nn.Module]:
        """All step encoders as one grouped bf16 network (common/bf16_inference.py) where their trunks
        match, else fused per-view copies; the transformer as a bf16 copy."""
        encoders = [*self._view_encoders(), self.wrist_encoder]
        if can_group(encoders):
            stand_ins: dict[str, nn.Module] = {"grouped": GroupedEncoders(encoders)}
        else:
            stand_ins = {k: inference_copy(e, "fused") for k, e in zip(self.conditioning_keys, encoders[:-1])}
            stand_ins["wrist"] = inference_copy(self.wrist_encoder, "fused")
        stand_ins["transformer"] = Bf16Copy(self.transformer)
        return stand_ins

    def _encode_step(self, batch: dict[str, Any], stand_ins: dict[str, nn.Module]) -> tuple[Tensor, Tensor]:
        """Current per-view features (N, V, F) and wrist features (N, F) of one observation."""
        if "grouped" in stand_ins:
            images = [batch[k] for k in self.conditioning_keys] + [batch[self.config.wrist_image_key]]
            *views, wrist = stand_ins["grouped"](images)
            return torch.stack(views, dim=-2), wrist
        current = self._encode_conditioning_views({k: batch[k] for k in self.conditioning_keys}, "infer")
        return current, stand_ins["wrist"](batch[self.config.wrist_image_key])

    def _encode_conditioning_views(self, images: dict[str, Tensor], purpose: str = "train") -> Tensor:
        """{view: (N, 3, H, W)} -> (N, V, F) with the planner's (frozen) or GC-BC's encoders."""
        stand_ins = None if torch.is_grad_enabled() else self._stand_ins_for(purpose)
        if self.planner is not None:
            return self.planner.encode(images, stand_ins)
        if stand_ins is not None:
            return torch.stack([stand_ins[k](images[k]) for k in self.conditioning_keys], dim=-2)
        return torch.stack([self.goal_encoders[module_key(k)](images[k]) for k in self.conditioning_keys], dim=-2)

    @torch.no_grad()
    def _encode_many(self, images: dict[str, Tensor], purpose: str = "train") -> Tensor:
        n = len(next(iter(images.values())))
        parts = [
            self._encode_conditioning_views({k: v[i : i + ENCODE_CHUNK] for k, v in images.items()}, purpose)
            for i in range(0, n, ENCODE_CHUNK)
        ]
        return torch.cat(parts) if parts else torch.zeros(0, len(self.conditioning_keys), self.view_feature_dim)

    def _conditioning(self, current: Tensor, goal: Tensor, effector: Tensor) -> Tensor:
        """c_t from per-view features of the current (..., V, F) and goal (..., V, F) frames."""
        if self.planner is not None:
            with torch.no_grad():
                plan = self.planner.plan(current, goal, effector)
            return plan if self.plan_normalizer is None else self.plan_normalizer(plan)
        return torch.cat([current.flatten(-2), goal.flatten(-2)], dim=-1)

    def _with_oracle_task(self, conditioning: Tensor, task_lists: list[list[str]]) -> Tensor:
        """c_t with `oracle_task_input`'s one-hot of each window's goal task appended (unchanged when
        the option is off). `task_lists`: per window, its goal's task strings; the first one in
        `oracle_tasks` is hot, none when no string is there."""
        names = self.config.oracle_tasks
        if not self.config.oracle_task_input:
            return conditioning
        if len(task_lists) != conditioning.shape[0]:
            raise ValueError(f"{len(task_lists)} goal tasks for {conditioning.shape[0]} windows.")
        one_hot = torch.zeros(len(task_lists), len(names), dtype=conditioning.dtype, device=conditioning.device)
        for row, tasks in enumerate(task_lists):
            hot = next((names.index(task) for task in tasks if task in names), None)
            if hot is not None:
                one_hot[row, hot] = 1.0
        shape = (len(task_lists),) + (1,) * (conditioning.ndim - 2) + (len(names),)
        return torch.cat([conditioning, one_hot.reshape(shape).expand(*conditioning.shape[:-1], -1)], dim=-1)

    def _tokens(
        self, wrist_features: Tensor, state: Tensor, conditioning: Tensor, observation_kept: Tensor | None = None
    ) -> Tensor:
        """One token per step from [wrist, proprio, c_t]; `observation_kept` ((B, 1, 1), 0 or 1) zeroes
        the first two for the windows it marks 0 (`observation_dropout`)."""
        observation = torch.cat([wrist_features, self.proprio(state)], dim=-1)
        if observation_kept is not None:
            observation = observation * observation_kept.to(observation.dtype)
        return self.token(torch.cat([observation, conditioning], dim=-1))

    def _action_mixture(self, hidden: Tensor, conditioning: Tensor) -> MixtureParams:
        """The action mixture from the transformer's output and, with `conditioning_to_head`, the
        same positions' conditioning c_t beside it."""
        if self.config.conditioning_to_head:
            hidden = torch.cat([hidden, conditioning.to(hidden.dtype)], dim=-1)
        return self.action_head(self.head(hidden))

    def _observation_kept(self, windows: int, device: torch.device) -> Tensor | None:
        """Per training window, 0 with probability `observation_dropout` (the window sees only its
        conditioning), else 1; None when the option is off or the policy is not training."""
        if not (self.training and self.config.observation_dropout):
            return None
        drop = torch.rand(windows, 1, 1, device=device) < self.config.observation_dropout
        return (~drop).float()

    # ---------------------------------------------------------------------------------- training
    def forward(self, batch: dict[str, Any], reduction: str = "mean") -> tuple[Tensor, dict[str, float]]:
        contrast = self.training and self.config.goal_contrast_weight > 0  # diagnostics measure the NLL only
        params, other, info = self._window_mixtures(batch, contrast)
        nll = -mixture_log_prob(params, batch[ACTION])  # (B, T)
        keep = ~batch["action_is_pad"] if "action_is_pad" in batch else torch.ones_like(nll, dtype=torch.bool)
        keep = keep.to(nll.device).float()
        per_sample = (nll * keep).sum(1) / keep.sum(1).clamp(min=1)
        loss = (nll * keep).sum() / keep.sum().clamp(min=1)
        info = {"action_nll": loss.item(), **info}  # every position alike, with or without the weight
        if self.training and self.config.episode_start_weight != 1.0:  # diagnostics measure all alike
            weight = keep * self._episode_start_weights(batch, nll.shape[1]).to(nll.device)
            per_sample = (nll * weight).sum(1) / weight.sum(1).clamp(min=1e-6)
            loss = (nll * weight).sum() / weight.sum().clamp(min=1e-6)
        if other is not None:
            other_params, paired = other
            term, term_per_sample, gap = goal_contrast_term(nll, -mixture_log_prob(other_params, batch[ACTION]), keep * paired[:, None])
            loss = loss + self.config.goal_contrast_weight * term
            per_sample = per_sample + self.config.goal_contrast_weight * term_per_sample
            info.update(goal_contrast=term.item(), goal_contrast_gap=gap, goal_contrast_pairs=float(paired.sum().item()))
        if self.config.wrist_encoder_train_steps is not None:
            self._count_wrist_training_step()
        return (per_sample if reduction == "none" else loss), info

    def _episode_start_weights(self, batch: dict[str, Any], length: int) -> Tensor:
        """(B, T) loss weights: `episode_start_weight` where a window position is among the first
        `episode_start_frames` frames of its episode, else 1.
        Positions come from the batch's dataset `index` and its episode's first frame (LeRobot's
        pre-processor passes `index` and `episode_index` on, not `frame_index`)."""
        cfg = self.config
        start, _ = self._training_frames().episode_bounds(batch["episode_index"].reshape(-1))
        current = batch["index"].reshape(-1).long().cpu() - start
        position = current[:, None] + torch.arange(1 - length, 1)[None, :]
        first = (position >= 0) & (position < cfg.episode_start_frames)
        return torch.where(first, cfg.episode_start_weight, 1.0)

    def window_mixture(self, batch: dict[str, Any]) -> tuple[MixtureParams, dict[str, float]]:
        """The action mixture at every position of the batch's windows ((B, T) leading dims), before
        forward's loss; one goal per window (`GOAL_INDEX` or sampled). Public so that a diagnostic can
        set it beside select_action on the same frames (benchmarks/inference_parity.py)."""
        params, _, info = self._window_mixtures(batch, contrast=False)
        return params, info

    def _window_mixtures(
        self, batch: dict[str, Any], contrast: bool
    ) -> tuple[MixtureParams, tuple[MixtureParams, Tensor] | None, dict[str, float]]:
        """window_mixture's mixture and, with `contrast`, the same windows' mixture under the plan of a
        partner window's goal of another task, with the (B,) mask of windows that found a partner."""
        cfg = self.config
        batch = self._with_window_axis(batch)
        wrist = batch[cfg.wrist_image_key]
        if wrist.ndim != 5:
            raise ValueError(
                f"mimicplay.forward expects windows of {cfg.context_length} steps ((B, T, C, H, W) images); got "
                f"{tuple(wrist.shape)}. LeRobot builds them from the config's observation_delta_indices."
            )
        b, t = wrist.shape[:2]
        frames = self._training_frames()
        index = batch["index"].reshape(-1).long().cpu()
        start, end = frames.episode_bounds(batch["episode_index"].reshape(-1))
        window = window_frame_indices(index, start, t)
        if GOAL_INDEX in batch:
            goal_index = batch[GOAL_INDEX].reshape(-1).long().cpu()
            if len(goal_index) != b or goal_index.min() < 0 or goal_index.max() >= frames.num_frames:
                raise ValueError(
                    f"batch['{GOAL_INDEX}'] must hold one dataset frame index per window ({b}) in [0, "
                    f"{frames.num_frames}); got {goal_index.tolist()}."
                )
        else:
            goal_index = sample_goal_indices(index, end, cfg.goal_horizon_min, cfg.goal_horizon_max)

        current, goal, encoded = self._window_features(batch, frames, window, goal_index)
        effector = batch.get(cfg.effector_key)
        goal_tasks = frames.frame_tasks(goal_index) if (cfg.oracle_task_input or contrast) else []

        def conditioning_for(order: Tensor | None) -> Tensor:  # windows' goals, or those of `order`'s windows
            goals = goal if order is None else goal[order.to(goal.device)]
            tasks = goal_tasks if order is None else [goal_tasks[i] for i in order.tolist()]
            return self._with_oracle_task(self._conditioning(current, goals[:, None].expand_as(current), effector), tasks)

        wrist_features, wrist_encoded = self._wrist_window_features(wrist, window, frames)
        kept = self._observation_kept(b, wrist_features.device)
        state = batch[cfg.state_key]
        conditioning = conditioning_for(None)
        hidden = self.transformer(self._tokens(wrist_features, state, conditioning, kept))
        info = {"planner_frames_encoded": float(encoded)}
        if kept is not None:
            info["observation_dropped"] = float(b - kept.sum().item())
        if cfg.wrist_encoder_train_steps is not None:
            info["wrist_frames_encoded"] = float(wrist_encoded)
        other = None
        if contrast:
            partner, paired = contrast_partners(goal_tasks)
            with torch.no_grad():  # a frozen planner's plan needs none; keeps plan statistics to the true pairs
                other_conditioning = conditioning_for(partner)
            other_hidden = self.transformer(self._tokens(wrist_features, state, other_conditioning, kept))
            other = (self._action_mixture(other_hidden, other_conditioning), paired.to(hidden.device))
        return self._action_mixture(hidden, conditioning), other, info

    def _with_window_axis(self, batch: dict[str, Any]) -> dict[str, Any]:
        """The batch with its window images as (B, T, C, H, W). LeRobot's dataset drops the time axis
        of video frames queried at a single timestamp, so with `context_length` 1 they come as
        (B, C, H, W); state and actions keep theirs."""
        if self.config.context_length != 1:
            return batch
        keys = [self.config.wrist_image_key, *self.conditioning_keys]
        return {k: (v.unsqueeze(1) if k in keys and isinstance(v, Tensor) and v.ndim == 4 else v) for k, v in batch.items()}

    def _count_wrist_training_step(self) -> None:
        """One more training step for a wrist encoder that is still trained; freeze it at the limit."""
        if not (self.training and torch.is_grad_enabled()) or self.wrist_encoder_frozen:
            return
        self.wrist_encoder_steps += 1
        if self.wrist_encoder_frozen:
            logger.info(
                "mimicplay: the wrist encoder had its %d training steps; it is frozen from now on and its features "
                "are cached per frame (wrist_encoder_train_steps).", self.config.wrist_encoder_train_steps,
            )
            self.wrist_encoder.eval()

    def _wrist_window_features(self, wrist: Tensor, window: Tensor, frames: DatasetFrames) -> tuple[Tensor, int]:
        """Wrist features (B, T, F) of a window and how many frames went through the encoder.

        Shifted at random in training if `wrist_random_shift_px` says so; with `wrist_grad_frames` =
        k only the last k frames carry gradient. Two encoder calls then normalise their BatchNorm
        batches separately (the no-gradient frames in train mode too), as ghost batches would.
        Once the encoder is frozen (`wrist_encoder_train_steps`), features come from a per-frame
        cache keyed by the dataset index of each window frame (`window`)."""
        b, t = wrist.shape[:2]
        if self.wrist_encoder_frozen:
            return self._cached_wrist_features(wrist, window, frames)
        if self.training and self.config.wrist_random_shift_px:
            wrist = random_shift(wrist, self.config.wrist_random_shift_px)
        k = self.config.wrist_grad_frames
        if k is None or k >= t or not torch.is_grad_enabled():
            return self.wrist_encoder(wrist.flatten(0, 1)).unflatten(0, (b, t)), b * t
        with torch.no_grad():
            early = self.wrist_encoder(wrist[:, : t - k].flatten(0, 1)).unflatten(0, (b, t - k))
        late = self.wrist_encoder(wrist[:, t - k :].flatten(0, 1)).unflatten(0, (b, k))
        return torch.cat([early, late], dim=1), b * t

    def _cached_wrist_features(self, wrist: Tensor, window: Tensor, frames: DatasetFrames) -> tuple[Tensor, int]:
        """Frozen wrist features (B, T, F): frames never seen before are encoded from the batch's
        images (every window frame is in it), the rest looked up."""
        b, t = window.shape
        key = str(frames.root)
        if key not in self._wrist_caches:
            self._wrist_caches[key] = self._new_cache("wrist", frames, 1, self.config.image_feature_dim, wrist.device)
        cache = self._wrist_caches[key]
        flat = window.flatten()
        todo = cache.missing(flat)
        if len(todo):
            first_position = first_positions(flat)
            rows = torch.tensor([first_position[int(i)] for i in todo.tolist()], device=wrist.device)
            images = wrist.flatten(0, 1)[rows]
            encoder = self._frozen_wrist_encoder()
            with torch.no_grad():
                encoded = torch.cat([encoder(images[i : i + ENCODE_CHUNK]) for i in range(0, len(images), ENCODE_CHUNK)])
            cache.store(todo, encoded[:, None])
        cache.count(len(flat), len(todo))
        return cache.lookup(flat)[:, 0].unflatten(0, (b, t)), len(todo)

    def _frozen_wrist_encoder(self) -> nn.Module:
        """The frozen wrist encoder for the cache, fused like the planner's training stand-ins."""
        if "wrist" not in self._frozen_wrist:
            device = next(self.parameters()).device
            acceleration = resolve_acceleration(self.config.inference_acceleration, device)
            self._frozen_wrist["wrist"] = inference_copy(self.wrist_encoder, "none" if acceleration == "none" else "fused")
        return self._frozen_wrist["wrist"]

    def _window_features(
        self, batch: dict[str, Any], frames: DatasetFrames, window: Tensor, goal_index: Tensor
    ) -> tuple[Tensor, Tensor, int]:
        """Per-view features of every window frame (B, T, V, F) and of the goal frames (B, V, F), and
        how many frames went through the encoders."""
        keys = self.conditioning_keys
        b, t = window.shape
        device = batch[keys[0]].device
        reuse = self.config.planner_feature_reuse if self.planner is not None else "none"
        if reuse == "none":
            grad = self.planner is None and torch.is_grad_enabled()  # GC-BC trains its encoders end to end
            with torch.set_grad_enabled(grad):
                current = self._current_view_features({k: batch[k] for k in keys}, grad)
                goal = self._encode_conditioning_views({k: frames.images(k, goal_index).to(device) for k in keys})
            return current, goal, b * t + b

        wanted = torch.cat([window.flatten(), goal_index])
        if reuse == "cache":
            cache = self._cache_for(frames, device)
            todo = cache.missing(wanted)
        else:
            todo = torch.unique(wanted)
        features = self._encode_frames(todo, batch, window.flatten(), frames, device)
        if reuse == "cache":
            cache.store(todo, features)
            cache.count(len(wanted), len(todo))
            all_features = cache.lookup(wanted)
        else:
            position = {int(i): p for p, i in enumerate(todo.tolist())}
            all_features = features[torch.tensor([position[int(i)] for i in wanted.tolist()], dtype=torch.long)]
        return all_features[: b * t].unflatten(0, (b, t)), all_features[b * t :], len(todo)

    def _current_view_features(self, windows: dict[str, Tensor], grad: bool) -> Tensor:
        """Per-view features (B, T, V, F) of the window images {view: (B, T, C, H, W)}; with
        `conditioning_grad_frames` = k (GC-BC) only the last k frames carry gradient, the earlier
        ones encoded without it in a call of their own (its own BatchNorm batch, as for the wrist)."""
        b, t = next(iter(windows.values())).shape[:2]
        k = self.config.conditioning_grad_frames
        if not grad or k is None or k >= t:
            return self._encode_conditioning_views({key: v.flatten(0, 1) for key, v in windows.items()}).unflatten(0, (b, t))
        with torch.no_grad():
            early = self._encode_conditioning_views({key: v[:, : t - k].flatten(0, 1) for key, v in windows.items()})
        late = self._encode_conditioning_views({key: v[:, t - k :].flatten(0, 1) for key, v in windows.items()})
        return torch.cat([early.unflatten(0, (b, t - k)), late.unflatten(0, (b, k))], dim=1)

    def _encode_frames(
        self, todo: Tensor, batch: dict[str, Any], window_flat: Tensor, frames: DatasetFrames, device: torch.device
    ) -> Tensor:
        """Features of frames `todo`, taking images from the batch's windows where the frame is one of
        them (already decoded by the loader) and decoding the rest (goal frames) from disk."""
        if len(todo) == 0:
            return torch.zeros(0, len(self.conditioning_keys), self.view_feature_dim, device=device)
        first_position = first_positions(window_flat)
        from_batch = [i for i, frame in enumerate(todo.tolist()) if frame in first_position]
        from_disk = [i for i, frame in enumerate(todo.tolist()) if frame not in first_position]
        images = {}
        for key in self.conditioning_keys:
            parts = []
            if from_batch:
                rows = torch.tensor([first_position[int(todo[i])] for i in from_batch])
                parts.append(batch[key].flatten(0, 1)[rows.to(device)])
            if from_disk:
                parts.append(frames.images(key, todo[from_disk]).to(device))
            images[key] = torch.cat(parts)
        encoded = self._encode_many(images)
        order = torch.tensor(from_batch + from_disk)
        out = torch.empty_like(encoded)
        out[order.to(device)] = encoded
        return out

    def _cache_for(self, frames: DatasetFrames, device: torch.device) -> FrameFeatureCache:
        key = str(frames.root)
        if key not in self._caches:
            self._caches[key] = self._new_cache("planner", frames, len(self.conditioning_keys), self.view_feature_dim, device)
        return self._caches[key]

    # ------------------------------------------------------------------- persisted feature caches
    def _new_cache(self, kind: str, frames: DatasetFrames, views: int, dim: int, device: torch.device) -> FrameFeatureCache:
        """An empty cache, or (a run resumed from a training checkpoint, `persist_feature_caches`)
        the one saved with that checkpoint, once a few of its frames encode to what it holds."""
        folder = self._resume_caches_from
        if folder is None or not self.config.persist_feature_caches:
            return FrameFeatureCache(frames.index_capacity, views, dim, device)
        cache, why = FrameFeatureCache.load(folder / f"{kind}.safetensors", frames.index_capacity, views, dim, str(frames.root), device)
        if cache is not None and (stale := self._stale_cache_problem(kind, cache, frames, device)):
            cache, why = None, stale
        if cache is None:
            logger.info("mimicplay: the %s feature cache starts empty: %s.", kind, why)
            return FrameFeatureCache(frames.index_capacity, views, dim, device)
        logger.info("mimicplay: %s feature cache resumed: %s.", kind, why)
        return cache

    def _stale_cache_problem(self, kind: str, cache: FrameFeatureCache, frames: DatasetFrames, device: torch.device) -> str | None:
        """Why a saved cache is not this run's (its frames encode otherwise now: other weights, or the
        dataset rewritten in place), or None. Checks up to CACHE_CHECK_FRAMES frames spread over it."""
        stored = cache.stored_index()
        if len(stored) == 0:
            return None
        picks = stored[torch.linspace(0, len(stored) - 1, min(CACHE_CHECK_FRAMES, len(stored))).round().long().unique()]
        with torch.no_grad():
            if kind == "wrist":
                fresh = self._frozen_wrist_encoder()(frames.images(self.config.wrist_image_key, picks).to(device))[:, None]
            else:
                fresh = self._encode_frames(picks, {}, torch.zeros(0, dtype=torch.long), frames, device)
        saved = cache.lookup(picks).to(fresh.device, fresh.dtype)
        if torch.allclose(fresh, saved, rtol=1e-3, atol=1e-4):
            return None
        worst = (fresh - saved).abs().max().item()
        return f"its frames encode differently now (largest difference {worst:.3g} over {len(picks)} frames checked)"

    def _save_pretrained(self, save_directory: Path, state_dict: dict[str, Tensor] | None = None) -> None:
        """The model as LeRobot saves it; in a training checkpoint also the feature caches of the
        training dataset, beside `pretrained_model` (`persist_feature_caches`)."""
        super()._save_pretrained(save_directory, state_dict)
        folder = checkpoint_cache_folder(save_directory)
        if folder is None or not self.config.persist_feature_caches or self._train_frames is None:
            return
        source = str(self._train_frames.root)
        caches = {"planner": self._caches.get(source), "wrist": self._wrist_caches.get(source)}
        for kind, cache in caches.items():
            if cache is not None and bool(cache.filled.any()):
                folder.mkdir(exist_ok=True)
                cache.save(folder / f"{kind}.safetensors", source)

    # --------------------------------------------------------------------------------- inference
    def _prompt_library(self) -> PromptLibrary:
        if self._prompts is None:
            cfg = self.config
            if cfg.prompt_dataset_root is None:
                raise ValueError(
                    "mimicplay picks its goal frames from a prompt video at inference: pass "
                    "`--policy.prompt_dataset_root=DIR` (a prompt dataset, e.g. from `mimicplay-generate prompts`)."
                )
            valid_key = self.planner.config.effector_valid_key if self.planner is not None else None
            self._prompts = PromptLibrary(
                cfg.prompt_dataset_root,
                cfg.prompt_dataset_repo_id,
                self.conditioning_keys,
                cfg.effector_key,
                valid_key,
                cfg.video_backend,
            )
        return self._prompts

    def _prompt_bank(self, episode: int, device: torch.device) -> Tensor:
        """Per-view features (L, V, F) of every frame of a prompt episode, computed once: the encoders
        are fixed at inference, and this keeps the per-step cost to the current frames."""
        if episode not in self._prompt_banks:
            library = self._prompt_library()
            images = {k: library.images(k, episode) for k in self.conditioning_keys}
            for key, frames in images.items():
                expected = tuple(self.config.input_features[key].shape[-2:])
                if tuple(frames.shape[-2:]) != expected:
                    raise ValueError(
                        f"Prompt '{library.root}' has {key} frames of size {tuple(frames.shape[-2:])}, but the policy was "
                        f"trained on {expected}: record the prompt at the training resolution."
                    )
            # Encoded with the training-time stand-ins: a prompt bank is encoded in chunks whose size
            # varies, which compiled graphs would keep recompiling for (fused and plain agree).
            self._prompt_banks[episode] = self._encode_many({k: v.to(device) for k, v in images.items()}, "train")
        return self._prompt_banks[episode]

    @torch.no_grad()
    def prepare_prompts(self, tasks: list[str]) -> None:
        """Encode the prompt videos of `tasks` now (otherwise done at a task's first step, which then
        takes ~1 s per 100 prompt frames on a CPU): call before a real-robot episode starts."""
        self.eval()
        device = next(self.parameters()).device
        library = self._prompt_library()
        for task in tasks:
            self._prompt_bank(library.episode_for(task), device)

    def _progress_for(self, env: int, task: str) -> PromptProgress:
        current = self._progress.get(env)
        if current is None or current[0] != task:
            cfg = self.config
            library = self._prompt_library()
            episode = library.episode_for(task)
            path, valid = library.effector_path(episode)
            scale = self._prompt_time_scale(library, episode, len(path))
            progress = PromptProgress(
                path,
                valid,
                cfg.prompt_mode,
                round(cfg.prompt_goal_gap * scale),
                max(1, round(cfg.prompt_search_window * scale)),
                scaled_max_wait(cfg.prompt_max_wait, scale),
                episode,
                time_scale=scale,
            )
            self._progress[env] = (task, progress)
        return self._progress[env][1]

    def _prompt_time_scale(self, library: PromptLibrary, episode: int, length: int) -> float:
        """How much slower (>1) or faster (<1) the prompt episode is than the training demos."""
        cfg = self.config
        if not cfg.prompt_time_scaling or cfg.prompt_mode != "progress" or not cfg.demo_lengths:
            return 1.0
        tasks = library.task_strings(episode)
        scale = prompt_time_scale(tasks, length, cfg.demo_lengths)
        if scale is not None:
            return scale
        # An unseen task: no demo says how long it takes the robot, but the library's prompts of
        # trained tasks say how fast its demonstrator works (a human prompt would otherwise aim its
        # goal near its last frame from the first step).
        pace = library.pace(cfg.demo_lengths)
        if episode not in self._unscaled_prompts_warned:
            self._unscaled_prompts_warned.add(episode)
            if pace is None:
                logger.warning(
                    "Prompt episode %d (tasks %s) matches no training task %s, and neither does any other episode of "
                    "'%s': its goal gap is not scaled to the demos' pace. Set --policy.prompt_time_scaling=false to "
                    "silence this.", episode, tasks, sorted(cfg.demo_lengths), library.root,
                )
            else:
                logger.info(
                    "Prompt episode %d (tasks %s) matches no training task: its goal gap is scaled by the pace of the "
                    "prompts of trained tasks in '%s' (x%.2f).", episode, tasks, library.root, pace,
                )
        return 1.0 if pace is None else pace

    def prompt_progress(self, env: int = 0) -> PromptProgress | None:
        """The prompt state of env `env` in the current episode (None before its first step)."""
        entry = self._progress.get(env)
        return entry[1] if entry else None

    @torch.no_grad()
    def select_action(self, batch: dict[str, Any], **kwargs: Any) -> Tensor:
        """One action per env for the current observation; replans with the prompt every step."""
        cfg = self.config
        if self.training:
            raise RuntimeError("select_action runs in eval mode: call policy.eval() first.")
        stand_ins = self._stand_ins_for("infer")
        state = batch[cfg.state_key]
        n = state.shape[0]
        tasks = batch.get("task")
        if tasks is None:
            raise ValueError(
                "mimicplay needs the episode's task string in the batch under 'task' to pick its prompt video "
                "(lerobot-eval and lerobot-rollout put it there; pass `--task` to lerobot-rollout)."
            )
        tasks = [tasks] * n if isinstance(tasks, str) else list(tasks)
        if cfg.effector_key not in batch:
            raise ValueError(
                f"mimicplay needs '{cfg.effector_key}' in the observation to follow the prompt video: as its own "
                f"key, or packed after the state in '{cfg.state_key}' (then the pre-processor's "
                f"'{SPLIT_PACKED_STATE_STEP}' step splits it; docs/policies.md, 'Video prompting')."
            )
        used = batch.get(PACKED_LAYOUT_KEY)
        if used is not None and used != packed_layout(cfg.packed_state_indices, cfg.packed_effector_indices):
            raise ValueError(
                f"The pre-processor split the packed '{cfg.state_key}' with the layout saved in policy_preprocessor.json "
                f"({used}), but this policy's config says {packed_layout(cfg.packed_state_indices, cfg.packed_effector_indices)}. "
                f"LeRobot loads processor steps from that file and does not pass --policy.* overrides to them: set the "
                f"layout in the '{SPLIT_PACKED_STATE_STEP}' entry of policy_preprocessor.json (state_indices, "
                "effector_indices) and in config.json alike."
            )
        self._check_frame_sizes(batch)
        effector = batch[cfg.effector_key]
        goal_rows, goal_tasks = [], []
        for env, task in enumerate(tasks):
            progress = self._progress_for(env, task)
            bank = self._prompt_bank(progress.episode, state.device)
            goal_rows.append(bank[progress.next_goal(effector[env].cpu())])
            if cfg.oracle_task_input:  # the diagnostic only: no lookup on the acting path otherwise
                goal_tasks.append(self._prompt_library().task_strings(progress.episode))
        goal = torch.stack(goal_rows)
        current, wrist_features = self._encode_step(batch, stand_ins)
        if cfg.history_goal == "per_step":
            conditioning = self._with_oracle_task(self._conditioning(current, goal, effector), goal_tasks)
            entry: tuple[Tensor, ...] = (self._tokens(wrist_features, state, conditioning),)
        else:
            entry = (wrist_features, state, current, effector)
        if self._history is None or len(self._history[0]) != len(entry) or self._history[0][0].shape[0] != n:
            # Pad like LeRobot pads training windows at an episode start: copies of the first step.
            self._history = deque([entry] * cfg.context_length, maxlen=cfg.context_length)
        else:
            self._history.append(entry)
        steps = [torch.stack(parts, dim=1) for parts in zip(*self._history)]  # each (N, T, ...)
        if cfg.history_goal == "per_step":
            tokens = steps[0]
        else:
            wrist_h, state_h, current_h, effector_h = steps
            history = self._conditioning(current_h, goal[:, None].expand_as(current_h), effector_h)
            history = self._with_oracle_task(history, goal_tasks)
            tokens = self._tokens(wrist_h, state_h, history)
            conditioning = history[:, -1]
        hidden = stand_ins["transformer"](tokens, last_only=True)[:, -1]
        params = self._action_mixture(hidden, conditioning)
        if cfg.action_selection == "sample":
            return mixture_sample(params)
        if cfg.action_selection == "sampled_mode":
            return mixture_sampled_mode_mean(params)
        return mixture_most_likely_mean(params)

    def _check_frame_sizes(self, batch: dict[str, Any]) -> None:
        """Refuse camera frames of another size than the training frames. The encoders are fully
        convolutional with a spatial softmax, so a 480x640 frame would run and give features the
        controller never saw (silently wrong actions), not an error."""
        for key in (*self.conditioning_keys, self.config.wrist_image_key):
            if key not in batch:
                present = sorted(k for k in batch if k.startswith("observation."))
                raise ValueError(f"mimicplay needs the camera frame '{key}' in the observation; it got {present}.")
            expected = tuple(self.config.input_features[key].shape)
            got = tuple(batch[key].shape[1:])
            if got != expected:
                height, width = expected[-2:]
                raise ValueError(
                    f"'{key}' is {'x'.join(map(str, got))} (channels x height x width), but this policy was trained on "
                    f"{'x'.join(map(str, expected))} frames: resize the camera's frames to {height}x{width} before the "
                    f"policy (lerobot-eval: --env.observation_height={height} --env.observation_width={width}; a real "
                    f"joint-space robot: mimicplay_ee_bridge's --robot.image_size='[{height}, {width}]'; other robots: "
                    "the camera's width and height in the robot config)."
                )

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Any], **kwargs: Any) -> Tensor:
        """A chunk of one action (B, 1, action_dim); advances the episode state like select_action."""
        return self.select_action(batch)[:, None]


def contrast_partners(goal_tasks: list[list[str]], generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
    """For each window, a random other window whose goal's tasks differ from its own, and a (B,) bool
    mask of the windows that have one (all False when every goal is of one task)."""
    keys = [tuple(tasks) for tasks in goal_tasks]
    ids = torch.tensor([keys.index(key) for key in keys])
    differs = ids[:, None] != ids[None, :]
    scores = torch.rand(differs.shape, generator=generator).masked_fill(~differs, -1.0)
    return scores.argmax(1), differs.any(1)


def goal_contrast_term(nll_own: Tensor, nll_other: Tensor, weight: Tensor) -> tuple[Tensor, Tensor, float]:
    """The goal-contrast loss over (B, T) positions with `weight` (padding and unpaired windows 0):
    the mean of softplus(NLL_own - NLL_other), the logistic loss of picking the own goal over the
    other by the actions' likelihood; also per window, and the mean gap NLL_other - NLL_own (a log)."""
    weighted = (nn.functional.softplus(nll_own - nll_other) * weight).sum(1)
    per_window_weight = weight.sum(1)
    total = per_window_weight.sum().clamp(min=1)
    term = weighted.sum() / total
    per_sample = weighted / per_window_weight.clamp(min=1)
    gap = float(((nll_other - nll_own).detach() * weight).sum() / total)  # 0 with no pair
    return term, per_sample, gap


def scaled_max_wait(max_wait: int, scale: float) -> int:
    """`prompt_max_wait` for a prompt of time scale `scale` (its length / the demos' mean length:
    0.344 for a prompt ~3x faster than the demos). A stalled robot's goal is moved one prompt frame
    per max_wait + 1 steps; a frame of a prompt 3x faster is 3x as much of the task, so the wait
    grows 3x and the forced pace stays the same in task time (unchanged at scale 1)."""
    return max(0, round((max_wait + 1) / scale) - 1)


def window_frame_indices(index: Tensor, episode_start: Tensor, length: int) -> Tensor:
    """Dataset frame index of every position of the `length`-step windows ending at `index` (B,),
    clamped at the episode start as LeRobot pads a window there: (B, length). The key of both
    feature caches."""
    return torch.maximum(index[:, None] + torch.arange(1 - length, 1)[None, :], episode_start[:, None])


def episode_task_names(dataset_meta: Any) -> list[str]:
    """The distinct first task strings of a LeRobot dataset's episodes, sorted: `oracle_tasks`."""
    return sorted({str(tasks[0]) for tasks in dataset_meta.episodes["tasks"] if len(tasks)})


def mean_episode_lengths(dataset_meta: Any) -> dict[str, float]:
    """{task string: mean episode length in frames} of a LeRobot dataset's episodes."""
    lengths: dict[str, list[int]] = {}
    episodes = dataset_meta.episodes
    for tasks, length in zip(episodes["tasks"], episodes["length"]):
        for task in tasks:
            lengths.setdefault(str(task), []).append(int(length))
    return {task: sum(values) / len(values) for task, values in lengths.items()}

