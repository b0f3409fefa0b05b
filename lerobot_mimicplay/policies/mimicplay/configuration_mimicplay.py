"""Configuration of MimicPlay's stage 2: the plan-guided GPT controller, and its baselines.

Defaults are the paper's (appendix "Robot Policy" table): per step a token [wrist-camera feature
(ResNet-18, 64-d), proprioception feature, latent plan from the frozen planner] projected to 656-d,
a GPT with 4 layers / 4 heads / dropout 0.1 over T = 10 steps, a two-layer MLP head ("GPT MLP
Dims" [656, 128]) and a 5-mode GMM over the 7-d action (min std 0.01, softplus), lr 1e-4 decayed by
0.1 at 30% and 60% of training (the paper's epochs 300 and 600 of 1000).

Baselines and ablations are configurations of this same code (configs/policy/):
- GC-BC (BC-trans): `use_planner=false`: the goal images go end to end through trainable
  left/right encoders into the same transformer, no planner.
- w/o GMM, w/o KL, 0% / 50% human: which planner checkpoint `planner_path` names (stage-1 configs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig
from lerobot.optim.schedulers import LRSchedulerConfig
from torch.optim import Optimizer
from torch.optim.lr_scheduler import LambdaLR

from lerobot_mimicplay.constants import (
    INFERENCE_ACCELERATIONS,
    OBS_EFFECTOR_POSITION,
    OBS_IMAGE_LEFT,
    OBS_IMAGE_RIGHT,
    OBS_IMAGE_WRIST,
    OBS_ROBOT_STATE,
)
from lerobot_mimicplay.policies.common.amp import disable_emulated_cpu_amp

PLANNER_FEATURE_REUSE = ("cache", "batch", "none")
PROMPT_MODES = ("progress", "fixed_rate")
HISTORY_GOALS = ("per_step", "current")
PLAN_NORMALIZATIONS = ("none", "standard")
ACTION_SELECTION = ("mode", "sampled_mode", "sample")


EFFECTOR_DIM = 3


def check_packed_layout(state_indices: list[int], effector_indices: list[int], state_dim: int | None) -> None:
    """Refuse a packed-state layout that cannot be right (see `packed_state_indices` below);
    `state_dim` None skips the state length check (unknown before the features are)."""
    fix = "list the positions of these values inside the robot's packed observation.state"
    for name, indices, size in (
        ("packed_state_indices", state_indices, state_dim),
        ("packed_effector_indices", effector_indices, EFFECTOR_DIM),
    ):
        if any(not isinstance(i, int) or isinstance(i, bool) or i < 0 for i in indices):
            raise ValueError(f"{name} must hold non-negative integer positions, got {indices}: {fix}.")
        if size is not None and len(indices) != size:
            raise ValueError(f"{name} needs {size} positions (one per value), got {len(indices)}: {indices}; {fix}.")
        if len(set(indices)) != len(indices):
            raise ValueError(f"{name} repeats a position: {indices}; {fix}.")
    shared = sorted(set(state_indices) & set(effector_indices))
    if shared:
        raise ValueError(f"packed_state_indices and packed_effector_indices share the positions {shared}; {fix}.")


@LRSchedulerConfig.register_subclass("mimicplay_step_decay")
@dataclass
class StepDecaySchedulerConfig(LRSchedulerConfig):
    """LR multiplied by `decay_factor` at each milestone, given as fractions of the training steps
    so a recipe keeps the paper's schedule shape whatever `--steps` is."""

    num_warmup_steps: int | None = None
    decay_factor: float = 0.1
    milestones: list[float] = field(default_factory=lambda: [0.3, 0.6])

    def build(self, optimizer: Optimizer, num_training_steps: int) -> LambdaLR:
        if any(not 0.0 < fraction <= 1.0 for fraction in self.milestones):
            raise ValueError(f"Scheduler milestones are fractions of training in (0, 1], got {self.milestones}.")
        # ceil: a milestone never falls on step 0, so even a 3-step smoke run starts at the full LR.
        bounds = [math.ceil(fraction * num_training_steps) for fraction in self.milestones]

        def factor(step: int) -> float:
            return self.decay_factor ** sum(step >= bound for bound in bounds)

        return LambdaLR(optimizer, factor, -1)


@PreTrainedConfig.register_subclass("mimicplay")
@dataclass
class MimicPlayConfig(PreTrainedConfig):
    # Stage-1 checkpoint folder (frozen). Read when training starts; afterwards the planner's config
    # lives in `planner_config` and its weights in this policy's model.safetensors, so a stage-2
    # checkpoint loads from its own folder. Not needed for GC-BC (`use_planner=false`).
    planner_path: str | None = None
    use_planner: bool = True
    planner_config: dict[str, Any] | None = None

    wrist_image_key: str = OBS_IMAGE_WRIST
    state_key: str = OBS_ROBOT_STATE
    effector_key: str = OBS_EFFECTOR_POSITION
    # GC-BC only: the views whose current and goal frames are encoded end to end.
    goal_image_keys: list[str] = field(default_factory=lambda: [OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT])

    # Training goal: the frame H ~ U[min, max] steps after the window's current step, same demo
    # (the paper's 10-30 s of 20 Hz robot data; ~1-3 subgoals of the sim kitchen's demos too).
    goal_horizon_min: int = 200
    goal_horizon_max: int = 600

    # Encoders (wrist; and the GC-BC goal views).
    vision_backbone: str = "resnet18"
    pretrained_backbone_weights: str | None = None
    image_feature_dim: int = 64
    vision_resnet_stages: int = 4
    spatial_softmax_keypoints: int = 32
    proprio_feature_dim: int = 64

    # GPT over the last `context_length` steps.
    context_length: int = 10
    # Train the wrist encoder through the last `wrist_grad_frames` frames of each window only; the
    # earlier ones are encoded without gradient (still in train mode). The encoder's backward pass
    # is most of a training step on a CPU, so 2 of 10 makes a step about twice as fast. null: all
    # frames (the paper). Every window position is still supervised (docs/policies.md).
    wrist_grad_frames: int | None = None
    # GC-BC only (`use_planner=false`), the same for its trainable view encoders: the current
    # left/right images of the last `conditioning_grad_frames` window frames carry gradient, the
    # earlier ones are encoded without it, and every goal image always carries it. Those encoders
    # see 2 views x (10 window frames + goal) per sample, 2.2x the wrist's 10 images, so their
    # backward pass is most of a GC-BC step. null: all frames (the paper).
    conditioning_grad_frames: int | None = None
    # Training only: shift each window's wrist images by up to this many pixels (pad-and-crop, one
    # shift per window; policies/common/augment.py). 0: none (the paper's text names none).
    wrist_random_shift_px: int = 0
    # Train the wrist encoder for this many training steps, then freeze it (eval mode, no gradient)
    # and reuse its per-frame features from a cache like the planner's, so later steps train only
    # the transformer, heads and projections: several times faster per step on a CPU, which buys
    # more steps for the same time (docs/policies.md, "Frozen wrist encoder"). The count of steps
    # done is saved in the checkpoint and survives --resume. null: train it throughout (the paper).
    wrist_encoder_train_steps: int | None = None
    # Training only: the fraction of windows whose wrist features and proprioception are zeroed at
    # every position, so that those windows' actions can only be read from the conditioning (the
    # latent plan; GC-BC's view features). Against a controller that acts from its wrist view and
    # history alone and ignores its plan (docs/benchmark.md, "Controller diagnosis"). 0: off (the paper).
    observation_dropout: float = 0.0
    # Training only: the loss weight of window positions among the first `episode_start_frames`
    # frames of their episode (1: every position alike, the paper). There the tasks start from the
    # same scene and only the plan tells them apart, but they are a few percent of the positions,
    # so a controller can fit the rest from its wrist view and history and ignore the plan
    # (docs/study_journal.md, "Thirtieth session"). The loss stays a weighted mean.
    episode_start_weight: float = 1.0
    episode_start_frames: int = 40
    # Training only: the weight w of a goal-contrast term. Each window's actions are scored again with
    # the plan of another window's goal of another task (same batch), and the loss adds, per position,
    # w * softplus(NLL_own - NLL_other): it asks the controller to tell its own goal from another
    # task's by the actions, which a mixture head can otherwise fit without reading the plan
    # (docs/study_journal.md, "Thirty-first" and "Thirty-second session"). 0: off (the paper).
    goal_contrast_weight: float = 0.0
    # Diagnostic, not a method: a one-hot of the goal frame's task (its episode's task string) beside
    # the plan in every token. It tells "the controller cannot learn to read a task signal at this
    # budget" apart from "the plan's task part is too small a part of it" (docs/benchmark.md,
    # "Thirty-first session"). The task comes from the dataset in training and in offline measures,
    # from the prompt episode in select_action. `oracle_tasks` (its order) is read from the training
    # dataset when the policy is built for training and saved with it; other tasks get all zeros.
    oracle_task_input: bool = False
    oracle_tasks: list[str] = field(default_factory=list)
    # The latent plan as the token reads it: "none" (the paper) or "standard" (each dimension to
    # mean 0, std 1, with statistics gathered over the first `plan_stats_steps` training batches and
    # then fixed; saved in the checkpoint). The plan is an unnormalised ReLU output whose task-telling
    # part is small beside what all tasks share (docs/policies.md, "Plan standardisation").
    plan_normalization: str = "none"
    plan_stats_steps: int = 100
    # The action head's input: the transformer's output alone (false, the paper) or with the step's
    # conditioning c_t beside it (the plan as the token reads it, with the oracle one-hot if on). A
    # path from the plan to the action that the transformer's residual stream cannot dilute: in
    # every arm measured, two thirds of the goal's change in the token were gone by the transformer's
    # output (docs/study_journal.md, "Thirty-second" and "Fortieth session").
    conditioning_to_head: bool = False
    n_layer: int = 4
    n_head: int = 4
    n_embd: int = 656
    dropout: float = 0.1
    head_hidden_dims: list[int] = field(default_factory=lambda: [656, 128])
    gmm_modes: int = 5
    gmm_min_std: float = 0.01
    gmm_std_activation: str = "softplus"
    # "mode": mean of the heaviest mode (deterministic); "sampled_mode": mean of a mode drawn by its
    # weight (robomimic's low-noise GMM evaluation); "sample": a draw from the mixture.
    action_selection: str = "mode"

    # How the frozen planner's image features are reused during training (docs/policies.md):
    # "cache": per dataset frame, kept across steps; "batch": once per unique frame of a batch;
    # "none": recomputed for every window position and goal (the straightforward version).
    planner_feature_reuse: str = "cache"
    # Training only: write those per-frame caches (and the frozen wrist encoder's,
    # `wrist_encoder_train_steps`) beside each LeRobot checkpoint, in `checkpoints/N/feature_cache/`
    # (not in `pretrained_model`), and read them back on --resume once a few frames encode to what
    # they hold, so a resumed run does not encode every frame again. Size: frames x views x feature dim
    # x 4 bytes (the study's 37570 frames: 19 MB planner, 10 MB wrist per checkpoint).
    persist_feature_caches: bool = True

    # Video prompting at inference: a prompt dataset (robot or human videos tagged with task
    # strings). The prompt index follows the robot's progress: the prompt frame whose effector
    # position is nearest to the robot's, searched `prompt_search_window` frames ahead of the current
    # one; after more than `prompt_max_wait` steps without progress it advances by one anyway; the
    # goal is `prompt_goal_gap` frames ahead of it. "fixed_rate": goal = gap + step (the paper text).
    # The gap and the window count frames of a robot demo's pace. With `prompt_time_scaling`, a
    # prompt recorded at another pace (a human hand moves ~3x faster than the scripted arm) has both
    # scaled by (its length / the mean length of the training demos of its task) in "progress" mode,
    # and `prompt_max_wait` by the inverse (a longer wait per frame of a faster prompt);
    # `demo_lengths` ({task string: mean frames}) is read from the training dataset when the policy is
    # built for training and saved with it. A task missing there (an unseen task) takes the library's
    # pace, the mean scale of its trained-task prompts (unscaled, with a warning, if it has none).
    prompt_dataset_repo_id: str | None = None
    prompt_dataset_root: str | None = None
    prompt_mode: str = "progress"
    prompt_goal_gap: int = 200
    prompt_search_window: int = 30
    prompt_max_wait: int = 5
    prompt_time_scaling: bool = True
    demo_lengths: dict[str, float] = field(default_factory=dict)
    # The goal behind the plans of the T - 1 earlier tokens at inference. "per_step": each token keeps
    # the plan made with its own step's goal. "current": every step makes their plans again with this
    # step's goal, as training gives all positions of a window one goal (T planner MLP calls a step
    # instead of one; the image features are kept, not recomputed).
    history_goal: str = "per_step"
    # Gradient-free modules in select_action (docs/policies.md, "Speed"): "fused" folds BatchNorm
    # into the convolutions (float32; also what the frozen planner uses in training), "bf16" runs
    # the three encoders as one grouped bfloat16 network and the transformer in bfloat16 (fastest
    # where the hardware does bf16: AMX / AVX512-BF16 CPUs, CUDA), "compile" compiles with
    # TorchInductor (float32; compiles for tens of seconds per module on the first call), "none"
    # runs the trained modules as they are. "auto" (default): "bf16" where the device does bf16 in
    # hardware, else "fused".
    inference_acceleration: str = "auto"

    video_backend: str | None = None

    # A real robot under `lerobot-rollout` can only deliver scalars, packed in one `observation.state`
    # (LeRobot 0.6.1 routes the robot's `.pos`/`.vel` scalars there, in the robot's feature order, and
    # passes no names to the policy). When a batch has no `effector_key` and its state is longer than
    # the policy's, the pre-processor (processor_mimicplay.py) splits it: the state is the packed
    # values at `packed_state_indices` (one per state value, 8 for the contract's TCP pose + gripper),
    # the effector position those at `packed_effector_indices` (3, world frame of the calibration).
    # Unset (default): the packed vector must be exactly [state..., effector x, y, z]. Saved with the
    # processor in policy_preprocessor.json at training (see docs/policies.md, "Video prompting").
    packed_state_indices: list[int] | None = None
    packed_effector_indices: list[int] | None = None

    # Proprioception and actions are MIN_MAX-normalised; the effector position (planner input)
    # stays in world-frame metres, the planner's frame (see processor_mimicplay.py).
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MIN_MAX,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )

    optimizer_lr: float = 1e-4
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0
    scheduler_decay_factor: float = 0.1
    scheduler_milestones: list[float] = field(default_factory=lambda: [0.3, 0.6])

    def __post_init__(self) -> None:
        super().__post_init__()
        disable_emulated_cpu_amp(self)
        if not 1 <= self.goal_horizon_min <= self.goal_horizon_max:
            raise ValueError(
                f"Need 1 <= goal_horizon_min <= goal_horizon_max, got [{self.goal_horizon_min}, "
                f"{self.goal_horizon_max}]."
            )
        if self.context_length < 1:
            raise ValueError(f"context_length must be >= 1, got {self.context_length}.")
        if self.wrist_grad_frames is not None and not 1 <= self.wrist_grad_frames <= self.context_length:
            raise ValueError(
                f"wrist_grad_frames must be between 1 and context_length ({self.context_length}), or null for "
                f"all frames; got {self.wrist_grad_frames}."
            )
        if self.conditioning_grad_frames is not None:
            if self.use_planner:
                raise ValueError(
                    "conditioning_grad_frames applies to GC-BC's trainable view encoders (use_planner=false); with "
                    "a planner those are the planner's frozen encoders: leave it null."
                )
            if not 1 <= self.conditioning_grad_frames <= self.context_length:
                raise ValueError(
                    f"conditioning_grad_frames must be between 1 and context_length ({self.context_length}), or "
                    f"null for all frames; got {self.conditioning_grad_frames}."
                )
        if self.wrist_random_shift_px < 0:
            raise ValueError(f"wrist_random_shift_px must be >= 0 (0: no shift), got {self.wrist_random_shift_px}.")
        if self.wrist_encoder_train_steps is not None:
            if self.wrist_encoder_train_steps < 0:
                raise ValueError(
                    f"wrist_encoder_train_steps must be >= 0 (0: frozen from the start), or null to train the wrist "
                    f"encoder throughout; got {self.wrist_encoder_train_steps}."
                )
            if self.wrist_random_shift_px:
                raise ValueError(
                    "wrist_encoder_train_steps caches the frozen wrist encoder's features per frame, which a random "
                    f"shift of the wrist images (wrist_random_shift_px={self.wrist_random_shift_px}) would make "
                    "wrong: set one of them only."
                )
        if not 0.0 <= self.observation_dropout < 1.0:
            raise ValueError(
                f"observation_dropout is the fraction of training windows that see only their conditioning, in "
                f"[0, 1) (0: off); got {self.observation_dropout}."
            )
        if not (math.isfinite(self.episode_start_weight) and self.episode_start_weight > 0):
            raise ValueError(
                f"episode_start_weight is the loss weight of the first episode_start_frames frames of each episode, "
                f"a positive number (1: off); got {self.episode_start_weight}."
            )
        if not (math.isfinite(self.goal_contrast_weight) and self.goal_contrast_weight >= 0):
            raise ValueError(
                f"goal_contrast_weight is the weight of the goal-contrast loss term, a number >= 0 (0: off); "
                f"got {self.goal_contrast_weight}."
            )
        if self.goal_contrast_weight > 0 and not self.use_planner:
            raise ValueError(
                "goal_contrast_weight > 0 contrasts latent plans and needs use_planner=true; set it to 0 for GC-BC."
            )
        if self.episode_start_frames < 1:
            raise ValueError(f"episode_start_frames must be >= 1 frame, got {self.episode_start_frames}.")
        if len(set(self.oracle_tasks)) != len(self.oracle_tasks):
            raise ValueError(f"oracle_tasks names a task twice: {self.oracle_tasks}.")
        if self.plan_stats_steps < 1:
            raise ValueError(f"plan_stats_steps must be >= 1 training batch, got {self.plan_stats_steps}.")
        if self.n_embd % self.n_head:
            raise ValueError(f"n_embd ({self.n_embd}) must be divisible by n_head ({self.n_head}).")
        if not self.head_hidden_dims:
            raise ValueError("head_hidden_dims needs at least one layer.")
        for name, value, choices in (
            ("planner_feature_reuse", self.planner_feature_reuse, PLANNER_FEATURE_REUSE),
            ("prompt_mode", self.prompt_mode, PROMPT_MODES),
            ("history_goal", self.history_goal, HISTORY_GOALS),
            ("plan_normalization", self.plan_normalization, PLAN_NORMALIZATIONS),
            ("action_selection", self.action_selection, ACTION_SELECTION),
            ("inference_acceleration", self.inference_acceleration, INFERENCE_ACCELERATIONS),
        ):
            if value not in choices:
                raise ValueError(f"{name} must be one of {choices}, got '{value}'.")
        if self.plan_normalization != "none" and not self.use_planner:
            raise ValueError(
                f"plan_normalization='{self.plan_normalization}' standardises the planner's latent plan; GC-BC "
                "(use_planner=false) has none: leave it 'none'."
            )
        if (self.packed_state_indices is None) != (self.packed_effector_indices is None):
            raise ValueError(
                "Set packed_state_indices and packed_effector_indices together (or neither: the packed "
                f"observation.state is then [state..., effector x, y, z]); got packed_state_indices="
                f"{self.packed_state_indices}, packed_effector_indices={self.packed_effector_indices}."
            )
        if self.packed_effector_indices is not None:
            check_packed_layout(self.packed_state_indices, self.packed_effector_indices, None)
        if self.prompt_goal_gap < 0 or self.prompt_search_window < 1 or self.prompt_max_wait < 0:
            raise ValueError("Need prompt_goal_gap >= 0, prompt_search_window >= 1 and prompt_max_wait >= 0.")

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> StepDecaySchedulerConfig:
        return StepDecaySchedulerConfig(
            decay_factor=self.scheduler_decay_factor, milestones=list(self.scheduler_milestones)
        )

    def validate_features(self) -> None:
        needed = [self.wrist_image_key, self.state_key]
        if self.use_planner:
            needed.append(self.effector_key)
            if self.planner_config is not None:
                needed += list(self.planner_config.get("image_keys", []))
        else:
            needed += list(self.goal_image_keys)
        missing = [key for key in needed if key not in self.input_features]
        if missing:
            raise ValueError(
                f"mimicplay needs the features {missing}, which this dataset / env lacks; robot demos from "
                "`mimicplay-generate robot-demos` have them (docs/architecture.md)."
            )
        if self.packed_state_indices is not None:
            check_packed_layout(
                self.packed_state_indices, self.packed_effector_indices, self.input_features[self.state_key].shape[0]
            )

    @property
    def observation_delta_indices(self) -> list[int]:
        return list(range(1 - self.context_length, 1))  # the window ends at the current step

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(1 - self.context_length, 1))

    @property
    def reward_delta_indices(self) -> None:
        return None
