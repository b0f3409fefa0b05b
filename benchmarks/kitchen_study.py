"""Run the kitchen study (docs/benchmark.md), or any part of it, resumably.

    python benchmarks/kitchen_study.py --methods mimicplay,mimicplay_0_human --seeds 0,1,2
    python benchmarks/kitchen_study.py --methods all --seeds 0 --recipe cpu
    python benchmarks/kitchen_study.py --methods mimicplay --seeds 0 --dry-run   # print the commands

Every step is a real command (mimicplay-generate, lerobot-train, lerobot-eval), logged under
WORK_DIR/logs. A finished step is not redone; an interrupted training resumes from its last
checkpoint (`lerobot-train --resume=true`). `benchmarks/results/kitchen.json` (+ .md) is rewritten
after every finished cell.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

from tqdm import tqdm

from lerobot_mimicplay.evaluation import study
from lerobot_mimicplay.evaluation.results import StudyResults, git_commit, machine_description

REPO = Path(__file__).resolve().parents[1]


def run(step: study.Step, log_dir: Path, dry_run: bool) -> None:
    if step.marker.exists():
        return
    command = step.command
    if step.output_dir is not None and step.output_dir.exists():
        last = study.trained_model(step.output_dir) / "train_config.json"
        if step.resumable and last.exists():  # interrupted training: continue from the last checkpoint
            command = [study.script("lerobot-train"), f"--config_path={last}", "--resume=true"]
        elif not dry_run:
            # A training that died before its first checkpoint, or a half-run evaluation whose
            # episode log would otherwise get a second copy of its first episodes: nothing to keep.
            shutil.rmtree(step.output_dir)
    if dry_run:
        print(" ".join(command))
        return
    log_dir.mkdir(parents=True, exist_ok=True)
    log = study.step_log(step, log_dir)
    with open(log, "a") as handle:
        result = subprocess.run(command, stdout=handle, stderr=subprocess.STDOUT, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    if result.returncode != 0:
        raise SystemExit(f"step '{step.name}' failed (exit {result.returncode}); see {log}")
    step.marker.parent.mkdir(parents=True, exist_ok=True)
    step.marker.write_text("ok\n")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--methods", default="mimicplay", help=f"comma list or 'all' ({', '.join(study.METHODS)})")
    parser.add_argument("--seeds", default="0", help="training seeds, comma list")
    parser.add_argument("--recipe", default="cpu", choices=("cpu", "paper"))
    parser.add_argument("--work-dir", type=Path, default=REPO / "outputs" / "study")
    parser.add_argument("--results", type=Path, default=REPO / "benchmarks" / "results" / "kitchen.json")
    parser.add_argument("--demos-per-task", type=int, default=20)
    parser.add_argument("--human-play-minutes", type=float, default=10.0)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    args = parser.parse_args(argv)

    methods = study.parse_methods(args.methods)
    seeds = [int(s) for s in args.seeds.split(",")]
    settings = study.StudySettings(
        work_dir=args.work_dir, recipe=args.recipe, demos_per_task=args.demos_per_task,
        human_play_minutes=args.human_play_minutes, eval_episodes=args.eval_episodes,
        configs_dir=REPO / "configs" / "policy",
    )
    log_dir = settings.work_dir / "logs"
    needed = study.datasets_needed(methods)
    for step in tqdm(study.data_steps(settings, None, needed), desc="datasets", disable=args.dry_run):
        run(step, log_dir, args.dry_run)
    extra = 0
    if not args.dry_run:
        human_s, _ = study.dataset_seconds(settings.data("human_play"))
        robot_s, robot_episodes = study.dataset_seconds(settings.data("robot_demos"))
        extra = study.fair_extra_demos_per_task(human_s, robot_s / robot_episodes, len(study.TRAINED_TASKS))
    if "robot_demos_fair" in needed:
        run(study.data_steps(settings, extra)[-1], log_dir, args.dry_run)

    results = StudyResults(args.results)
    meta = {
        "recipe": args.recipe, "git_commit": git_commit(REPO), "machine": machine_description(),
        "demos_per_task": args.demos_per_task, "fair_extra_demos_per_task": extra,
        "human_play_minutes": args.human_play_minutes, "eval_episodes_per_task_per_seed": args.eval_episodes,
    }
    cells = [(m, s) for m in methods for s in seeds]
    for method, seed in tqdm(cells, desc="cells", disable=args.dry_run):
        if results.has(method.key, seed):
            continue
        steps = study.cell_steps(settings, method, seed)
        for step in steps:
            run(step, log_dir, args.dry_run)
        if args.dry_run:
            continue
        results.add(method.key, seed, study.cell_outcomes(steps))
        results.write(meta, tuple(study.METHODS))
        print(f"{method.key} seed {seed}: written to {args.results}", file=sys.stderr)


if __name__ == "__main__":
    main()
