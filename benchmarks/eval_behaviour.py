"""What did each evaluation episode do? Per task, from the env's episode logs: the paper's two
metrics and which subgoal each episode achieved first.

Reads `TASK/episodes/*.jsonl` folders (what `lerobot-eval --env.episode_log_dir` writes; the study
evaluates into `WORK_DIR/eval/METHOD/seed_S/TASK`) and prints a markdown table per evaluation: per
task, Subgoal and Long-horizon successes and how many episodes achieved each kitchen subgoal first
(of any task) or nothing. A policy that follows its prompt achieves the task's own first subgoal
first; one that ignores it goes for the same object whatever the task. Episodes logged before the
env recorded `achieved_any` are counted as "not recorded".

    python benchmarks/eval_behaviour.py --work-dir /work/study --method mimicplay --seed 0 [--json OUT.json]
    # side by side, on the same env seeds (e.g. a diagnostic run of 10 against the cell's first 10):
    python benchmarks/eval_behaviour.py --eval published=/work/study/eval/mimicplay/seed_0 \\
        --eval pushes=/work/study/diagnostics/eval/pushes_mode --env-seeds 100000-100009 --json OUT.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lerobot_mimicplay.evaluation.behaviour import behaviour_table, summarise
from lerobot_mimicplay.evaluation.study import read_episode_records


def parse_seed_range(text: str) -> range:
    """"100000-100009" (inclusive) or a single seed -> a range of env seeds."""
    low, _, high = text.partition("-")
    try:
        first, last = int(low), int(high or low)
    except ValueError:
        raise SystemExit(f"--env-seeds takes LOW-HIGH or one seed, e.g. 100000-100009; got '{text}'.") from None
    if last < first:
        raise SystemExit(f"--env-seeds {text}: the range is empty (HIGH < LOW).")
    return range(first, last + 1)


def evaluation_records(folder: Path, seeds: range | None) -> list[dict]:
    """Every episode record under `folder`/TASK/episodes, those of `seeds` only if given."""
    task_dirs = sorted(p for p in folder.glob("*/episodes") if p.is_dir())
    if not task_dirs:
        raise SystemExit(f"No evaluated task under {folder}: expected TASK/episodes/*.jsonl folders in it.")
    records = [record for task_dir in task_dirs for record in read_episode_records(task_dir)]
    if seeds is not None:
        unseeded = [r["task"] for r in records if "seed" not in r]
        if unseeded:
            raise SystemExit(f"{folder}: {len(unseeded)} episode records carry no env seed; drop --env-seeds.")
        records = [r for r in records if r["seed"] in seeds]
    return records


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work-dir", type=Path, help="the study's work dir (with --method and --seed)")
    parser.add_argument("--method", default="mimicplay")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval", action="append", default=[], metavar="NAME=DIR",
                        help="an evaluation folder holding TASK/episodes; repeat to compare")
    parser.add_argument("--env-seeds", help="only episodes of these env seeds, LOW-HIGH inclusive")
    parser.add_argument("--json", type=Path, help="also write the counts (and the episode records) here")
    args = parser.parse_args(argv)

    evaluations: dict[str, Path] = {}
    for spec in args.eval:
        name, sep, folder = spec.partition("=")
        if not sep or not name or not folder:
            raise SystemExit(f"--eval takes NAME=DIR, got '{spec}'.")
        evaluations[name] = Path(folder)
    if args.work_dir is not None:
        cell = args.work_dir / "eval" / args.method / f"seed_{args.seed}"
        if not any(cell.glob("*/episodes")):
            raise SystemExit(
                f"No evaluated task under {cell}: run `python benchmarks/kitchen_study.py --methods {args.method} "
                f"--seeds {args.seed} --work-dir {args.work_dir}` first, or check --method/--seed."
            )
        evaluations[f"{args.method}, seed {args.seed}"] = cell
    if not evaluations:
        raise SystemExit("Pass --work-dir (with --method/--seed) or at least one --eval NAME=DIR.")
    seeds = parse_seed_range(args.env_seeds) if args.env_seeds else None

    payload: dict = {"env_seeds": args.env_seeds, "evaluations": {}}
    for name, folder in evaluations.items():
        records = evaluation_records(folder, seeds)
        tasks = summarise(records)
        print(f"{name} ({folder}):\n")
        print(behaviour_table(tasks) + "\n")
        payload["evaluations"][name] = {
            "folder": str(folder),
            "tasks": {
                task: {"episodes": t.episodes, "subgoal_successes": t.subgoal_successes,
                       "long_horizon_successes": t.long_horizon_successes, "unrecorded": t.unrecorded,
                       "first": dict(t.first), "achieved": dict(t.achieved), "first_is_the_tasks": t.first_is_the_tasks}
                for task, t in tasks.items()
            },
            "records": records,
        }
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(payload, indent=1) + "\n")
        print(f"written to {args.json}")


if __name__ == "__main__":
    main()
