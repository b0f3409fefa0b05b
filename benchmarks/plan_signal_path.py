"""Where is a stage-2 controller's goal lost? The own goal's against another task's, layer by layer.

`controller_goal_use.py` shows that a controller's action NLL barely changes when its windows get
another task's goal. This follows the change through the network on the same windows (the first
`--first-frames` frames of each episode by default, where only the plan tells the tasks apart):
for each stage (the conditioning c_t that joins the token, the token's conditioning part W_c c_t,
the whole token, the transformer's output, the action head's heaviest-mode mean) it prints the
mean norm of the change between the two goals relative to the mean norm of the stage's output.
A plan that carries the task but whose change vanishes at a later stage says which layer ignores
it; a change small already at the token says the input side is too weak. Evaluation mode.

    python benchmarks/plan_signal_path.py --policy RUN/controller/checkpoints/last/pretrained_model \
        --dataset DATA/prompts/robot [--first-frames 40] [--windows 120] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from controller_goal_use import goal_pairs, load_controller, open_swap_dataset, window_starts  # noqa: E402

STAGES = ("conditioning", "token conditioning part", "token", "transformer output", "action (heaviest-mode mean)")


def relative_changes(own: dict[str, torch.Tensor], other: dict[str, torch.Tensor]) -> dict[str, float]:
    """Per stage: mean norm (over the last axis) of other - own, over the mean norm of own."""
    out = {}
    for stage in own:
        change = (other[stage] - own[stage]).norm(dim=-1).mean()
        out[stage] = float(change / own[stage].norm(dim=-1).mean().clamp(min=1e-12))
    return out


def stage_outputs(policy, batch: dict, goals: torch.Tensor) -> dict[str, torch.Tensor]:
    """Every stage's output for the batch's windows with the given goal frames (eval mode)."""
    from lerobot_mimicplay.policies.common.gmm import mixture_most_likely_mean
    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import GOAL_INDEX

    seen: dict[str, torch.Tensor] = {}
    conditioning_dim = policy.token.in_features - policy.config.image_feature_dim - policy.config.proprio_feature_dim

    def token_input(module, args):
        conditioning = args[0][..., -conditioning_dim:]
        seen["conditioning"] = conditioning.detach().clone()
        seen["token conditioning part"] = (conditioning @ module.weight[:, -conditioning_dim:].T).detach().clone()

    hooks = [
        policy.token.register_forward_pre_hook(token_input),
        policy.token.register_forward_hook(lambda m, a, out: seen.__setitem__("token", out.detach().clone())),
        policy.transformer.register_forward_hook(lambda m, a, out: seen.__setitem__("transformer output", out.detach().clone())),
    ]
    try:
        with torch.no_grad():
            params, _ = policy.window_mixture({**batch, GOAL_INDEX: goals})
    finally:
        for hook in hooks:
            hook.remove()
    seen["action (heaviest-mode mean)"] = mixture_most_likely_mean(params)
    return {stage: seen[stage] for stage in STAGES}


def signal_path(policy, pre, dataset_root: Path, windows: int, batch_size: int, seed: int, first_frames: int | None) -> dict:
    dataset, _, task, bounds = open_swap_dataset(policy, dataset_root)
    chosen = window_starts(bounds, windows, first_frames)
    own_all: dict[str, list[torch.Tensor]] = {s: [] for s in STAGES}
    other_all: dict[str, list[torch.Tensor]] = {s: [] for s in STAGES}
    for batch, own_goals, other_goals in goal_pairs(policy, pre, dataset, bounds, task, chosen, batch_size, seed):
        own = stage_outputs(policy, batch, own_goals)
        other = stage_outputs(policy, batch, other_goals)
        for stage in STAGES:
            own_all[stage].append(own[stage].flatten(0, -2))
            other_all[stage].append(other[stage].flatten(0, -2))
    own_cat = {s: torch.cat(v) for s, v in own_all.items()}
    other_cat = {s: torch.cat(v) for s, v in other_all.items()}
    return {"dataset": str(dataset_root), "windows": len(chosen), "first_frames": first_frames,
            "relative_change": relative_changes(own_cat, other_cat)}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", type=Path, required=True, help="a mimicplay pretrained_model folder")
    parser.add_argument("--dataset", type=Path, action="append", required=True, help="robot task dataset (repeatable)")
    parser.add_argument("--first-frames", type=int, default=40, help="windows from each episode's first N frames (0: all)")
    parser.add_argument("--windows", type=int, default=120)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    policy, pre = load_controller(args.policy)
    if not policy.config.use_planner:
        raise ValueError(f"{args.policy} is a GC-BC controller (use_planner=false): it has no latent plan to follow.")
    results = [signal_path(policy, pre, root, args.windows, args.batch_size, args.seed, args.first_frames or None)
               for root in args.dataset]
    for r in results:
        changes = ", ".join(f"{stage} {value:.3f}" for stage, value in r["relative_change"].items())
        print(f"{Path(r['dataset']).name} ({r['windows']} windows): change with another task's goal, relative: {changes}")
    if args.json:
        args.json.write_text(json.dumps({"policy": str(args.policy), "results": results}, indent=2))


if __name__ == "__main__":
    main()
