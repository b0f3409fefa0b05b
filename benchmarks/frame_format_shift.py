"""How far video storage moves the frames a policy trains on from the renders it sees when acting.

Training reads camera frames from the dataset; by default LeRobot stores them as video (AV1,
yuv420p, CRF 30, which at 84x84 halves the colour resolution to 42x42). At evaluation the env hands
the policy its clean renders. This measures that gap on the same episodes stored both ways
(`mimicplay-generate` is a pure function of its seed, so the two folders hold identical states):

- per camera: PSNR, mean and 99th-percentile absolute difference (0-255) of video vs lossless;
- with `--planner`: how far the planner's per-view features, its latent plan and its decoded
  trajectory (heaviest mode) move between the two, each against the change that one and five
  control steps (50 and 250 ms) of the episode itself cause in the lossless frames, and the
  trajectory NLL and heaviest-mode error on each (benchmarks/planner_accuracy.py);
- with `--decoders`: whether LeRobot's two video decoders (PyAV, and torchcodec where FFmpeg's
  libraries load) give the same frames, since which one a run used depends on the machine;
- with `--controller`: a stage-2 checkpoint's per-window action NLL on each, same windows and goals
  (benchmarks/controller_goal_use.py; it needs episodes of two tasks or more).

    mimicplay-generate robot-demos --root OUT/lossless --tasks task_1,task_2 --episodes-per-task 1 --seed 0 --no-videos
    mimicplay-generate robot-demos --root OUT/video --tasks task_1,task_2 --episodes-per-task 1 --seed 0
    python benchmarks/frame_format_shift.py --lossless OUT/lossless --video OUT/video \
        --planner RUN/planner/checkpoints/last/pretrained_model \
        --controller RUN/controller/checkpoints/last/pretrained_model --json shift.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from controller_goal_use import goal_use, load_controller  # noqa: E402
from planner_accuracy import planner_accuracy  # noqa: E402

STEPS_OF_MOTION = (1, 5)  # the episode's own change over this many control steps is the yardstick


def open_pair(lossless: Path, video: Path, effector_key: str, valid_key: str | None):
    """Both sources, after checking that they hold the same episodes with the same effector path."""
    from lerobot_mimicplay.evaluation.figures import FrameSource

    a, b = (FrameSource.open(root, effector_key, valid_key) for root in (lossless, video))
    if a.episode_ranges() != b.episode_ranges():
        raise ValueError(f"'{lossless}' and '{video}' do not hold the same episodes ({len(a.episode_ranges())} vs "
                         f"{len(b.episode_ranges())}, or different lengths): generate both with the same "
                         "mimicplay-generate arguments, one with --no-videos.")
    everything = np.arange(a.frames.num_frames)
    if not np.allclose(a.effector(everything), b.effector(everything)):
        raise ValueError(f"'{lossless}' and '{video}' have different effector paths: not the same seeds or settings.")
    if a.frames.meta.video_keys:
        raise ValueError(f"--lossless '{lossless}' stores its cameras as video; generate it with --no-videos.")
    return a, b


def spread_frames(ranges: list[tuple[int, int]], count: int, margin: int) -> np.ndarray:
    """`count` absolute indices spread over all episodes, each with `margin` frames after it."""
    candidates = np.concatenate([np.arange(start, end - margin) for start, end in ranges if end - start > margin])
    return candidates[np.linspace(0, len(candidates) - 1, min(count, len(candidates))).astype(int)]


def image_shift(lossless, video, keys: list[str], index: np.ndarray) -> dict[str, dict[str, float]]:
    out = {}
    for key in keys:
        difference = (lossless.images(key, index) - video.images(key, index)).abs() * 255.0
        mse = float((difference / 255.0).pow(2).mean())
        out[key] = {"psnr_db": 10.0 * np.log10(1.0 / max(mse, 1e-12)), "mean_abs_255": float(difference.mean()),
                    "p99_abs_255": float(torch.quantile(difference.flatten()[::7], 0.99))}
    return out


def planner_shift(planner_folder: Path, lossless, video, index: np.ndarray, horizon: int | None) -> dict:
    from lerobot_mimicplay.evaluation.figures import default_horizon, encode_frames, goal_index, latent_plans, load_planner

    policy = load_planner(planner_folder)
    horizon = horizon if horizon is not None else default_horizon(policy)
    end = np.asarray([next(e for s, e in lossless.episode_ranges() if s <= i < e) for i in index])
    goal = goal_index(index, end, horizon)
    now = torch.from_numpy(lossless.effector(index)).float()

    def norm(x: torch.Tensor) -> float:
        return float(x.flatten(1).norm(dim=-1).mean())

    def heaviest(plans: torch.Tensor, effector: torch.Tensor = now) -> torch.Tensor:
        """World positions (N, P, 3) of the heaviest mode (the MSE head's output for no-GMM planners)."""
        with torch.no_grad():
            out = policy.planner.trajectory_distribution(plans, effector)
        if isinstance(out, torch.Tensor):
            return out.unflatten(-1, (-1, 3))
        means = out.means.unflatten(-1, (policy.config.trajectory_points, 3))
        return means[torch.arange(len(index)), out.logits.argmax(-1)]

    features = {name: encode_frames(policy, source, index) for name, source in (("lossless", lossless), ("video", video))}
    plans = {name: latent_plans(policy, source, index, goal) for name, source in (("lossless", lossless), ("video", video))}
    result = {"planner": str(planner_folder), "goal_horizon": horizon,
              "feature_shift": norm(features["video"] - features["lossless"]),
              "plan_shift": norm(plans["video"] - plans["lossless"]),
              "trajectory_shift_cm": 100.0 * float((heaviest(plans["video"]) - heaviest(plans["lossless"])).norm(dim=-1).mean())}
    for steps in STEPS_OF_MOTION:
        later = index + steps
        moved_features = encode_frames(policy, lossless, later)
        moved_plans = latent_plans(policy, lossless, later, goal)
        result[f"feature_motion_{steps}_steps"] = norm(moved_features - features["lossless"])
        result[f"plan_motion_{steps}_steps"] = norm(moved_plans - plans["lossless"])
        moved_now = torch.from_numpy(lossless.effector(later)).float()
        moved_trajectory = heaviest(moved_plans, moved_now) - heaviest(plans["lossless"])
        result[f"trajectory_motion_{steps}_steps_cm"] = 100.0 * float(moved_trajectory.norm(dim=-1).mean())
    frames = len(index)
    result["accuracy"] = {name: planner_accuracy(planner_folder, source.root, frames, horizon, policy=policy)
                          for name, source in (("lossless", lossless), ("video", video))}
    return result


def decoder_agreement(video_root: Path, keys: list[str], index: np.ndarray) -> dict:
    """Largest pixel difference (0-255) between the PyAV and torchcodec decodings of the same frames."""
    from lerobot_mimicplay.policies.common.frames import DatasetFrames, torchcodec_loads

    if not torchcodec_loads():
        return {"torchcodec": "unavailable (FFmpeg's shared libraries do not load)"}
    pyav, torchcodec = (DatasetFrames(video_root, video_backend=name) for name in ("pyav", "torchcodec"))
    rows = torch.from_numpy(index)
    return {key: float((pyav.images(key, rows) - torchcodec.images(key, rows)).abs().max() * 255.0) for key in keys}


def controller_shift(controller_folder: Path, lossless_root: Path, video_root: Path, windows: int, seed: int = 0) -> dict:
    """Action NLL of a stage-2 checkpoint on the same windows and goals, read from either format."""
    policy, pre = load_controller(controller_folder)
    result: dict = {"controller": str(controller_folder)}
    for name, root in (("lossless", lossless_root), ("video", video_root)):
        torch.manual_seed(seed)
        result[name] = goal_use(policy, pre, root, windows, batch_size=16, seed=seed)
    result["nll_lossless_minus_video"] = result["lossless"]["nll_own_goal"] - result["video"]["nll_own_goal"]
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--lossless", type=Path, required=True, help="dataset generated with --no-videos (PNG frames)")
    parser.add_argument("--video", type=Path, required=True, help="the same episodes stored as video (the default)")
    parser.add_argument("--planner", type=Path, help="a mimicplay_planner pretrained_model folder (optional)")
    parser.add_argument("--controller", type=Path, help="a stage-2 (mimicplay) pretrained_model folder (optional)")
    parser.add_argument("--decoders", action="store_true", help="compare PyAV's and torchcodec's frames of --video")
    parser.add_argument("--frames", type=int, default=120, help="frames (planner) and windows (controller) compared")
    parser.add_argument("--goal-horizon", type=int, default=None, help="default: middle of the planner's training range")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()

    from lerobot_mimicplay.constants import OBS_EFFECTOR_POSITION, OBS_EFFECTOR_VALID

    lossless, video = open_pair(args.lossless, args.video, OBS_EFFECTOR_POSITION, OBS_EFFECTOR_VALID)
    index = spread_frames(lossless.episode_ranges(), args.frames, max(STEPS_OF_MOTION))
    result = {"lossless": str(args.lossless), "video": str(args.video), "frames": len(index),
              "images": image_shift(lossless, video, list(video.frames.meta.camera_keys), index)}
    result["video_encoding"] = {key: video.frames.meta.features[key].get("info") for key in video.frames.meta.video_keys}
    for key, figures in result["images"].items():
        print(f"{key}: PSNR {figures['psnr_db']:.1f} dB, mean |diff| {figures['mean_abs_255']:.2f}, "
              f"p99 |diff| {figures['p99_abs_255']:.0f} (0-255)")
    if args.decoders:
        result["decoders"] = decoder_agreement(args.video, list(video.frames.meta.camera_keys), index)
        print(f"PyAV vs torchcodec, largest difference (0-255): {result['decoders']}")
    if args.planner is not None:
        shift = planner_shift(args.planner, lossless, video, index, args.goal_horizon)
        result["planner"] = shift
        for what in ("feature", "plan"):
            motion = ", ".join(f"{shift[f'{what}_motion_{s}_steps']:.3f} over {s} step(s)" for s in STEPS_OF_MOTION)
            print(f"{what}s: video vs lossless {shift[f'{what}_shift']:.3f}; the episode's own change {motion}")
        motion = ", ".join(f"{shift[f'trajectory_motion_{s}_steps_cm']:.2f} cm over {s} step(s)" for s in STEPS_OF_MOTION)
        print(f"decoded trajectory (heaviest mode): video vs lossless {shift['trajectory_shift_cm']:.2f} cm; "
              f"the episode's own change {motion}")
        for name, accuracy in shift["accuracy"].items():
            print(f"{name}: heaviest mode {accuracy.get('heaviest_mode_error_m', float('nan')) * 100:.1f} cm off, "
                  f"trajectory NLL {accuracy.get('trajectory_nll', float('nan')):.1f}")
    if args.controller is not None:
        shift = controller_shift(args.controller, args.lossless, args.video, args.frames)
        result["controller"] = shift
        print(f"controller action NLL: lossless {shift['lossless']['nll_own_goal']:.3f}, video "
              f"{shift['video']['nll_own_goal']:.3f} (its training data's format), over {shift['video']['windows']} windows")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
