"""Can the task be read, linearly, off a planner's view of the goal frame? (evaluation/goal_probe.py)

On the early frames of every episode of a task dataset (robot demos or prompts, where all trained
tasks start alike), with the goal `--goal-horizon` frames ahead, prints the episode-grouped 5-fold
accuracy of a logistic regression predicting the task from: the goal frame's 16x16 pixels (the
no-encoder reference), the planner's visual features of the goal frame, its latent plan, and the
current frame's features (the control: near chance if the start frames look alike).

    python benchmarks/planner_goal_probe.py --planner RUN/planner/checkpoints/last/pretrained_model \
        --dataset DATA/robot_demos [--goal-horizon 400] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def ratio_text(ratio: float | None) -> str:
    return "undefined: no spread within a task" if ratio is None else f"{ratio:.2f}"


def main(argv: list[str] | None = None) -> None:
    from lerobot_mimicplay.evaluation.figures import FrameSource, load_planner
    from lerobot_mimicplay.evaluation.goal_probe import goal_probe

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--planner", type=Path, required=True, help="a mimicplay_planner pretrained_model folder")
    parser.add_argument("--dataset", type=Path, action="append", required=True, help="task dataset folder (repeatable)")
    parser.add_argument("--goal-horizon", type=int, default=400, help="frames of the dataset between frame and goal")
    parser.add_argument("--per-episode", type=int, default=6, help="frames per episode")
    parser.add_argument("--within", type=int, default=60, help="frames are taken from the first WITHIN of each episode")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)

    policy = load_planner(args.planner)
    results = []
    for root in args.dataset:
        source = FrameSource.open(root, policy.config.effector_key, policy.config.effector_valid_key)
        result = {"dataset": str(root), **goal_probe(policy, source, args.goal_horizon, args.per_episode, args.within)}
        results.append(result)
        print(f"{root}: {result['frames']} frames of {result['episodes']} episodes, tasks {result['tasks']}, "
              f"goal {args.goal_horizon} frames ahead; chance {result['chance']:.2f}")
        for name, accuracy in result["accuracy"].items():
            print(f"  {name:36s} {accuracy:.2f}")
        spread = result["latent_plan_spread"]
        print(f"  latent plan, unstandardised: RMS norm {spread['rms_norm']:.3g}, between task means "
              f"{spread['between_task_means']:.3g}, within a task {spread['within_task']:.3g} "
              f"(ratio {ratio_text(spread['between_over_within'])})")
        print("    distance to the own task's mean, median / max: " + ", ".join(
            f"{task} {d['median']:.3g} / {d['max']:.3g}" for task, d in spread["within_by_task"].items()))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"planner": str(args.planner), "results": results}, indent=2) + "\n")


if __name__ == "__main__":
    main()
