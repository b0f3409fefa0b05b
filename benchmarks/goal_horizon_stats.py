"""How far ahead do a recipe's training goals look in a dataset's demos, against the prompt at test time?

Stage 2 (and the "0% human" planner) trains with the goal frame H ~ U[goal_horizon_min, max]
frames after the current one, clamped to the episode's last frame; at test time the goal is
`prompt_goal_gap` frames ahead of the prompt's progress. The paper's range, 200-600 frames, is
5-30% of its 2000-4000-step tasks. In demos much shorter than that most training goals are the
demo's last frame, a goal the prompt never shows before its end. This prints, per task, from the
generator's episode records (meta/mimicplay.json: `frames`, `completed_at_frame`):

- the mean demo length, the frame at which the first subgoal is done, the frames per subgoal;
- the fraction of training (frame, H) pairs whose goal is clamped to the last frame, and the mean
  goal distance after clamping, over all frames and over the first `--first-frames` of each demo;
- how many subgoals ahead the test-time gap points from the episode start.

    python benchmarks/goal_horizon_stats.py --dataset DATA/robot_demos --horizon 200 600 --gap 200
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections import defaultdict
from pathlib import Path


def goal_distances(frames: int, start: int, stop: int, h_min: int, h_max: int) -> list[tuple[int, bool]]:
    """(goal distance after clamping, clamped?) for every frame in [start, stop) and every H in the range."""
    last = frames - 1
    return [
        (min(index + h, last) - index, index + h >= last)
        for index in range(start, min(stop, frames))
        for h in range(h_min, h_max + 1)
    ]


def subgoals_done_by(frame: int, completed_at: list[int]) -> int:
    return sum(1 for done in completed_at if done <= frame)


def horizon_stats(episodes: list[dict], h_min: int, h_max: int, gap: int, first_frames: int) -> dict[str, dict]:
    """Per task name: the figures the module docstring lists. Every record needs `frames` and a
    non-empty `completed_at_frame` (the generator writes both for every kept demo); a goal landing
    on the last frame counts as clamped, since it is the finished task either way."""
    by_task: dict[str, list[dict]] = defaultdict(list)
    for record in episodes:
        by_task[record["task_name"]].append(record)
    out = {}
    for task, records in sorted(by_task.items()):
        every = [pair for r in records for pair in goal_distances(r["frames"], 0, r["frames"], h_min, h_max)]
        early = [pair for r in records for pair in goal_distances(r["frames"], 0, first_frames, h_min, h_max)]
        per_subgoal = [(r["completed_at_frame"][-1] + 1) / len(r["completed_at_frame"]) for r in records]
        out[task] = {
            "episodes": len(records),
            "mean_frames": statistics.mean(r["frames"] for r in records),
            "first_subgoal_done_at_frame": statistics.mean(r["completed_at_frame"][0] for r in records),
            "frames_per_subgoal": statistics.mean(per_subgoal),
            "clamped_fraction": sum(c for _, c in every) / len(every),
            "mean_goal_distance": statistics.mean(d for d, _ in every),
            f"clamped_fraction_first_{first_frames}": sum(c for _, c in early) / len(early),
            f"mean_goal_distance_first_{first_frames}": statistics.mean(d for d, _ in early),
            "subgoals_done_at_test_gap_from_start": statistics.mean(
                subgoals_done_by(min(gap, r["frames"] - 1), r["completed_at_frame"]) for r in records
            ),
        }
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", type=Path, required=True, help="a dataset made by mimicplay-generate robot-demos")
    parser.add_argument("--horizon", type=int, nargs=2, default=(200, 600), metavar=("MIN", "MAX"))
    parser.add_argument("--gap", type=int, default=200, help="the test-time prompt_goal_gap, in the same frames")
    parser.add_argument("--first-frames", type=int, default=40)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)
    h_min, h_max = args.horizon
    if not 1 <= h_min <= h_max:
        parser.error(f"--horizon needs 1 <= MIN <= MAX, got {h_min} {h_max}")
    if args.first_frames < 1:
        parser.error(f"--first-frames must be >= 1, got {args.first_frames}")
    meta = args.dataset / "meta" / "mimicplay.json"
    if not meta.exists():
        parser.error(f"{meta} not found: --dataset must be a folder made by `mimicplay-generate robot-demos`")
    episodes = [r for r in json.loads(meta.read_text()).get("episodes") or [] if r.get("completed_at_frame")]
    if not episodes:
        parser.error(f"{meta} has no episode records with completed subgoals (`completed_at_frame`)")
    stats = horizon_stats(episodes, h_min, h_max, args.gap, args.first_frames)
    print(f"goal horizon U[{h_min}, {h_max}] frames, clamped to the episode end; test-time gap {args.gap}")
    for task, s in stats.items():
        print(f"  {task}: {s['episodes']} demos of {s['mean_frames']:.0f} frames, first subgoal done at "
              f"{s['first_subgoal_done_at_frame']:.0f}, {s['frames_per_subgoal']:.0f} frames per subgoal; goal clamped "
              f"to the last frame {100 * s['clamped_fraction']:.0f}% (first {args.first_frames} frames: "
              f"{100 * s[f'clamped_fraction_first_{args.first_frames}']:.0f}%), mean distance "
              f"{s['mean_goal_distance']:.0f} (first {args.first_frames}: {s[f'mean_goal_distance_first_{args.first_frames}']:.0f}); the gap from the start is {s['subgoals_done_at_test_gap_from_start']:.1f} "
              "subgoals in")
    result = {"dataset": str(args.dataset), "horizon": [h_min, h_max], "gap": args.gap, "tasks": stats}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
