"""Evaluation throughput of `lerobot-eval` on the sim kitchen with a paper-size MimicPlay policy.

The kitchen study spends most of its time in evaluation (120 episodes of up to 1200 steps per
method and seed), so how `lerobot-eval` is run matters more than any other setting. This script
trains paper-size checkpoints for one step (speed does not depend on the weights), then runs the
real `lerobot-eval` CLI with several `--eval.batch_size` / `--eval.use_async_envs` settings on the
same episodes and prints env-steps per second of wall time, start-up excluded (a short run with the
same setting measures the start-up).

    python benchmarks/bench_eval.py                       # makes a robot prompt for the task first (~1 min)
    python benchmarks/bench_eval.py --prompts PROMPTS/robot --settings 1:sync 2:async --episode-length 200
    python benchmarks/bench_eval.py --checkpoint RUN/controller/checkpoints/last/pretrained_model \
        --settings 2:async 4:async 2:async:compile

`--prompts` is a prompt dataset made by `mimicplay-generate prompts` (its `robot/` or `human/` folder).
`--checkpoint` evaluates a trained controller (e.g. the study's) instead of the one-step ones, with
the prompt dataset its config names unless `--prompts` is given. A setting is
BATCH:sync|async[:ACCELERATION], the last part passed as `--policy.inference_acceleration`
(default: the checkpoint's own, "auto").
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the synthetic-dataset helper shared with the tests


def _script(name: str) -> str:
    return str(Path(sys.executable).parent / name)


def _run(command: list[str], cwd: Path) -> float:
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    start = time.perf_counter()
    result = subprocess.run(command, cwd=cwd, capture_output=True, text=True, env=env)
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(command[:2])} failed:\n{result.stderr[-3000:]}")
    return time.perf_counter() - start


def _checkpoints(work: Path, prompts: Path) -> Path:
    """One-step paper-size planner + controller trained with the cpu recipes on synthetic 84x84 data."""
    from policy_data import make_human_play, make_robot_demos

    spec = {"image_size": 84, "episodes": 3, "frames_per_episode": 80, "use_videos": False}
    robot = make_robot_demos(work / "robot_demos", **spec)
    human = make_human_play(work / "human_play", **spec)
    common = ["--steps=1", "--save_freq=1", "--batch_size=2", "--num_workers=0", "--policy.push_to_hub=false",
              "--wandb.enable=false", "--policy.goal_horizon_min=5", "--policy.goal_horizon_max=20"]
    _run([_script("lerobot-train"), f"--config_path={REPO / 'configs/policy/planner_cpu.json'}",
          f"--dataset.root={human}", "--dataset.repo_id=local/human_play", f"--output_dir={work / 'planner'}",
          f"--policy.kl_robot_dataset_root={robot}", *common], work)
    planner = work / "planner" / "checkpoints" / "last" / "pretrained_model"
    _run([_script("lerobot-train"), f"--config_path={REPO / 'configs/policy/controller_cpu.json'}",
          f"--dataset.root={robot}", "--dataset.repo_id=local/robot_demos", f"--output_dir={work / 'controller'}",
          f"--policy.planner_path={planner}", f"--policy.prompt_dataset_root={prompts}", *common], work)
    return work / "controller" / "checkpoints" / "last" / "pretrained_model"


def _eval(
    checkpoint: Path, work: Path, task: str, episodes: int, length: int, batch: int, use_async: bool,
    extra: list[str],
) -> float:
    out = work / f"eval_{batch}_{use_async}_{episodes}_{length}_{time.monotonic_ns()}"
    return _run([
        _script("lerobot-eval"), f"--policy.path={checkpoint}", "--env.type=mimicplay_kitchen", f"--env.task={task}",
        f"--env.episode_length={length}", "--env.observation_height=84", "--env.observation_width=84",
        f"--eval.n_episodes={episodes}", f"--eval.batch_size={batch}", f"--eval.use_async_envs={str(use_async).lower()}",
        "--policy.device=cpu", f"--output_dir={out}", "--seed=100000", *extra,
    ], work)


def parse_setting(setting: str) -> tuple[int, bool, str | None]:
    """'BATCH:sync|async[:ACCELERATION]' -> (batch, use_async, acceleration or None)."""
    parts = setting.split(":")
    if len(parts) not in (2, 3) or not parts[0].isdigit() or int(parts[0]) < 1 or parts[1] not in ("sync", "async"):
        raise SystemExit(f"setting '{setting}' is not BATCH:sync|async[:ACCELERATION], e.g. 2:async or 2:async:compile")
    return int(parts[0]), parts[1] == "async", parts[2] if len(parts) == 3 else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--prompts", type=Path, help="prompt dataset (PROMPTS/robot); default: one made for --task")
    parser.add_argument("--checkpoint", type=Path, help="a trained mimicplay controller's pretrained_model folder")
    parser.add_argument("--task", default="task_1")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--episode-length", type=int, default=200)
    parser.add_argument("--settings", nargs="+", default=["1:sync", "2:sync", "2:async"],
                        help="BATCH:sync|async[:ACCELERATION] settings to compare")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    if args.prompts is not None and not (args.prompts / "meta" / "info.json").is_file():
        raise SystemExit(f"--prompts {args.prompts} is not a LeRobotDataset: make one with `mimicplay-generate prompts`.")
    if args.checkpoint is not None and not (args.checkpoint / "config.json").is_file():
        raise SystemExit(f"--checkpoint {args.checkpoint} has no config.json: pass a checkpoint's pretrained_model folder.")
    settings = [(setting, *parse_setting(setting)) for setting in args.settings]
    for setting, batch, _, _ in settings:
        if args.episodes % batch:
            raise SystemExit(f"--episodes {args.episodes} is not a multiple of setting {setting}'s batch {batch}.")
    work = Path(tempfile.mkdtemp(prefix="bench_eval_"))
    try:
        prompts = args.prompts
        if args.checkpoint is not None:
            checkpoint = args.checkpoint.resolve()
            prompt_override = [] if prompts is None else [f"--policy.prompt_dataset_root={prompts.resolve()}"]
        else:
            if prompts is None:
                _run([_script("mimicplay-generate"), "prompts", "--root", str(work / "prompts"), "--tasks", args.task,
                      "--sources", "robot", "--image-size", "84"], work)
                prompts = work / "prompts" / "robot"
            checkpoint, prompt_override = _checkpoints(work, prompts.resolve()), []
        results = {"load_average_at_start": list(os.getloadavg()), "episodes": args.episodes,
                   "episode_length": args.episode_length, "task": args.task, "settings": {},
                   "checkpoint": str(checkpoint) if args.checkpoint is not None else "one-step paper-size"}
        for setting, batch, use_async, acceleration in settings:
            extra = prompt_override + ([] if acceleration is None else [f"--policy.inference_acceleration={acceleration}"])
            startup = _eval(checkpoint, work, args.task, batch, 2, batch, use_async, extra)  # one 2-step round
            total = _eval(checkpoint, work, args.task, args.episodes, args.episode_length, batch, use_async, extra)
            steps = args.episodes * args.episode_length
            rate = steps / max(total - startup, 1e-9)
            results["settings"][setting] = {"wall_s": total, "startup_s": startup, "env_steps_per_s": rate}
            mode = ("async" if use_async else "sync") + ("" if acceleration is None else f" {acceleration}")
            print(f"batch {batch} {mode:13s}: {total:6.1f} s for {steps} env-steps (start-up {startup:.1f} s) "
                  f"-> {rate:5.1f} env-steps/s, {1000 / rate:5.1f} ms per env-step", flush=True)
        results["load_average_at_end"] = list(os.getloadavg())
        print(f"load average at start {results['load_average_at_start']}, at end {results['load_average_at_end']}")
        if args.json:
            args.json.write_text(json.dumps(results, indent=2))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
