"""`mimicplay-generate`: write the project's datasets.

    mimicplay-generate robot-demos --root data/robot_demos [--tasks task_1,task_2,task_3]
                                   [--episodes-per-task 20] [--seed 0] [--workers N] [--image-size 84]

Subcommands are registered in `SUBCOMMANDS` (name -> `Subcommand(help, add_arguments, run)`); adding
one is one entry there. `run(args)` returns the exit status; errors that are the user's to fix are
raised as `ValueError` (or a subclass) and printed without a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass

from lerobot_mimicplay.datagen.human_play import add_human_play_arguments, run_human_play
from lerobot_mimicplay.datagen.prompts import add_prompts_arguments, run_prompts


@dataclass(frozen=True)
class Subcommand:
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


# --- robot-demos ---------------------------------------------------------------------------------


def add_robot_demo_arguments(parser: argparse.ArgumentParser) -> None:
    from lerobot_mimicplay.envs.tasks import TASK_NAMES, TRAINED_TASKS

    parser.add_argument("--root", required=True, help="dataset folder to create (or resume, or find complete)")
    parser.add_argument(
        "--tasks", default=",".join(TRAINED_TASKS), help=f"comma-separated tasks (known: {', '.join(TASK_NAMES)})"
    )
    parser.add_argument("--episodes-per-task", type=int, default=20, help="successful demos per task (paper: 20 or 40)")
    parser.add_argument("--seed", type=int, default=0, help="base seed; the dataset is a pure function of it and the settings")
    parser.add_argument("--workers", type=int, default=1, help="processes generating in parallel (shards merged at the end)")
    parser.add_argument("--image-size", type=int, default=84, help="square camera images, pixels")
    parser.add_argument("--repo-id", default=None, help="LeRobot repo id stored in the dataset (default: local/<root name>)")
    parser.add_argument("--max-steps", type=int, default=1200, help="step limit of one expert attempt (20 Hz)")
    parser.add_argument("--max-attempts", type=int, default=20, help="seeds tried per episode before giving up")
    parser.add_argument(
        "--recovery-pushes-hz", type=float, default=0.0,
        help="expected recovery pushes per second of approach (datagen/expert.py; recorded actions stay the "
        "expert's): demos that show how to come back from a few cm off. 0: none",
    )
    parser.add_argument(
        "--no-videos", action="store_true", help="store PNG frames instead of MP4 video (faster to read, larger)"
    )
    parser.add_argument(
        "--shard-cache",
        default=None,
        help="folder keeping every finished episode; later runs with the same settings copy the episodes they share",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_robot_demos(args: argparse.Namespace) -> int:
    from lerobot_mimicplay.datagen.robot_demos import RobotDemoSettings, generate_robot_demos, staging_dir

    settings = RobotDemoSettings(
        tasks=tuple(args.tasks.split(",")),
        episodes_per_task=args.episodes_per_task,
        seed=args.seed,
        image_size=args.image_size,
        max_steps=args.max_steps,
        max_attempts=args.max_attempts,
        use_videos=not args.no_videos,
        expert={"perturbation_rate_hz": args.recovery_pushes_hz} if args.recovery_pushes_hz else {},
    )
    try:
        summary = generate_robot_demos(
            args.root, settings, workers=args.workers, repo_id=args.repo_id, progress=not args.no_progress,
            shard_cache=args.shard_cache,
        )
    except KeyboardInterrupt:
        from pathlib import Path

        print(
            f"\nInterrupted. Finished episodes are kept in {staging_dir(Path(args.root).expanduser().resolve())}; "
            "rerun the same command to continue.",
            file=sys.stderr,
        )
        return 130
    if summary["already_complete"]:
        print(f"{summary['root']} is already complete ({summary['episodes']} episodes); nothing to do.")
        return 0
    print(
        f"Wrote {summary['root']}: {summary['episodes']} episodes ({summary['new_episodes']} new, "
        f"{summary['reused_episodes']} copied from the shard cache, "
        f"{summary['discarded_attempts']} failed attempts discarded) in {summary['seconds']:.0f} s "
        f"(merge {summary['merge_seconds']:.0f} s): {summary['demos_per_minute']:.2f} demos/minute "
        f"with {args.workers} worker(s)."
    )
    return 0


SUBCOMMANDS: dict[str, Subcommand] = {
    "robot-demos": Subcommand(
        "scripted robot demonstrations in the sim kitchen (kind robot_demos)", add_robot_demo_arguments, run_robot_demos
    ),
    # Issue 4 (datagen/human_play.py, datagen/prompts.py).
    "human-play": Subcommand("simulated human play in the sim kitchen (kind human_play)",
                             add_human_play_arguments, run_human_play),
    "prompts": Subcommand("a robot and a human prompt video for every task (kind prompts)",
                          add_prompts_arguments, run_prompts),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mimicplay-generate", description=__doc__.split("\n\n")[0])
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, subcommand in SUBCOMMANDS.items():
        sub = subparsers.add_parser(name, help=subcommand.help, description=subcommand.help)
        subcommand.add_arguments(sub)
        sub.set_defaults(_run=subcommand.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    from lerobot_mimicplay.hub import default_to_offline

    default_to_offline()
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args))
    except ValueError as err:  # the user's to fix: bad names, refused folders, impossible settings
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
