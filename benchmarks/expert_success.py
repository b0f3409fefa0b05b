"""Success of the scripted expert per task over seeded episodes (physics only, no rendering).

    python benchmarks/expert_success.py --seeds 100            # all tasks, seeds 0..99
    python benchmarks/expert_success.py --tasks task_1 --seeds 10 --workers 2
    python benchmarks/expert_success.py --tasks task_1,task_2,task_3 --seeds 20 --recovery-pushes-hz 0.5

Prints, per task, the paper's two metrics for the expert: Subgoal (first subgoal done) and Long
horizon (all subgoals in order), plus mean episode length and which subgoal the failures stopped at.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from collections import Counter

from lerobot_mimicplay.envs.tasks import TASK_NAMES, get_task, parse_task_list


def _run(job: tuple[str, int, int, float]) -> dict:
    from lerobot_mimicplay.datagen.expert import ExpertConfig, run_expert_episode
    from lerobot_mimicplay.envs.kitchen_env import MimicPlayKitchenEnv

    task, seed, episode_length, pushes_hz = job
    env = _ENVS.get(task)
    if env is None:
        env = _ENVS[task] = MimicPlayKitchenEnv(task, obs_type="agent_pos", episode_length=episode_length)
    result = run_expert_episode(env, seed=seed, config=ExpertConfig(perturbation_rate_hz=pushes_hz))
    result.pop("final_observation")
    result.pop("final_info")
    return result


_ENVS: dict = {}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default=",".join(TASK_NAMES), help="comma-separated task names (default: all)")
    parser.add_argument("--seeds", type=int, default=100, help="episodes per task (seeds start..start+N-1)")
    parser.add_argument("--start-seed", type=int, default=0)
    parser.add_argument("--episode-length", type=int, default=1200, help="step limit per episode (20 Hz)")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--recovery-pushes-hz", type=float, default=0.0,
                        help="the expert's recovery pushes (datagen/expert.py), as in robot-demo generation")
    args = parser.parse_args(argv)
    tasks = parse_task_list(args.tasks)
    jobs = [(task, args.start_seed + i, args.episode_length, args.recovery_pushes_hz)
            for task in tasks for i in range(args.seeds)]

    started = time.perf_counter()
    if args.workers > 1:
        with mp.get_context("forkserver").Pool(args.workers) as pool:
            results = pool.map(_run, jobs, chunksize=4)
    else:
        results = [_run(job) for job in jobs]
    elapsed = time.perf_counter() - started

    print(f"Scripted expert, {args.seeds} seeds per task (from {args.start_seed}), limit {args.episode_length} steps, "
          f"recovery pushes {args.recovery_pushes_hz} Hz")
    print(f"{'task':15s} {'subgoal':>8s} {'long-horizon':>13s} {'mean steps':>11s}  failures stopped at")
    for task in tasks:
        rows = [r for r in results if r["task"] == task]
        first = sum(r["subgoal_success"] for r in rows) / len(rows)
        full = sum(r["is_success"] for r in rows) / len(rows)
        steps = sum(r["num_steps"] for r in rows if r["is_success"]) / max(1, sum(r["is_success"] for r in rows))
        spec = get_task(task)
        stopped = Counter(spec.subgoals[len(r["completed_subgoals"])] for r in rows if not r["is_success"])
        failures = ", ".join(f"{name} x{count}" for name, count in stopped.most_common()) or "-"
        print(f"{task:15s} {first:8.0%} {full:13.0%} {steps:11.0f}  {failures}")
    print(f"{len(jobs)} episodes in {elapsed:.0f} s ({args.workers} worker(s))")
    return 0


if __name__ == "__main__":
    sys.exit(main())
