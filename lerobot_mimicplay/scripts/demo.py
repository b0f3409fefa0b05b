"""`make demo`: MimicPlay end to end on a small embedded default, on a CPU.

Stages (each a real command a user could type; the demo only chains them):
  1. robot demos      `mimicplay-generate robot-demos`
  2. human play       `mimicplay-generate human-play`
  3. video prompts    `mimicplay-generate prompts`
  4. stage 1          `lerobot-train --policy.type=mimicplay_planner`
  5. stage 2          `lerobot-train --policy.type=mimicplay`
  6. evaluation       `lerobot-eval --env.type=mimicplay_kitchen`
A stage runs when the parts it needs are installed and the stages before it produced their output;
otherwise it is reported as "not available yet" and the demo goes on with what exists. Outputs go to
`demo_output/` (a finished stage is not redone on a second run). At the end it prints the success
rate and where the report and the rollout video are.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

TASKS = "task_1,task_2,task_3"


@dataclass
class DemoSettings:
    """The embedded default, sized to finish within ~20 minutes on 2 CPU cores.

    Frames are stored as PNG, not video: both stages read goal frames at random positions, and
    without FFmpeg libraries for torchcodec LeRobot decodes video with PyAV, whose seeking made
    planner steps ~10x slower on this CPU.
    """

    out: Path
    demos_per_task: int = 2
    workers: int = 2
    human_play_minutes: float = 1.0
    image_size: int = 64
    planner_steps: int = 60
    controller_steps: int = 60
    batch_size: int = 8
    eval_episodes: int = 1
    episode_length: int = 1000  # 50 s; the expert needs 450-810 steps for task_1..3 (docs/kitchen.md)
    seed: int = 0

    @property
    def robot_root(self) -> Path:
        return self.out / "data" / "robot_demos"

    @property
    def human_root(self) -> Path:
        return self.out / "data" / "human_play"

    @property
    def prompts_root(self) -> Path:
        return self.out / "data" / "prompts"

    @property
    def planner_dir(self) -> Path:
        return self.out / "train" / "planner"

    @property
    def controller_dir(self) -> Path:
        return self.out / "train" / "controller"

    @property
    def eval_dir(self) -> Path:
        return self.out / "eval"


@dataclass
class Stage:
    name: str
    required_modules: tuple[str, ...]
    output: Callable[[DemoSettings], Path]
    command: Callable[[DemoSettings], list[str]]
    needs: tuple[str, ...] = ()
    generate_subcommand: str | None = None  # a `mimicplay-generate` subcommand the stage calls
    environment: dict[str, str] = field(default_factory=dict)  # defaults for the command's env vars
    status: str = "pending"
    seconds: float = 0.0
    detail: str = ""


def _script(name: str) -> str:
    """A console script installed beside this interpreter (the venv's bin/)."""
    path = Path(sys.executable).parent / name
    return str(path) if path.exists() else name


def _trained_model(run_dir: Path) -> Path:
    return run_dir / "checkpoints" / "last" / "pretrained_model"


def _generate_subcommand_exists(subcommand: str) -> bool:
    if importlib.util.find_spec("lerobot_mimicplay.scripts.generate") is None:
        return False
    result = subprocess.run([_script("mimicplay-generate"), "--help"], capture_output=True, text=True)
    return result.returncode == 0 and subcommand in result.stdout


def build_stages() -> list[Stage]:
    train_common = ["--policy.push_to_hub=false", "--policy.device=cpu", "--num_workers=0", "--wandb.enable=false"]
    return [
        Stage(
            "robot demos",
            ("lerobot_mimicplay.envs.factory",),
            lambda s: s.robot_root / "meta" / "info.json",
            lambda s: [
                _script("mimicplay-generate"), "robot-demos", "--root", str(s.robot_root), "--tasks", TASKS,
                "--episodes-per-task", str(s.demos_per_task), "--seed", str(s.seed), "--image-size", str(s.image_size),
                "--workers", str(s.workers), "--no-videos",
            ],
            generate_subcommand="robot-demos",
        ),
        Stage(
            "human play",
            ("lerobot_mimicplay.datagen.human_play",),
            lambda s: s.human_root / "meta" / "info.json",
            lambda s: [
                _script("mimicplay-generate"), "human-play", "--root", str(s.human_root),
                "--minutes", str(s.human_play_minutes), "--seed", str(s.seed), "--image-size", str(s.image_size),
                "--images",
            ],
            generate_subcommand="human-play",
        ),
        Stage(
            "video prompts",
            ("lerobot_mimicplay.datagen.prompts",),
            lambda s: s.prompts_root / "robot" / "meta" / "info.json",
            lambda s: [
                _script("mimicplay-generate"), "prompts", "--root", str(s.prompts_root), "--tasks", TASKS,
                "--seed", str(s.seed + 1000), "--image-size", str(s.image_size), "--images",
            ],
            generate_subcommand="prompts",
        ),
        Stage(
            "stage 1: latent planner",
            ("lerobot_mimicplay.policies.mimicplay_planner.modeling_mimicplay_planner",),
            lambda s: _trained_model(s.planner_dir) / "model.safetensors",
            lambda s: [
                _script("lerobot-train"), "--policy.type=mimicplay_planner", "--dataset.repo_id=local/human_play",
                f"--dataset.root={s.human_root}", f"--policy.kl_robot_dataset_root={s.robot_root}",
                f"--steps={s.planner_steps}", f"--batch_size={s.batch_size}", f"--save_freq={s.planner_steps}",
                f"--output_dir={s.planner_dir}", "--log_freq=25", f"--seed={s.seed}", *train_common,
            ],
            needs=("robot demos", "human play"),
        ),
        Stage(
            "stage 2: plan-guided controller",
            ("lerobot_mimicplay.policies.mimicplay.modeling_mimicplay",),
            lambda s: _trained_model(s.controller_dir) / "model.safetensors",
            lambda s: [
                _script("lerobot-train"), "--policy.type=mimicplay", "--dataset.repo_id=local/robot_demos",
                f"--dataset.root={s.robot_root}", f"--policy.planner_path={_trained_model(s.planner_dir)}",
                f"--policy.prompt_dataset_root={s.prompts_root / 'robot'}",
                f"--steps={s.controller_steps}", f"--batch_size={s.batch_size}", f"--save_freq={s.controller_steps}",
                f"--output_dir={s.controller_dir}", "--log_freq=25", f"--seed={s.seed}", *train_common,
            ],
            needs=("stage 1: latent planner", "video prompts"),
        ),
        Stage(
            "evaluation",
            ("lerobot_mimicplay.envs.factory", "lerobot_mimicplay.policies.mimicplay.modeling_mimicplay"),
            lambda s: s.eval_dir / "eval_info.json",
            lambda s: [
                _script("lerobot-eval"), f"--policy.path={_trained_model(s.controller_dir)}",
                "--env.type=mimicplay_kitchen", f"--env.task={TASKS}", f"--env.episode_length={s.episode_length}",
                f"--env.observation_height={s.image_size}", f"--env.observation_width={s.image_size}",
                f"--eval.n_episodes={s.eval_episodes}", "--eval.batch_size=1", "--policy.device=cpu",
                f"--output_dir={s.eval_dir}", f"--seed={s.seed + 10_000}",
            ],
            needs=("stage 2: plan-guided controller",),
            # One env in the policy's process: torch's OpenMP threads spin after each operator and
            # slow MuJoCo's software renderer; passive waiting took an env-step from 127.6 to
            # 86.8 ms here (benchmarks/bench_eval.py, docs/benchmark.md "Compute budget").
            environment={"OMP_WAIT_POLICY": "PASSIVE"},
        ),
    ]


def _module_exists(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:  # a parent package is missing
        return False


def _available(stage: Stage) -> bool:
    if not all(_module_exists(module) for module in stage.required_modules):
        return False
    return stage.generate_subcommand is None or _generate_subcommand_exists(stage.generate_subcommand)


def run_stage(stage: Stage, settings: DemoSettings, done: dict[str, bool], log_dir: Path) -> None:
    missing = [need for need in stage.needs if not done.get(need)]
    if missing:
        stage.status, stage.detail = "skipped", f"needs: {', '.join(missing)}"
        return
    if not _available(stage):
        stage.status, stage.detail = "not available yet", "its code has not landed in this version"
        return
    output = stage.output(settings)
    if output.exists():
        stage.status, stage.detail = "done (kept from an earlier run)", str(output)
        done[stage.name] = True
        return
    log_file = log_dir / (stage.name.split(":")[0].replace(" ", "_") + ".log")
    command = stage.command(settings)
    print(f"\n==> {stage.name}\n    {' '.join(command)}\n    log: {log_file}", flush=True)
    start = time.perf_counter()
    with open(log_file, "w") as log:
        result = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT, env={**stage.environment, **os.environ, "HF_HUB_OFFLINE": "1"})
    stage.seconds = time.perf_counter() - start
    if result.returncode != 0 or not output.exists():
        stage.status, stage.detail = "FAILED", f"exit {result.returncode}, see {log_file}"
        return
    stage.status, stage.detail = "done", str(output)
    done[stage.name] = True


def summarize(stages: list[Stage], settings: DemoSettings) -> dict:
    report: dict = {"stages": [{"name": s.name, "status": s.status, "seconds": round(s.seconds, 1), "detail": s.detail} for s in stages]}
    eval_info = settings.eval_dir / "eval_info.json"
    if eval_info.exists():
        info = json.loads(eval_info.read_text())
        overall = info.get("overall", {})
        report["success_rate"] = overall.get("pc_success")
        # lerobot-eval lists tasks by index within the env group, in the order of --env.task.
        names = TASKS.split(",")
        report["per_task"] = {
            names[entry["task_id"]] if entry["task_id"] < len(names) else str(entry["task_id"]):
                100.0 * sum(entry["metrics"]["successes"]) / max(1, len(entry["metrics"]["successes"]))
            for entry in info.get("per_task", [])
        }
        videos = overall.get("video_paths") or []
        report["video"] = videos[0] if videos else None
    return report


def write_report(report: dict, settings: DemoSettings) -> Path:
    path = settings.out / "report.md"
    lines = ["# MimicPlay demo report", "", "| stage | status | seconds | detail |", "|---|---|---|---|"]
    lines += [f"| {s['name']} | {s['status']} | {s['seconds']} | {s['detail']} |" for s in report["stages"]]
    if "success_rate" in report:
        lines += ["", f"Long-horizon success rate (all tasks): {report['success_rate']:.1f}%", ""]
        lines += [f"- {task}: {rate:.1f}%" for task, rate in report["per_task"].items()]
        lines += ["", f"Rollout video: {report['video']}"]
    path.write_text("\n".join(lines) + "\n")
    (settings.out / "report.json").write_text(json.dumps(report, indent=2))
    return path


def parse_args(argv: list[str] | None = None) -> DemoSettings:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("demo_output"))
    parser.add_argument("--fresh", action="store_true", help="delete the output folder first")
    args = parser.parse_args(argv)
    if args.fresh and args.out.exists():
        shutil.rmtree(args.out)
    return DemoSettings(out=args.out)


def main(argv: list[str] | None = None) -> None:
    from lerobot_mimicplay.rendering import configure_headless_gl

    settings = parse_args(argv)
    configure_headless_gl()  # once here, so every child process inherits the choice
    log_dir = settings.out / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    stages = build_stages()
    done: dict[str, bool] = {}
    start = time.perf_counter()
    for stage in stages:
        run_stage(stage, settings, done, log_dir)
        print(f"[{stage.status}] {stage.name}" + (f" ({stage.seconds:.0f} s)" if stage.seconds else "") + f" - {stage.detail}", flush=True)
    report = summarize(stages, settings)
    report_path = write_report(report, settings)
    print(f"\nDemo finished in {time.perf_counter() - start:.0f} s.")
    if report.get("success_rate") is not None:
        print(f"Success rate (long horizon, {TASKS}): {report['success_rate']:.1f}%")
        print(f"Rollout video: {report['video']}")
    else:
        print("Success rate: not measured (the evaluation stage did not run; see the stage list above).")
    print(f"Report: {report_path}")
    if any(stage.status == "FAILED" for stage in stages):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
