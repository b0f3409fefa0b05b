"""How well a stage-1 checkpoint predicts the next effector positions, against two baselines.

A falling training NLL does not say whether the planner's point prediction is any good: a broad
mixture can score well with a mode near the truth while its heaviest mode is elsewhere. This
prints, over frames spread across a dataset (robot demos or human play), the mean distance between
the true next `trajectory_points` effector positions and:

- the heaviest mode's mean (what `predict_trajectory` and the decoded-plans figure show),
- the nearest mode's mean (the best the mixture offers), with that mode's mean weight,
- "stay": the current effector position repeated (a planner must beat this to be useful),
- the dataset's centroid (what a planner ignoring its inputs would learn),
- an oracle that knows the effector position at the goal frame (the planner sees only the goal
  image) and moves there in a straight line at constant speed: how much reading the hand's
  position off the goal image alone could give;

and, to see whether the plan uses its goal, the same mixture's figures when each frame gets the
goal of another chosen frame (a fixed permutation), plus the mean trajectory NLL (world metres,
masked points marginalised) with the true and with the shuffled goals.

    python benchmarks/planner_accuracy.py --planner RUN/planner/checkpoints/last/pretrained_model \
        --dataset DATA/human_play --dataset DATA/robot_demos
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def planner_accuracy(planner_folder: Path, dataset_root: Path, frames: int, horizon: int | None, policy=None) -> dict:
    """Accuracy figures of one planner on one dataset; `policy` is the already loaded planner, if the caller has it."""
    from lerobot_mimicplay.evaluation.figures import FrameSource, default_horizon, evenly_spaced_frames, latent_plans, load_planner
    from lerobot_mimicplay.evaluation.plans import goal_index
    from lerobot_mimicplay.policies.common.frames import future_indices
    from lerobot_mimicplay.policies.common.gmm import MixtureParams, mixture_log_prob

    policy = policy if policy is not None else load_planner(planner_folder)
    cfg = policy.config
    source = FrameSource.open(dataset_root, cfg.effector_key, cfg.effector_valid_key)
    horizon = horizon if horizon is not None else default_horizon(policy)
    points = cfg.trajectory_points
    chosen = evenly_spaced_frames(source, frames, horizon, points * cfg.trajectory_stride)
    index = np.asarray([i for i, _ in chosen], dtype=np.int64)
    end = np.asarray([e for _, e in chosen], dtype=np.int64)
    future, inside = future_indices(torch.from_numpy(index), torch.from_numpy(end), points, cfg.trajectory_stride)
    truth = torch.from_numpy(source.effector(future.numpy())).float()  # (N, P, 3)
    valid = torch.from_numpy(inside.numpy() & source.valid(future.numpy()))  # (N, P)
    now = torch.from_numpy(source.effector(index)).float()  # (N, 3)
    goals = goal_index(index, end, horizon)
    shuffled = goals[np.random.default_rng(0).permutation(len(goals))]
    with torch.no_grad():
        out = policy.planner.trajectory_distribution(latent_plans(policy, source, index, goals), now)
        out_shuffled = policy.planner.trajectory_distribution(latent_plans(policy, source, index, shuffled), now)

    def error(prediction: torch.Tensor) -> float:  # (N, P, 3) -> mean over valid points, metres
        distance = (prediction - truth).norm(dim=-1)
        return float(distance[valid].mean())

    centroid = truth[valid].mean(0).expand_as(truth)
    goal_position = torch.from_numpy(source.effector(goals)).float()  # (N, 3)
    gap = torch.from_numpy(goals - index).float().clamp(min=1)  # goals are clamped to the episode's end
    progress = (torch.arange(1, points + 1) * cfg.trajectory_stride / gap[:, None]).clamp(max=1)  # (N, P)
    oracle = now[:, None] + progress[..., None] * (goal_position - now)[:, None]
    result = {"dataset": str(dataset_root), "frames": len(index), "goal_horizon": horizon,
              "stay_error_m": error(now[:, None].expand_as(truth)), "centroid_error_m": error(centroid),
              "oracle_goal_line_error_m": error(oracle)}
    mask = valid.repeat_interleave(3, dim=1).float()
    used = valid.any(-1)

    def mixture_figures(params: MixtureParams) -> dict:
        means = params.means.unflatten(-1, (points, 3))  # (N, K, P, 3)
        weights = params.logits.softmax(-1)  # (N, K)
        per_mode = ((means - truth[:, None]).norm(dim=-1) * valid[:, None]).sum(-1) / valid.sum(-1, keepdim=True).clamp(min=1)
        heaviest = weights.argmax(-1)
        nearest = per_mode.argmin(-1)
        rows = torch.arange(len(index))
        nll = -mixture_log_prob(params, truth.flatten(1), mask)
        return {
            "heaviest_mode_error_m": error(means[rows, heaviest]),
            "nearest_mode_error_m": error(means[rows, nearest]),
            "nearest_mode_weight": float(weights[rows, nearest].mean()),
            "mode_weights": weights.mean(0).tolist(),
            "mean_std_m": float(params.stds.mean()),
            "trajectory_nll": float(nll[used].mean()),
        }

    if isinstance(out, MixtureParams):
        result.update(mixture_figures(out))
        result["shuffled_goal"] = mixture_figures(out_shuffled)
    else:
        result["prediction_error_m"] = error(out.unflatten(-1, (points, 3)))
        result["shuffled_goal"] = {"prediction_error_m": error(out_shuffled.unflatten(-1, (points, 3)))}
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--planner", type=Path, required=True, help="a mimicplay_planner pretrained_model folder")
    parser.add_argument("--dataset", type=Path, action="append", required=True, help="dataset folder (repeatable)")
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--goal-horizon", type=int, default=None, help="default: middle of the training range")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    from lerobot_mimicplay.evaluation.figures import load_planner

    policy = load_planner(args.planner)
    results = [planner_accuracy(args.planner, root, args.frames, args.goal_horizon, policy=policy) for root in args.dataset]
    for r in results:
        line = f"{Path(r['dataset']).name}: {r['frames']} frames, H={r['goal_horizon']}: "
        if "heaviest_mode_error_m" in r:
            line += (f"heaviest mode {r['heaviest_mode_error_m'] * 100:.1f} cm, nearest mode "
                     f"{r['nearest_mode_error_m'] * 100:.1f} cm (weight {r['nearest_mode_weight']:.2f}), ")
        else:
            line += f"prediction {r['prediction_error_m'] * 100:.1f} cm, "
        line += (f"stay {r['stay_error_m'] * 100:.1f} cm, centroid {r['centroid_error_m'] * 100:.1f} cm, "
                 f"oracle line to the goal's effector {r['oracle_goal_line_error_m'] * 100:.1f} cm")
        other = r["shuffled_goal"]
        if "trajectory_nll" in r:
            line += (f"; NLL {r['trajectory_nll']:.1f}. Shuffled goals: heaviest mode "
                     f"{other['heaviest_mode_error_m'] * 100:.1f} cm, nearest {other['nearest_mode_error_m'] * 100:.1f} cm, "
                     f"NLL {other['trajectory_nll']:.1f}")
        else:
            line += f". Shuffled goals: prediction {other['prediction_error_m'] * 100:.1f} cm"
        print(line)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
