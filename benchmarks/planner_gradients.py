"""Gradient norms of a stage-1 checkpoint's two loss terms, against the clip LeRobot applies.

The planner's loss is trajectory NLL + kl_weight * KL. LeRobot clips the *total* gradient norm
to `optimizer_grad_clip_norm` (10). This prints, per batch, the norm of the trajectory term's
gradient, of the KL term's, of the total, and the clip's scale factor. It shows how the two terms
compare. Note that AdamW's per-parameter normalisation cancels a scale common to all gradients, so
a small clip factor alone does not slow learning (docs/benchmark.md, "Planner diagnosis").

    python benchmarks/planner_gradients.py --planner RUN/planner/checkpoints/002000/pretrained_model \
        --dataset DATA/human_play --kl-dataset DATA/robot_demos
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch


def gradient_split(planner: Path, dataset: Path, kl_dataset: Path, batches: int, batch_size: int) -> list[dict]:
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_mimicplay.policies.mimicplay_planner.modeling_mimicplay_planner import MimicPlayPlannerPolicy

    policy = MimicPlayPlannerPolicy.from_pretrained(planner)
    policy.config.kl_robot_dataset_root = str(kl_dataset)
    kl_weight = policy.config.kl_weight
    clip = policy.config.optimizer_grad_clip_norm
    policy.attach_dataset(dataset, f"local/{dataset.name}")
    probe = LeRobotDataset(f"local/{dataset.name}", root=dataset)
    frames = LeRobotDataset(f"local/{dataset.name}", root=dataset,
                            delta_timestamps=resolve_delta_timestamps(policy.config, probe.meta))
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(planner))
    loader = torch.utils.data.DataLoader(frames, batch_size=batch_size, shuffle=True,
                                         generator=torch.Generator().manual_seed(0))
    params = [p for p in policy.parameters() if p.requires_grad]
    policy.train()

    def gradients(weight: float, batch: dict, seed: int) -> tuple[list[torch.Tensor], dict]:
        policy.config.kl_weight = weight
        torch.manual_seed(seed)  # the same goals and KL frames for both calls
        loss, info = policy(batch)
        grads = torch.autograd.grad(loss, params, allow_unused=True)
        return [torch.zeros_like(p) if g is None else g for g, p in zip(grads, params)], info

    def norm(grads: list[torch.Tensor]) -> float:
        return float(torch.sqrt(sum((g**2).sum() for g in grads)))

    rows = []
    iterator = iter(loader)
    for b in range(batches):
        batch = pre(next(iterator))
        trajectory, _ = gradients(0.0, batch, b)
        total, info = gradients(kl_weight, batch, b)
        kl = [t - g for t, g in zip(total, trajectory)]
        total_norm = norm(total)
        rows.append({"trajectory_grad_norm": norm(trajectory), "kl_grad_norm": norm(kl), "total_grad_norm": total_norm,
                     "kl": info["kl"], "clip_scale": min(1.0, clip / total_norm) if clip else 1.0})
    policy.config.kl_weight = kl_weight
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--planner", type=Path, required=True)
    parser.add_argument("--dataset", type=Path, required=True, help="the planner's training dataset")
    parser.add_argument("--kl-dataset", type=Path, required=True, help="the robot dataset of the KL term")
    parser.add_argument("--batches", type=int, default=4)
    parser.add_argument("--batch-size", type=int, default=16)
    args = parser.parse_args()
    for b, row in enumerate(gradient_split(args.planner, args.dataset, args.kl_dataset, args.batches, args.batch_size)):
        print(f"batch {b}: |grad trajectory| {row['trajectory_grad_norm']:.1f}, |grad kl_weight*KL| {row['kl_grad_norm']:.1f}, "
              f"|grad total| {row['total_grad_norm']:.1f}, KL {row['kl']:.3f}, clip scales every step by {row['clip_scale']:.4f}")


if __name__ == "__main__":
    main()
