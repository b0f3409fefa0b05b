"""How do two versions of the same robot demos differ? Episode by episode, for the same jobs.

The robot-demo generator makes each episode from (seed, task, index) alone, so two generator
versions run with the same settings make the same jobs; where the expert's env changed (generator
version 2 re-solves the arm's IK position first at joint limits), the episodes part from some frame
on, or the expert needed another attempt (seed). Per task this prints how many jobs kept their
seed, the first frame where their actions part (max |difference| over the 7 dimensions above
`--tolerance`), the episodes' lengths and subgoal frames, and the share of *stalled* frames: the
action commands at least `--stall-command` of the largest TCP step (`ControlLimits.max_translation_m`)
and the effector moves less than `--stall-ratio` of what was commanded. A stalled frame is one where
the arm's recent motion tells little about the commanded one: what a controller then has to read
from elsewhere (its goal).

    python benchmarks/demo_version_diff.py --a DATA_V1/robot_demos --b DATA_V2/robot_demos --labels v1,v2 --json out.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lerobot_mimicplay.constants import DATA_KIND_ROBOT_DEMOS, OBS_EFFECTOR_POSITION, ROBOT_ACTION
from lerobot_mimicplay.datagen.dataset_io import frame_table, load_mimicplay_meta
from lerobot_mimicplay.envs.controller import ControlLimits


def load_episodes(root: Path) -> tuple[dict[str, dict], dict[int, dict[str, np.ndarray]]]:
    """Episode records by job name (meta/mimicplay.json) and per-episode actions and effector positions."""
    records = {e["job"]: e for e in load_mimicplay_meta(root, kind=DATA_KIND_ROBOT_DEMOS)["episodes"]}
    frames = frame_table(root).sort_values(["episode_index", "frame_index"])
    series = {}
    for episode, group in frames.groupby("episode_index"):
        series[int(episode)] = {
            "action": np.stack(group[ROBOT_ACTION].to_numpy()).astype(np.float64),
            "effector": np.stack(group[OBS_EFFECTOR_POSITION].to_numpy()).astype(np.float64),
        }
    return records, series


def stalled_share(action: np.ndarray, effector: np.ndarray, command: float, ratio: float) -> float:
    """Share of the frames that command a TCP step of at least `command` x the largest and move the
    effector less than `ratio` x that command by the next frame (the last frame has no next)."""
    step_m = ControlLimits().max_translation_m
    commanded = np.linalg.norm(action[:-1, :3], axis=1) * step_m
    moved = np.linalg.norm(np.diff(effector, axis=0), axis=1)
    asks = commanded >= command * step_m
    return float((asks & (moved < ratio * commanded)).sum() / max(len(commanded), 1))


def first_difference(a: np.ndarray, b: np.ndarray, tolerance: float) -> int | None:
    """The first frame where the two action series differ (None: equal over the shorter one)."""
    n = min(len(a), len(b))
    differs = np.abs(a[:n] - b[:n]).max(axis=1) > tolerance
    return int(np.argmax(differs)) if differs.any() else None


def compare(a_root: Path, b_root: Path, tolerance: float, command: float, ratio: float) -> dict:
    a_records, a_series = load_episodes(a_root)
    b_records, b_series = load_episodes(b_root)
    shared = sorted(set(a_records) & set(b_records))
    if not shared:
        raise ValueError(f"{a_root} and {b_root} share no jobs (meta/mimicplay.json 'job'): not two versions of the same demos")
    per_task: dict[str, dict[str, list]] = {}
    for job in shared:
        ra, rb = a_records[job], b_records[job]
        sa, sb = a_series[ra["episode_index"]], b_series[rb["episode_index"]]
        row = per_task.setdefault(ra["task_name"], {k: [] for k in (
            "same_seed", "first_difference", "frames_a", "frames_b", "subgoal_frames_a", "subgoal_frames_b",
            "stalled_a", "stalled_b")})
        same = ra["seed"] == rb["seed"]
        row["same_seed"].append(same)
        if same:
            row["first_difference"].append(first_difference(sa["action"], sb["action"], tolerance))
        row["frames_a"].append(ra["frames"])
        row["frames_b"].append(rb["frames"])
        row["subgoal_frames_a"].append(ra["completed_at_frame"])
        row["subgoal_frames_b"].append(rb["completed_at_frame"])
        row["stalled_a"].append(stalled_share(sa["action"], sa["effector"], command, ratio))
        row["stalled_b"].append(stalled_share(sb["action"], sb["effector"], command, ratio))
    summary = {}
    for task, row in per_task.items():
        parted = [f for f in row["first_difference"] if f is not None]
        summary[task] = {
            "jobs": len(row["same_seed"]),
            "same_seed": int(sum(row["same_seed"])),
            "same_seed_identical": sum(f is None for f in row["first_difference"]),
            "first_difference_median": float(np.median(parted)) if parted else None,
            "first_difference_min": int(min(parted)) if parted else None,
            "frames_mean": [float(np.mean(row["frames_a"])), float(np.mean(row["frames_b"]))],
            "first_subgoal_frame_mean": [float(np.mean([s[0] for s in row[k]])) for k in ("subgoal_frames_a", "subgoal_frames_b")],
            "stalled_share_mean": [float(np.mean(row["stalled_a"])), float(np.mean(row["stalled_b"]))],
        }
    return {"per_task": summary, "per_job": per_task}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--a", type=Path, required=True, help="robot-demo dataset folder, first version")
    parser.add_argument("--b", type=Path, required=True, help="the same demos of the second version")
    parser.add_argument("--labels", default="a,b", help="names of the two, comma-separated")
    parser.add_argument("--tolerance", type=float, default=1e-6, help="action difference that counts as parting")
    parser.add_argument("--stall-command", type=float, default=0.25,
                        help="a stalled frame commands at least this share of the largest TCP step")
    parser.add_argument("--stall-ratio", type=float, default=0.2,
                        help="... and the effector moves less than this share of the command")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    labels = args.labels.split(",")
    if len(labels) != 2:
        parser.error(f"--labels needs two names, got {args.labels!r}")
    result = compare(args.a, args.b, args.tolerance, args.stall_command, args.stall_ratio)
    result.update(a=str(args.a), b=str(args.b), labels=labels, tolerance=args.tolerance,
                  stall_command=args.stall_command, stall_ratio=args.stall_ratio)
    a, b = labels
    print(f"{'task':<10} {'jobs':>4} {'same seed':>9} {'identical':>9} {'parts at (median, min)':>22} "
          f"{'frames ' + a + '/' + b:>16} {'1st subgoal ' + a + '/' + b:>20} {'stalled ' + a + '/' + b:>16}")
    for task, s in result["per_task"].items():
        parts = "-" if s["first_difference_median"] is None else f"{s['first_difference_median']:.0f}, {s['first_difference_min']}"
        print(f"{task:<10} {s['jobs']:>4} {s['same_seed']:>9} {s['same_seed_identical']:>9} {parts:>22} "
              f"{s['frames_mean'][0]:>8.0f}/{s['frames_mean'][1]:<7.0f} {s['first_subgoal_frame_mean'][0]:>10.0f}/"
              f"{s['first_subgoal_frame_mean'][1]:<9.0f} {100 * s['stalled_share_mean'][0]:>7.1f}/"
              f"{100 * s['stalled_share_mean'][1]:.1f} %")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
