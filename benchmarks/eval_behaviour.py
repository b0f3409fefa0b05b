"""Which subgoal did each evaluation episode achieve first? Per task, from the env's episode logs.

Reads `WORK_DIR/eval/METHOD/seed_S/TASK/episodes/*.jsonl` (what `kitchen_study.py` evaluates into)
and prints a markdown table: per task, how many episodes achieved each kitchen subgoal first (of
any task) or nothing. A policy that follows its prompt achieves the task's own first subgoal first;
one that ignores it goes for the same object whatever the task. Episodes logged before the env
recorded `achieved_any` are counted as "not recorded".

    python benchmarks/eval_behaviour.py --work-dir /work/study --method mimicplay --seed 0 [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lerobot_mimicplay.evaluation.behaviour import behaviour_table, summarise
from lerobot_mimicplay.evaluation.study import read_episode_records


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work-dir", type=Path, required=True)
    parser.add_argument("--method", default="mimicplay")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="also write the counts here")
    args = parser.parse_args(argv)

    cell = args.work_dir / "eval" / args.method / f"seed_{args.seed}"
    task_dirs = sorted(p for p in cell.glob("*/episodes") if p.is_dir())
    if not task_dirs:
        raise SystemExit(
            f"No evaluated task under {cell}: run `python benchmarks/kitchen_study.py --methods {args.method} "
            f"--seeds {args.seed} --work-dir {args.work_dir}` first, or check --method/--seed."
        )
    records = [record for folder in task_dirs for record in read_episode_records(folder)]
    tasks = summarise(records)
    print(f"{args.method}, seed {args.seed} ({cell}):\n")
    print(behaviour_table(tasks))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        payload = {
            "method": args.method, "seed": args.seed,
            "tasks": {
                name: {"episodes": t.episodes, "unrecorded": t.unrecorded, "first": dict(t.first),
                       "achieved": dict(t.achieved), "first_is_the_tasks": t.first_is_the_tasks}
                for name, t in tasks.items()
            },
        }
        args.json.write_text(json.dumps(payload, indent=2) + "\n")
        print(f"\nwritten to {args.json}")


if __name__ == "__main__":
    main()
