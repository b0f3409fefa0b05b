"""Speed and memory of both MimicPlay stages at paper size, on this machine's CPU.

Prints nine tables (all numbers measured in this run, on whatever the machine was doing then):

1. `select_action` latency, MimicPlay stage 2 (planner: 2 ResNet-18, controller: wrist ResNet-18,
   84x84 images, GPT 4x4x656, T = 10) against LeRobot's ACT (ResNet-18 backbone, three 84x84
   cameras, 8-d state, 7-d action, `n_action_steps=1` so every call runs the network), side by side
   in this process, interleaved call by call, for every `inference_acceleration` (the default
   `auto` first) and ACT also under bf16 autocast; plus each variant's largest action difference
   from the float32 `fused` one. Target: MimicPlay p50 <= 25 ms.
2. Stage-2 training samples/s at batch 16 (--batch-size) with the frozen planner's features recomputed
   (`planner_feature_reuse=none`), reused within a batch (`batch`) and cached across steps
   (`cache`, warm), through LeRobot's DataLoader and the policy's preprocessor.
3. Data loading of goal frames and future trajectories: the policy-side reads (common/frames.py)
   against expressing the trajectory through LeRobot's delta indices.
4. Peak memory (max RSS of a fresh process) of a training step at batch 16, both stages.
5. Training steps of both stages in float32 against bf16 autocast (`--policy.use_amp=true`),
   interleaved on the same batches.
6. Stage-2 training steps with the wrist encoder trained through all 10 window frames (the paper)
   against the last 2 (`wrist_grad_frames=2`, the cpu recipe), interleaved on the same batches.
7. Training steps of both stages with the ResNet-18 trunk's 4 residual stages (the paper) against 3
   (`vision_resnet_stages=3`), interleaved on the same batches.
8. Stage-2 training steps with the wrist encoder trained (the cpu recipe's `wrist_grad_frames=2`)
   against frozen with its features cached (`wrist_encoder_train_steps`, once reached), float32,
   caches warm, interleaved on the same batches.
9. GC-BC training steps (`use_planner=false`, the `gcbc_cpu` recipe's `wrist_grad_frames=2`) with its
   view encoders trained through all 10 window frames (the paper) against the last 2
   (`conditioning_grad_frames=2`), under bf16 autocast where the CPU has it in hardware (float32
   elsewhere, as the recipe's `use_amp` then falls back), interleaved on the same batches.

    python benchmarks/bench_policies.py            # everything (~10 min on 2 cores)
    python benchmarks/bench_policies.py --only latency
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the synthetic-dataset helper shared with the tests

logging.disable(logging.WARNING)

IMAGE = 84
BURST = 20  # interleaved rounds per burst when looking for the quietest stretch
CAMERAS = ("observation.images.left", "observation.images.right", "observation.images.wrist")


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q * (len(ordered) - 1))))]


def _datasets(root: Path, episodes: int, frames: int, use_videos: bool) -> dict[str, Path]:
    from policy_data import make_human_play, make_prompts, make_robot_demos

    spec = {"image_size": IMAGE, "episodes": episodes, "frames_per_episode": frames, "use_videos": use_videos}
    return {
        "robot": make_robot_demos(root / "robot_demos", **spec),
        "human": make_human_play(root / "human_play", **spec),
        "prompts": make_prompts(root / "prompts", **{**spec, "episodes": 3}),
    }


def _paper_planner(human_root: Path, robot_root: Path, folder: Path, **overrides):
    from policy_data import tiny_planner_policy  # builds through make_policy; we override to paper size

    from lerobot_mimicplay.policies.mimicplay_planner.configuration_mimicplay_planner import MimicPlayPlannerConfig

    defaults = MimicPlayPlannerConfig(device="cpu")
    paper = {k: getattr(defaults, k) for k in ("vision_resnet_stages", "spatial_softmax_keypoints", "image_feature_dim",
                                                "mlp_hidden_dims", "gmm_modes", "trajectory_points")}
    paper.update(overrides)
    policy = tiny_planner_policy(human_root, **paper, kl_weight=1000.0, kl_robot_dataset_root=str(robot_root),
                                 goal_horizon_min=20, goal_horizon_max=60)
    policy.save_pretrained(folder)
    return policy


def _paper_controller(robot_root: Path, planner_folder: Path, prompts_root: Path, **overrides):
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from lerobot_mimicplay.policies.mimicplay.configuration_mimicplay import MimicPlayConfig

    meta = LeRobotDatasetMetadata("local/robot_demos", root=robot_root)
    config = MimicPlayConfig(
        device="cpu", planner_path=str(planner_folder), prompt_dataset_root=str(prompts_root),
        goal_horizon_min=20, goal_horizon_max=60, prompt_goal_gap=20, **overrides,
    )
    return make_policy(config, ds_meta=meta)


def _act_policy():
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    config = ACTConfig(device="cpu", n_action_steps=1, pretrained_backbone_weights=None)
    config.input_features = {k: PolicyFeature(FeatureType.VISUAL, (3, IMAGE, IMAGE)) for k in CAMERAS}
    config.input_features["observation.state"] = PolicyFeature(FeatureType.STATE, (8,))
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (7,))}
    return ACTPolicy(config).eval()


# ----------------------------------------------------------------------------------- 1. latency
class _Bf16Autocast:
    """ACT under CPU bf16 autocast: the cheapest bf16 a LeRobot user can give ACT, for a like-for-like row."""

    def __init__(self, policy) -> None:
        self.policy = policy

    def select_action(self, batch):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return self.policy.select_action(batch)


def bench_latency(data: dict[str, Path], work: Path, calls: int, compile_too: bool) -> dict:
    from lerobot_mimicplay.policies.common.bf16_inference import resolve_acceleration

    planner_folder = _shared_planner(data, work)
    mimicplay = _paper_controller(data["robot"], planner_folder, data["prompts"]).eval()
    default = resolve_acceleration(mimicplay.config.inference_acceleration, "cpu")
    variants = {f"mimicplay (default: {default})": mimicplay}
    for acceleration in ("fused", "bf16", "none", "compile"):
        if acceleration == default or (acceleration == "compile" and not compile_too):
            continue
        policy = _paper_controller(data["robot"], planner_folder, data["prompts"], inference_acceleration=acceleration)
        policy.load_state_dict(mimicplay.state_dict())
        variants[f"mimicplay ({acceleration})"] = policy.eval()
    act = _act_policy()
    act_bf16 = _Bf16Autocast(_act_policy())
    act_bf16.policy.load_state_dict(act.state_dict())

    g = torch.Generator().manual_seed(0)
    obs = {k: torch.rand(1, 3, IMAGE, IMAGE, generator=g) for k in CAMERAS}
    obs["observation.state"] = torch.rand(1, 8, generator=g) * 2 - 1
    obs["observation.effector_position"] = torch.tensor([[0.4, 0.0, 1.0]])
    obs["task"] = ["task_1"]
    act_obs = {k: v for k, v in obs.items() if k != "task" and k != "observation.effector_position"}

    first_call_s = {}
    with torch.inference_mode():
        for label, policy in variants.items():
            first = time.perf_counter()
            policy.select_action(obs)  # prompt feature bank, fused copies / compilation
            first_call_s[label] = time.perf_counter() - first
        # Action agreement with float32 over 20 steps of the same episode (normalised action units).
        sequences = {}
        for label, policy in variants.items():
            policy.reset()
            sequences[label] = torch.stack([policy.select_action(obs) for _ in range(20)])
        reference = next(seq for label, seq in sequences.items() if "fused" in label)
        agreement = {label: (seq - reference).abs().max().item() for label, seq in sequences.items() if "fused" not in label}
        for _ in range(5):
            act.select_action(act_obs)
            act_bf16.select_action(act_obs)
            for policy in variants.values():
                policy.select_action(obs)
        names = ("act", "act (bf16 autocast)", *variants)
        runs = {"act": (act, act_obs), "act (bf16 autocast)": (act_bf16, act_obs),
                **{label: (policy, obs) for label, policy in variants.items()}}
        times: dict[str, list[float]] = {name: [] for name in names}
        for _ in range(calls):
            for name in names:  # interleaved: every policy sees the same machine load
                policy, batch = runs[name]
                start = time.perf_counter()
                policy.select_action(batch)
                times[name].append((time.perf_counter() - start) * 1000)
    result = {name: {"p50_ms": statistics.median(t), "p90_ms": _percentile(t, 0.9), "n": len(t)} for name, t in times.items()}
    main_label = f"mimicplay (default: {default})"
    result["default_variant"] = main_label
    result["ratio_act_over_mimicplay_p50"] = result["act"]["p50_ms"] / result[main_label]["p50_ms"]
    result["ratio_act_bf16_over_mimicplay_p50"] = result["act (bf16 autocast)"]["p50_ms"] / result[main_label]["p50_ms"]
    # The machine is shared: also report the quietest burst of 20 interleaved rounds.
    bursts = [
        {name: statistics.median(times[name][i : i + BURST]) for name in names}
        for i in range(0, calls - BURST + 1, BURST)
    ]
    quietest = min(bursts, key=lambda b: b["act"] + b[main_label])
    result["quietest_burst_p50_ms"] = quietest
    result["quietest_burst_ratio_act_over_mimicplay"] = quietest["act"] / quietest[main_label]
    result["max_action_diff_vs_fused_float32"] = agreement
    result["first_call_s"] = first_call_s
    result["params_M"] = {
        "mimicplay": sum(p.numel() for p in mimicplay.parameters()) / 1e6,
        "act": sum(p.numel() for p in act.parameters()) / 1e6,
    }
    return result


# ------------------------------------------------------------------------------ 2. training speed
def _loader(policy, root: Path, batch_size: int, seed: int):
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.factory import resolve_delta_timestamps

    probe = LeRobotDataset("local/robot_demos", root=root)
    delta = resolve_delta_timestamps(policy.config, probe.meta)
    dataset = LeRobotDataset("local/robot_demos", root=root, delta_timestamps=delta, return_uint8=True)
    return dataset, torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, shuffle=True, drop_last=True, generator=torch.Generator().manual_seed(seed)
    )


def _to_float(batch: dict, dataset) -> dict:
    for key in dataset.meta.camera_keys:
        if key in batch and batch[key].dtype == torch.uint8:
            batch[key] = batch[key].float() / 255.0
    return batch


def bench_training(data: dict[str, Path], work: Path, steps: int, batch_size: int) -> dict:
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import window_frame_indices

    planner_folder = _shared_planner(data, work)
    results = {}
    policies = {}
    for reuse in ("none", "batch", "cache"):
        torch.manual_seed(0)
        policies[reuse] = _paper_controller(data["robot"], planner_folder, data["prompts"], planner_feature_reuse=reuse)
    dataset, _ = _loader(policies["cache"], data["robot"], batch_size, 0)
    pre, _ = make_pre_post_processors(policies["cache"].config, dataset_stats=dataset.meta.stats)

    # Warm the cache with one pass over the dataset (what the first epoch of training does).
    warm_start = time.perf_counter()
    _, warm_loader = _loader(policies["cache"], data["robot"], batch_size, 1)
    cache_policy = policies["cache"]
    frames = cache_policy._training_frames()
    with torch.no_grad():
        for batch in warm_loader:
            batch = pre(_to_float(batch, dataset))
            index = batch["index"].reshape(-1).long().cpu()
            start, end = frames.episode_bounds(batch["episode_index"])
            t = cache_policy.config.context_length
            window = window_frame_indices(index, start, t)
            goal = torch.minimum(index + torch.randint(20, 61, index.shape), end - 1)
            cache_policy._window_features(batch, frames, window, goal)
    warm_s = time.perf_counter() - warm_start
    cache = next(iter(cache_policy._caches.values()))
    results["cache_warmup"] = {"seconds": warm_s, "frames_cached": int(cache.filled.sum()), "frames": frames.num_frames}

    optimizers = {k: torch.optim.AdamW(p.get_optim_params(), lr=1e-4) for k, p in policies.items()}
    timings = {k: {"step_s": [], "data_s": [], "encoded": [], "features_s": []} for k in policies}
    _, loader = _loader(policies["cache"], data["robot"], batch_size, 2)
    iterator = iter(loader)
    for step in range(steps + 1):  # the first round is warm-up, not counted
        try:
            raw = next(iterator)
        except StopIteration:
            iterator = iter(loader)
            raw = next(iterator)
        # (a) the planner-feature part alone, variants back to back on the same batch and goals: the
        # only part of a step that differs between them (a robust comparison on a busy machine).
        batch = pre(_to_float(dict(raw), dataset))
        index = batch["index"].reshape(-1).long().cpu()
        start, end = frames.episode_bounds(batch["episode_index"])
        t = cache_policy.config.context_length
        window = window_frame_indices(index, start, t)
        goal = torch.minimum(index + torch.randint(20, 61, index.shape), end - 1)
        with torch.no_grad():
            for reuse, policy in policies.items():
                t0 = time.perf_counter()
                policy._window_features(batch, policy._training_frames(), window, goal)
                if step > 0:
                    timings[reuse]["features_s"].append(time.perf_counter() - t0)
        # (b) full training steps (data from the loader, preprocessing, forward, backward, update).
        for reuse, policy in policies.items():
            t0 = time.perf_counter()
            try:
                raw = next(iterator)
            except StopIteration:
                iterator = iter(loader)
                raw = next(iterator)
            batch = pre(_to_float(raw, dataset))
            t1 = time.perf_counter()
            policy.train()
            loss, info = policy(batch)
            optimizers[reuse].zero_grad()
            loss.backward()
            optimizers[reuse].step()
            t2 = time.perf_counter()
            if step > 0:
                timings[reuse]["data_s"].append(t1 - t0)
                timings[reuse]["step_s"].append(t2 - t0)
                timings[reuse]["encoded"].append(info["planner_frames_encoded"])
    common = statistics.median(timings["cache"]["step_s"]) - statistics.median(timings["cache"]["features_s"])
    for reuse, t in timings.items():
        step_s = statistics.median(t["step_s"])
        features_s = statistics.median(t["features_s"])
        results[reuse] = {
            "samples_per_s": batch_size / step_s,
            "median_step_s": step_s,
            "median_data_s": statistics.median(t["data_s"]),
            "median_planner_features_s": features_s,
            "samples_per_s_from_parts": batch_size / (common + features_s),
            "planner_frames_encoded_per_step": statistics.mean(t["encoded"]),
        }
    results["speedup_cache_vs_none"] = results["cache"]["samples_per_s"] / results["none"]["samples_per_s"]
    results["speedup_batch_vs_none"] = results["batch"]["samples_per_s"] / results["none"]["samples_per_s"]
    results["speedup_cache_vs_none_from_parts"] = (
        results["cache"]["samples_per_s_from_parts"] / results["none"]["samples_per_s_from_parts"]
    )
    return results


# ------------------------------------------------------------------------------ 3. data loading
def bench_loading(data: dict[str, Path], samples: int) -> dict:
    """Median ms per sample (interleaved) to get what the planner trains on: current frames (2 views), a goal frame H
    ahead (2 views) and the 10-point future trajectory, for the design used here and for the
    alternative of carrying the trajectory through LeRobot's delta indices. No offset list can
    express a random H, so the goal frame is read by the policy in both."""
    from lerobot.datasets import LeRobotDataset

    from lerobot_mimicplay.policies.common.frames import DatasetFrames, future_indices, sample_goal_indices

    root = data["human"]
    keys = ("observation.images.left", "observation.images.right")
    g = torch.Generator().manual_seed(0)
    current_only = LeRobotDataset("local/human_play", root=root, return_uint8=True)
    frames = DatasetFrames(root, lowdim_keys=("observation.effector_position", "observation.effector_valid"))
    picks = torch.randint(0, len(current_only), (samples,), generator=g).tolist()
    fps = current_only.meta.fps
    delta_keys = [k for k in current_only.meta.features if k.startswith("observation.")]
    with_trajectory = LeRobotDataset(
        "local/human_play", root=root, return_uint8=True,
        delta_timestamps={k: [i / fps for i in range(11)] for k in delta_keys},
    )

    def timed_ms(fn, i) -> float:
        start = time.perf_counter()
        fn(i)
        return (time.perf_counter() - start) * 1000

    def goal(item) -> None:
        _, end = frames.episode_bounds(item["episode_index"].reshape(1))
        target = sample_goal_indices(item["index"].reshape(1), end, 20, 60)
        for key in keys:
            frames.images(key, target)

    def trajectory(item) -> None:
        _, end = frames.episode_bounds(item["episode_index"].reshape(1))
        index, _ = future_indices(item["index"].reshape(1), end, 10, 1)
        frames.lowdim("observation.effector_position", index)

    items = {i: current_only[i] for i in picks}
    parts = {
        "loader_current_frame_ms": lambda i: current_only[i],
        "policy_goal_frames_ms": lambda i: goal(items[i]),
        "policy_trajectory_gather_ms": lambda i: trajectory(items[i]),
        "loader_with_trajectory_delta_indices_ms": lambda i: with_trajectory[i],
    }
    times: dict[str, list[float]] = {name: [] for name in parts}
    for i in picks:  # interleaved per sample: every variant sees the same machine load
        for name, fn in parts.items():
            times[name].append(timed_ms(fn, i))
    return {"storage": "video" if current_only.meta.video_keys else "image",
            **{name: statistics.median(t) for name, t in times.items()}}


# ------------------------------------------------------------------------- 5. training precision
def _interleaved_training(policies: dict, root: Path, batch_size: int, steps: int, autocast: set[str]) -> dict:
    """Training steps (forward, backward, AdamW) of every variant in turn on the same batches, the
    ones named in `autocast` under bf16 autocast; the first round warms up and is not counted."""
    import contextlib

    from lerobot.policies.factory import make_pre_post_processors

    first = next(iter(policies.values()))
    dataset, loader = _loader(first, root, batch_size, 0)
    pre, _ = make_pre_post_processors(first.config, dataset_stats=dataset.meta.stats)
    optimizers = {k: torch.optim.AdamW(p.get_optim_params(), lr=1e-4) for k, p in policies.items()}
    times: dict[str, list[float]] = {k: [] for k in policies}
    losses: dict[str, list[float]] = {k: [] for k in policies}
    iterator = iter(loader)
    for step in range(steps + 1):
        try:
            raw = next(iterator)
        except StopIteration:
            iterator = iter(loader)
            raw = next(iterator)
        for name, policy in policies.items():
            batch = pre(_to_float(dict(raw), dataset))
            policy.train()
            context = torch.autocast("cpu", dtype=torch.bfloat16) if name in autocast else contextlib.nullcontext()
            start = time.perf_counter()
            with context:
                loss, _ = policy(batch)
            optimizers[name].zero_grad()
            loss.backward()
            optimizers[name].step()
            if step > 0:
                times[name].append(time.perf_counter() - start)
                losses[name].append(loss.item())
    return {
        name: {"median_step_s": statistics.median(t), "samples_per_s": batch_size / statistics.median(t),
               "losses": losses[name]}
        for name, t in times.items()
    }


def _shared_planner(data: dict[str, Path], work: Path) -> Path:
    """The paper-size planner the stage-2 variants share (built once per run)."""
    folder = work / "planner_paper"
    if not folder.exists():
        _paper_planner(data["human"], data["robot"], folder)
    return folder


def _both_stages(
    data: dict[str, Path], work: Path, steps: int, batch_size: int,
    variants: dict[str, tuple[dict, dict]], autocast: set[str],
) -> dict:
    """Interleaved training steps of each variant (name -> planner overrides, controller overrides),
    for stage 1 on human play, then stage 2 (on the shared planner) on robot demos."""
    planner_folder = _shared_planner(data, work)
    out = {}
    for stage in ("planner", "controller"):
        policies = {}
        for name, (planner_overrides, controller_overrides) in variants.items():
            torch.manual_seed(0)
            if stage == "planner":
                policies[name] = _paper_planner(data["human"], data["robot"], work / f"planner_{name.replace(' ', '_')}",
                                                **planner_overrides)
            else:
                policies[name] = _paper_controller(data["robot"], planner_folder, data["prompts"], **controller_overrides)
        root = data["human"] if stage == "planner" else data["robot"]
        out[stage] = _interleaved_training(policies, root, batch_size, steps, autocast=autocast)
    return out


def bench_precision(data: dict[str, Path], work: Path, steps: int, batch_size: int) -> dict:
    """Training steps of both stages in float32 and under bf16 autocast (what `--policy.use_amp=true`
    gives on a CPU through accelerate), interleaved step by step on the same batches; the GMM heads
    and the KL statistics stay float32 in both."""
    out = _both_stages(data, work, steps, batch_size, {"float32": ({}, {}), "bf16 autocast": ({}, {})},
                       autocast={"bf16 autocast"})
    for stage in out.values():
        stage["speedup_bf16_vs_float32"] = stage["float32"]["median_step_s"] / stage["bf16 autocast"]["median_step_s"]
    return out


def bench_wrist_grad(data: dict[str, Path], work: Path, steps: int, batch_size: int) -> dict:
    """Stage-2 training steps with the wrist encoder trained through every window frame (the paper)
    against the last 2 only (`wrist_grad_frames=2`, the cpu recipe), both under bf16 autocast as
    the cpu recipe trains, interleaved on the same batches."""
    planner_folder = _shared_planner(data, work)
    policies = {}
    for name, grad_frames in (("all 10 frames", None), ("last 2 frames", 2)):
        torch.manual_seed(0)
        policies[name] = _paper_controller(data["robot"], planner_folder, data["prompts"], wrist_grad_frames=grad_frames)
    out = _interleaved_training(policies, data["robot"], batch_size, steps, autocast=set(policies))
    out["speedup_last2_vs_all"] = out["all 10 frames"]["median_step_s"] / out["last 2 frames"]["median_step_s"]
    return out


def bench_stages(data: dict[str, Path], work: Path, steps: int, batch_size: int) -> dict:
    """Training steps of both stages with the full ResNet-18 trunk (4 residual stages, a 3x3 map
    at 84 px: the paper) against 3 stages (a 6x6 map, 256 channels), under bf16 autocast as the cpu
    recipes train, interleaved on the same batches. The controller's planner is the same 4-stage one
    for both, so only its own wrist encoder differs."""
    variants = {
        f"{n} stages": ({"vision_resnet_stages": n}, {"vision_resnet_stages": n, "wrist_grad_frames": 2}) for n in (4, 3)
    }
    out = _both_stages(data, work, steps, batch_size, variants, autocast=set(variants))
    for stage in out.values():
        stage["speedup_3_vs_4"] = stage["4 stages"]["median_step_s"] / stage["3 stages"]["median_step_s"]
    return out


def _warm_caches(policy, root: Path, batch_size: int) -> float:
    """One pass over the data through the policy's feature caches (planner and, once frozen, wrist),
    as the first epoch of a training run fills them; returns its seconds."""
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import window_frame_indices

    dataset, loader = _loader(policy, root, batch_size, 1)
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=dataset.meta.stats)
    frames = policy._training_frames()
    t = policy.config.context_length
    start_s = time.perf_counter()
    with torch.no_grad():
        for raw in loader:
            batch = pre(_to_float(raw, dataset))
            index = batch["index"].reshape(-1).long().cpu()
            start, end = frames.episode_bounds(batch["episode_index"])
            window = window_frame_indices(index, start, t)
            goal = torch.minimum(index + torch.randint(20, 61, index.shape), end - 1)
            policy._window_features(batch, frames, window, goal)
            if policy.wrist_encoder_frozen:
                policy._wrist_window_features(batch[policy.config.wrist_image_key], window, frames)
    return time.perf_counter() - start_s


def bench_wrist_frozen(data: dict[str, Path], work: Path, steps: int, batch_size: int) -> dict:
    """Stage-2 training steps with the wrist encoder trained through the last 2 window frames (the
    cpu recipe) against frozen with its per-frame features cached (`wrist_encoder_train_steps` once
    reached; 0 here, so from the first step), in float32 as this AVX2 machine trains, both caches
    warm, interleaved on the same batches. The data loader's video decoding is outside the timed
    part: in lerobot-train its worker shares the cores with the step."""
    planner_folder = _shared_planner(data, work)
    policies = {}
    variants = (("trained, last 2 frames", {"wrist_grad_frames": 2}), ("frozen, cached", {"wrist_encoder_train_steps": 0}))
    warm = {}
    for name, overrides in variants:
        torch.manual_seed(0)
        policies[name] = _paper_controller(data["robot"], planner_folder, data["prompts"], **overrides)
        warm[name] = _warm_caches(policies[name], data["robot"], batch_size)
    out = _interleaved_training(policies, data["robot"], batch_size, steps, autocast=set())
    out["cache_warmup_s"] = warm
    out["speedup_frozen_vs_trained"] = out["trained, last 2 frames"]["median_step_s"] / out["frozen, cached"]["median_step_s"]
    return out


def bench_gcbc_grad(data: dict[str, Path], work: Path, steps: int, batch_size: int) -> dict:
    """GC-BC training steps with its view encoders trained through every window frame against the
    last 2 (`conditioning_grad_frames=2`); both train the wrist through the last 2 as `gcbc_cpu`
    does, and both under the precision that recipe gets on this CPU."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from lerobot_mimicplay.policies.common.bf16_inference import native_bf16_available
    from lerobot_mimicplay.policies.mimicplay.configuration_mimicplay import MimicPlayConfig

    meta = LeRobotDatasetMetadata("local/robot_demos", root=data["robot"])
    policies = {}
    for name, grad_frames in (("all 10 frames", None), ("last 2 frames", 2)):
        torch.manual_seed(0)
        config = MimicPlayConfig(
            device="cpu", use_planner=False, prompt_dataset_root=str(data["prompts"]), goal_horizon_min=20,
            goal_horizon_max=60, prompt_goal_gap=20, wrist_grad_frames=2, conditioning_grad_frames=grad_frames,
        )
        policies[name] = make_policy(config, ds_meta=meta)
    autocast = set(policies) if native_bf16_available("cpu") else set()
    out = _interleaved_training(policies, data["robot"], batch_size, steps, autocast=autocast)
    out["precision"] = "bf16 autocast" if autocast else "float32"
    out["speedup_last2_vs_all"] = out["all 10 frames"]["median_step_s"] / out["last 2 frames"]["median_step_s"]
    return out


# ------------------------------------------------------------------------------------ 4. memory
MEMORY_SNIPPET = r"""
import json, sys, torch
def hwm_mib():  # this process's own peak RSS (ru_maxrss would include the parent's, inherited at fork)
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
sys.path.insert(0, {tests!r}); sys.path.insert(0, {bench!r})
import bench_policies as b
from pathlib import Path
from lerobot.policies.factory import make_pre_post_processors
data = {{k: Path(v) for k, v in json.loads({data!r}).items()}}
work = Path({work!r})
stage = {stage!r}
if stage == "planner":
    from policy_data import tiny_planner_policy
    policy = b._paper_planner(data["human"], data["robot"], work / "planner_mem")
    root = data["human"]
else:
    policy = b._paper_controller(data["robot"], work / "planner_paper", data["prompts"])
    root = data["robot"]
from lerobot.datasets import LeRobotDataset
from lerobot.datasets.factory import resolve_delta_timestamps
probe = LeRobotDataset("local/x", root=root)
ds = LeRobotDataset("local/x", root=root, delta_timestamps=resolve_delta_timestamps(policy.config, probe.meta), return_uint8=True)
pre, _ = make_pre_post_processors(policy.config, dataset_stats=ds.meta.stats)
loader = torch.utils.data.DataLoader(ds, batch_size=16, shuffle=True, drop_last=True)
opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)
before = hwm_mib()
it = iter(loader)
for _ in range(3):
    batch = b._to_float(next(it), ds)
    batch = pre(batch)
    policy.train()
    loss, _ = policy(batch)
    opt.zero_grad(); loss.backward(); opt.step()
after = hwm_mib()
print(json.dumps({{"peak_rss_MiB": after, "rss_before_training_MiB": before}}))
"""


def bench_memory(data: dict[str, Path], work: Path) -> dict:
    planner_folder = _shared_planner(data, work)
    out = {}
    for stage in ("planner", "controller"):
        code = MEMORY_SNIPPET.format(
            tests=str(REPO / "tests"), bench=str(REPO / "benchmarks"),
            data=json.dumps({k: str(v) for k, v in data.items()}), work=str(work), stage=stage,
        )
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
        if result.returncode != 0:
            raise RuntimeError(result.stderr[-3000:])
        out[stage] = json.loads(result.stdout.strip().splitlines()[-1])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", choices=["latency", "training", "loading", "memory", "precision", "wrist_grad", "stages",
                                           "wrist_frozen", "gcbc_grad"], action="append")
    parser.add_argument("--calls", type=int, default=100, help="select_action calls per policy")
    parser.add_argument("--train-steps", type=int, default=5, help="timed training steps per variant")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--frames", type=int, default=60, help="frames per robot episode")
    parser.add_argument("--images", action="store_true", help="store frames as PNG instead of video")
    parser.add_argument("--json", type=Path, help="also write the results here")
    parser.add_argument("--no-compile", action="store_true", help="skip the TorchInductor variant (compiles for minutes)")
    args = parser.parse_args()
    torch.set_num_threads(torch.get_num_threads())
    parts = args.only or ["latency", "training", "loading", "memory", "precision", "wrist_grad", "stages", "wrist_frozen",
                          "gcbc_grad"]


    work = Path(tempfile.mkdtemp(prefix="bench_policies_"))
    try:
        data = _datasets(work / "data", args.episodes, args.frames, use_videos=not args.images)
        results = {"threads": torch.get_num_threads(), "torch": torch.__version__, "batch_size": args.batch_size,
                   "load_average_at_start": list(os.getloadavg())}
        if "latency" in parts:
            results["latency"] = bench_latency(data, work, args.calls, compile_too=not args.no_compile)
        if "training" in parts:
            results["training"] = bench_training(data, work, args.train_steps, args.batch_size)
        if "loading" in parts:
            results["loading"] = bench_loading(data, samples=64)
        if "memory" in parts:
            results["memory"] = bench_memory(data, work)
        if "precision" in parts:
            results["precision"] = bench_precision(data, work, args.train_steps, args.batch_size)
        if "wrist_grad" in parts:
            results["wrist_grad"] = bench_wrist_grad(data, work, args.train_steps, args.batch_size)
        if "stages" in parts:
            results["stages"] = bench_stages(data, work, args.train_steps, args.batch_size)
        if "wrist_frozen" in parts:
            results["wrist_frozen"] = bench_wrist_frozen(data, work, args.train_steps, args.batch_size)
        if "gcbc_grad" in parts:
            results["gcbc_grad"] = bench_gcbc_grad(data, work, args.train_steps, args.batch_size)
        results["load_average_at_end"] = list(os.getloadavg())
        print(json.dumps(results, indent=2))
        _print_tables(results)
        if args.json:
            args.json.write_text(json.dumps(results, indent=2))
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _print_precision(p: dict, batch: int) -> None:
    print(f"training step, float32 vs bf16 autocast (--policy.use_amp=true), batch {batch}, paper size, interleaved")
    for stage in ("planner", "controller"):
        f32, bf16 = p[stage]["float32"], p[stage]["bf16 autocast"]
        print(f"  {stage:10s} float32 {f32['median_step_s']:.2f} s/step ({f32['samples_per_s']:.2f} samples/s)  "
              f"bf16 {bf16['median_step_s']:.2f} s/step ({bf16['samples_per_s']:.2f} samples/s)  "
              f"speed-up {p[stage]['speedup_bf16_vs_float32']:.2f}x")


def _print_pair(w: dict, speedup_key: str, title: str) -> None:
    """Two interleaved variants' step times and the speed-up of the second."""
    print(title)
    for name, t in w.items():
        if isinstance(t, dict) and "median_step_s" in t:
            print(f"  {name:24s} {t['median_step_s']:.2f} s/step ({t['samples_per_s']:.2f} samples/s)")
    print(f"  speed-up {w[speedup_key]:.2f}x")


def _print_tables(r: dict) -> None:
    batch = r.get("batch_size", 16)  # files written before it was recorded all used 16
    print()
    print(f"threads {r['threads']}, load average (1/5/15 min) at start {r['load_average_at_start']}, "
          f"at end {r['load_average_at_end']} (2 cores, shared with other engineers)")
    if "latency" in r:
        lat = r["latency"]
        print("select_action latency (batch 1, 84x84, 3 cameras; interleaved in one process)")
        q = lat["quietest_burst_p50_ms"]
        for name in q:
            first = lat["first_call_s"].get(name)
            print(f"  {name:30s} p50 {lat[name]['p50_ms']:6.1f} ms  p90 {lat[name]['p90_ms']:6.1f} ms  "
                  f"quietest-burst p50 {q[name]:6.1f} ms" + (f"  first call {first:.1f} s" if first else ""))
        print(f"  ACT p50 / MimicPlay default p50 = {lat['ratio_act_over_mimicplay_p50']:.2f} "
              f"(quietest burst {lat['quietest_burst_ratio_act_over_mimicplay']:.2f}; ACT bf16 autocast / MimicPlay default = "
              f"{lat['ratio_act_bf16_over_mimicplay_p50']:.2f}); n = {lat['act']['n']} calls each")
        print("  max |action - fused float32 action| over 20 steps (normalised units): "
              + ", ".join(f"{k} {v:.1e}" for k, v in lat["max_action_diff_vs_fused_float32"].items()))
    if "precision" in r:
        _print_precision(r["precision"], batch)
    if "wrist_grad" in r:
        _print_pair(r["wrist_grad"], "speedup_last2_vs_all",
                    "stage-2 training step under bf16 autocast, wrist encoder trained through all 10 frames vs the last 2 "
                    f"(wrist_grad_frames=2), batch {batch}, paper size, interleaved")
    if "wrist_frozen" in r:
        _print_pair(r["wrist_frozen"], "speedup_frozen_vs_trained",
                    "stage-2 training step in float32, wrist encoder trained (last 2 frames) vs frozen with cached features "
                    f"(wrist_encoder_train_steps), batch {batch}, paper size, caches warm, interleaved")
    if "gcbc_grad" in r:
        _print_pair(r["gcbc_grad"], "speedup_last2_vs_all",
                    f"GC-BC training step ({r['gcbc_grad']['precision']}), view encoders trained through all 10 frames vs "
                    f"the last 2 (conditioning_grad_frames=2), wrist through the last 2, batch {batch}, paper size, interleaved")
    if "stages" in r:
        print(f"training step under bf16 autocast, ResNet-18 trunk with 4 residual stages (paper) vs 3, batch {batch}, interleaved")
        for stage in ("planner", "controller"):
            st = r["stages"][stage]
            print(f"  {stage:10s} 4 stages {st['4 stages']['median_step_s']:.2f} s/step  "
                  f"3 stages {st['3 stages']['median_step_s']:.2f} s/step  speed-up {st['speedup_3_vs_4']:.2f}x")
    if "training" in r:
        tr = r["training"]
        print(f"stage-2 training, batch {batch}, paper size (median over timed steps)")
        for reuse in ("none", "batch", "cache"):
            t = tr[reuse]
            print(f"  planner_feature_reuse={reuse:6s} {t['samples_per_s']:6.2f} samples/s  step {t['median_step_s']:.2f} s "
                  f"(data {t['median_data_s']:.2f} s)  planner features alone {t['median_planner_features_s']:.2f} s "
                  f"-> {t['samples_per_s_from_parts']:.2f} samples/s  frames encoded/step {t['planner_frames_encoded_per_step']:.0f}")
        print(f"  speed-up cache vs none: {tr['speedup_cache_vs_none']:.2f}x measured, "
              f"{tr['speedup_cache_vs_none_from_parts']:.2f}x from the parts;  batch vs none: {tr['speedup_batch_vs_none']:.2f}x"
              f"   (cache warm-up pass: {tr['cache_warmup']['seconds']:.1f} s for {tr['cache_warmup']['frames']} frames)")
    if "loading" in r:
        ld = r["loading"]
        ours = ld["loader_current_frame_ms"] + ld["policy_goal_frames_ms"] + ld["policy_trajectory_gather_ms"]
        naive = ld["loader_with_trajectory_delta_indices_ms"] + ld["policy_goal_frames_ms"]
        print(f"planner data per sample ({ld['storage']} storage, 2 views): loader current frame {ld['loader_current_frame_ms']:.1f} ms "
              f"+ goal frames {ld['policy_goal_frames_ms']:.1f} ms + trajectory gather {ld['policy_trajectory_gather_ms']:.3f} ms "
              f"= {ours:.1f} ms;  trajectory through delta indices instead: {ld['loader_with_trajectory_delta_indices_ms']:.1f} ms "
              f"+ goal frames = {naive:.1f} ms")
    if "memory" in r:
        for stage, m in r["memory"].items():
            print(f"peak RSS, {stage} training at batch 16: {m['peak_rss_MiB']:.0f} MiB "
                  f"(before the first step: {m['rss_before_training_MiB']:.0f} MiB)")


if __name__ == "__main__":
    main()
