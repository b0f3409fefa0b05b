"""Trace one evaluation episode of a `mimicplay` checkpoint step by step (evaluation/trace.py).

Runs the real `lerobot-eval` in this process, one env, one episode, and prints every 50 steps the
prompt progress and goal frame, the effector position, how far it moved, where the planner's
decoded plan ends, the gripper command and the mixture's probability of opening the gripper, and
the objects moved so far; writes every step (object state and the whole decoded plan included)
to --out.

    python benchmarks/rollout_trace.py --policy RUN/controller/checkpoints/last/pretrained_model \
        --task task_1 --seed 100002 --prompts DATA/prompts/robot --out trace.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from lerobot_mimicplay.evaluation.study import read_episode_records
from lerobot_mimicplay.evaluation.trace import trace_table, traced_env, traced_policy, with_objects
from lerobot_mimicplay.policies.mimicplay.configuration_mimicplay import ACTION_SELECTION


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", type=Path, required=True, help="a mimicplay pretrained_model folder")
    parser.add_argument("--task", default="task_1")
    parser.add_argument("--seed", type=int, default=100000, help="env seed (evaluation seeds start at 100000)")
    parser.add_argument("--prompts", type=Path, required=True, help="prompt dataset (PROMPTS/robot or PROMPTS/human)")
    parser.add_argument("--image-size", type=int, default=84)
    parser.add_argument("--episode-length", type=int, default=1200)
    parser.add_argument("--action-selection", choices=ACTION_SELECTION,
                        help="override the checkpoint's policy.action_selection")
    parser.add_argument("--every", type=int, default=50, help="print one row per this many steps")
    parser.add_argument("--out", type=Path, required=True, help="JSON: the per-step rows and the episode outcome")
    args = parser.parse_args(argv)
    if not (args.policy / "config.json").is_file():
        raise SystemExit(f"No checkpoint at '{args.policy}': pass a pretrained_model folder (it holds config.json).")

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from lerobot.scripts.lerobot_eval import main as lerobot_eval

    with tempfile.TemporaryDirectory() as scratch:
        episodes = Path(scratch) / "episodes"
        eval_argv = [
            "lerobot-eval", f"--policy.path={args.policy}", "--env.type=mimicplay_kitchen", f"--env.task={args.task}",
            f"--env.observation_height={args.image_size}", f"--env.observation_width={args.image_size}",
            f"--env.episode_length={args.episode_length}", f"--env.episode_log_dir={episodes}",
            "--eval.n_episodes=1", "--eval.batch_size=1", "--eval.use_async_envs=false", f"--seed={args.seed}",
            f"--output_dir={Path(scratch) / 'eval'}", f"--policy.prompt_dataset_root={args.prompts}",
        ]
        if args.action_selection:
            eval_argv.append(f"--policy.action_selection={args.action_selection}")
        rows: list[dict] = []
        objects: list[dict] = []
        saved_argv, sys.argv = sys.argv, eval_argv
        try:
            with traced_policy(rows), traced_env(objects):
                lerobot_eval()
        finally:
            sys.argv = saved_argv
        rows = with_objects(rows, objects)
        (outcome,) = read_episode_records(episodes)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"policy": str(args.policy), "task": args.task, "seed": args.seed,
                                    "action_selection": args.action_selection or "checkpoint's", "outcome": outcome, "steps": rows}))
    print(f"{args.task}, env seed {args.seed}: subgoals reached {outcome.get('achieved_any', outcome['completed_subgoals'])}\n")
    print(trace_table(rows, every=args.every))
    print(f"Every step: {args.out}")


if __name__ == "__main__":
    main()
