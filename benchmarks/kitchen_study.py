"""Run the kitchen study (docs/benchmark.md), or any part of it, resumably.

    python benchmarks/kitchen_study.py --methods mimicplay,mimicplay_0_human --seeds 0,1,2
    python benchmarks/kitchen_study.py --methods all --seeds 0 --recipe cpu
    python benchmarks/kitchen_study.py --methods mimicplay --seeds 0 --dry-run   # print the commands
    python benchmarks/kitchen_study.py --methods all --data-only   # only the datasets these methods need
    python benchmarks/kitchen_study.py --render-only   # kitchen.md, .png, README table again from kitchen.json

Every step is a real command (mimicplay-generate, lerobot-train, lerobot-eval), logged under
WORK_DIR/logs. A finished step is not redone; an interrupted training resumes from its last
checkpoint (`lerobot-train --resume=true`). `benchmarks/results/kitchen.json` (+ .md) is rewritten
after every finished cell, each cell with how its models were trained.

A finished training whose recipe (configs/policy/) changed since is not reused silently: the
runner stops and names the changed fields. `--retrain-stale` moves such a run, and everything of
its cell that came after it, to WORK_DIR/stale/TIME/ (nothing is deleted) and redoes them.

`--stop-after MINUTES` ends the run cleanly within a time budget (a session, a batch job's wall
time): the step running then is interrupted, its last checkpoint kept, and the runner exits with
code 3. The same command later resumes it. A cell can so be spread over several shorter runs. An
evaluation task, which starts again from scratch when stopped, is not begun when the budget left
is shorter than the longest of its cell's finished tasks on this machine took.
Ctrl-C (or `kill -INT` to the runner's process group) stops it the same way, with exit code 130.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

from tqdm import tqdm

from lerobot_mimicplay.datagen import versions
from lerobot_mimicplay.evaluation import provenance, study
from lerobot_mimicplay.evaluation.machine import machine_description, resnet18_images_per_s
from lerobot_mimicplay.evaluation.results import RUN_KEY, StudyResults, git_commit, readme_block, sync_readme

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "kitchen.json"


STOPPED_AT_DEADLINE = 3  # the exit code of a run stopped by --stop-after
INTERRUPTED = 130  # the exit code of a run stopped by Ctrl-C / SIGINT (the shell's 128 + 2)
GRACE_S = 60.0  # how long an interrupted step may take to close its envs and workers before it is killed


class DeadlineReached(Exception):
    """The --stop-after budget ran out before or during a step."""


def execute(command: list[str], log: Path, deadline: float | None = None) -> int:
    """Run `command` with its output appended to `log`; its exit code. At `deadline` (a
    time.monotonic() value) it is interrupted like Ctrl-C (so lerobot-eval closes its envs), killed
    if still alive GRACE_S later, and DeadlineReached is raised."""
    interruptible_children()
    with open(log, "a") as handle:
        process = subprocess.Popen(command, stdout=handle, stderr=subprocess.STDOUT, env={**os.environ, "HF_HUB_OFFLINE": "1"})
        try:
            return process.wait(timeout=None if deadline is None else max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            process.send_signal(signal.SIGINT)
            wait_then_kill(process)
            raise DeadlineReached from None
        except BaseException:  # the runner itself interrupted (Ctrl-C reaches the step too): do not leave it behind
            wait_then_kill(process)
            raise


def interruptible_children() -> None:
    """A runner started with `&` from a script (or under nohup in some shells) has SIGINT ignored,
    and its steps would inherit that: the deadline's Ctrl-C would not reach them, and they would be
    killed GRACE_S later without closing their envs. Ignored signals survive exec, handled ones do
    not, so handling SIGINT here gives the steps the default again (and makes the runner itself
    stoppable with Ctrl-C, as the docs say)."""
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def wait_then_kill(process: subprocess.Popen) -> None:
    """Give an interrupted step GRACE_S to end by itself, then kill it; either way it is reaped."""
    try:
        process.wait(timeout=GRACE_S)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def expected_evaluation_s(step: study.Step, machine: dict | None) -> float | None:
    """How long evaluation `step` should take: the longest `wall_s` among the finished evaluation
    tasks beside it (eval/METHOD/seed_S/*), run on a machine with the same description; None for
    other steps or where none is finished. Failing episodes run to the step limit, so the longest
    task is the cautious estimate."""
    here = (machine or {}).get("machine")
    if here is None or step.episode_log is None or step.output_dir is None or not step.output_dir.parent.is_dir():
        return None
    times = []
    for marker in step.output_dir.parent.glob(f"*/{step.marker.name}"):
        record = provenance.read_marker(marker)
        if isinstance(record.get("wall_s"), (int, float)) and record.get("machine") == here:
            times.append(float(record["wall_s"]))
    return max(times) if times else None


def resume_config(step: study.Step) -> Path | None:
    """The train_config.json of a training step's last checkpoint, which `lerobot-train --resume`
    continues from; None where there is none."""
    if not step.resumable or step.output_dir is None:
        return None
    config = study.trained_model(step.output_dir) / "train_config.json"
    return config if config.exists() else None


def run(
    step: study.Step, log_dir: Path, dry_run: bool, commit: str = "unknown", deadline: float | None = None,
    machine: dict | None = None,
) -> None:
    if step.marker.exists():
        return
    where = f"step '{step.name}' ({step.output_dir or step.marker.parent})"
    if deadline is not None and not dry_run:
        left = deadline - time.monotonic()
        if left <= 0:
            raise DeadlineReached(f"before {where}")
        expected = expected_evaluation_s(step, machine)
        if expected is not None and expected > left:
            raise DeadlineReached(
                f"before {where}: a stopped evaluation task starts again from scratch, and this cell's finished "
                f"tasks took up to {expected / 60:.0f} min on this machine, with {left / 60:.0f} min left"
            )
    command = step.command
    resumed = False
    if step.output_dir is not None and step.output_dir.exists():
        if (last := resume_config(step)) is not None:  # interrupted training: continue from the last checkpoint
            command = [study.script("lerobot-train"), f"--config_path={last}", "--resume=true"]
            resumed = True
        elif not dry_run:
            # A training that died before its first checkpoint, or a half-run evaluation whose
            # episode log would otherwise get a second copy of its first episodes: nothing to keep.
            shutil.rmtree(step.output_dir)
    if dry_run:
        print(" ".join(command))
        return
    log_dir.mkdir(parents=True, exist_ok=True)
    log = study.step_log(step, log_dir)
    if resumed:
        provenance.record_start(step.output_dir)
    started = time.monotonic()
    try:
        returncode = execute(command, log, deadline)
    except DeadlineReached:
        kept = resume_config(step) is not None
        if kept:  # the time spent so far belongs to the training the next run continues
            ledger(step, time.monotonic() - started, "stopped", resumed, machine)
        raise DeadlineReached(f"during {where}: {'its last checkpoint is kept' if kept else 'it starts again from scratch'}") from None
    except BaseException:  # Ctrl-C or SIGTERM reached the runner: the step was stopped with it
        if resume_config(step) is not None:
            ledger(step, time.monotonic() - started, "interrupted", resumed, machine)
        raise
    wall_s = time.monotonic() - started
    if returncode != 0:
        if resume_config(step) is not None:
            ledger(step, wall_s, "failed", resumed, machine)
        raise SystemExit(f"step '{step.name}' failed (exit {returncode}); see {log}")
    step.marker.parent.mkdir(parents=True, exist_ok=True)
    runs = ledger(step, wall_s, "done", resumed, machine)
    step.marker.write_text(
        provenance.marker_record(commit, provenance.command_datasets(step.command), wall_s, resumed, machine, runs)
    )


def ledger(step: study.Step, wall_s: float, outcome: str, resumed: bool, machine: dict | None) -> dict:
    """Record a run of a step that has an output folder (trainings, evaluations) in its ledger and
    return the ledger's summary so far. Data steps keep none: their folder is the dataset itself. A
    folder cleared before a fresh start (no checkpoint to resume) takes its ledger with it, since
    the work of those runs was thrown away too."""
    if step.output_dir is None or not step.output_dir.exists():
        return {}
    provenance.record_run(step.output_dir, wall_s, outcome, resumed, machine)
    return provenance.ledger_summary(step.output_dir)


def first_stale_step(steps: list[study.Step]) -> tuple[int | None, list[str]]:
    """The first finished step of a cell that no longer holds, and why: a step whose datasets were
    generated anew since, a training whose recipe changed, or an evaluation of a model retrained
    after it. Everything after it depends on it."""
    for index, step in enumerate(steps):
        if step.output_dir is None:
            continue
        if step.marker.exists():
            changed = provenance.dataset_drift(step.command, step.marker)
            if changed:
                why = f"{step.output_dir} was made from other data than its command reads now (fingerprint then -> now):"
                return index, [why, *changed]
        if step.resumable:  # finished, or interrupted with a checkpoint that a resume would continue
            drift = provenance.recipe_drift(step.command, step.output_dir)
            if drift:
                return index, [f"{step.output_dir} was trained with another recipe (trained -> recipe now):", *drift]
        elif step.marker.exists() and provenance.evaluation_outdated(step.command, step.marker):
            return index, [f"{step.output_dir} evaluated a model that was retrained (or removed) after it"]
    return None, []


def set_aside(steps: list[study.Step], work_dir: Path, log_dir: Path | None = None) -> Path:
    """Move the steps' outputs to WORK_DIR/stale/TIME/, keeping their place in the work dir, and
    their logs (from `log_dir`) to WORK_DIR/stale/TIME/logs/, so a redone step starts a new log."""
    target = work_dir / "stale" / time.strftime("%Y%m%d-%H%M%S")
    for step in steps:
        moves = []
        if step.output_dir is not None and step.output_dir.exists():
            moves.append((step.output_dir, target / step.output_dir.relative_to(work_dir)))
        log = study.step_log(step, log_dir) if log_dir is not None else None
        if log is not None and log.exists():
            moves.append((log, target / "logs" / log.name))
        for source, destination in moves:
            destination.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(str(source), str(destination))
    return target


def outdated_data(steps: list[study.Step]) -> dict[Path, list[str]]:
    """{dataset folder: why} for the finished data steps an older generator made (datagen/versions.py):
    their data is not what the same command makes today, so nothing should be trained on them."""
    found = {}
    for step in steps:
        if step.marker.exists() and (problems := versions.outdated_datasets(step.marker.parent)):
            found[step.marker.parent] = problems
    return found


def set_aside_outdated_data(outdated: dict[Path, list[str]], settings: study.StudySettings) -> Path:
    """Move outdated datasets to WORK_DIR/stale/TIME/data/, with the robot-demo shard cache when robot
    demos are among them (its episodes are of the same generator), so their steps run again."""
    work_dir = settings.work_dir
    target = work_dir / "stale" / time.strftime("%Y%m%d-%H%M%S")
    folders = list(outdated)
    shards = settings.data("robot_demo_shards")
    if shards.exists() and any(folder in (settings.data("robot_demos"), settings.data("robot_demos_fair")) for folder in outdated):
        folders.append(shards)
    for folder in folders:
        destination = target / folder.relative_to(work_dir)
        destination.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(folder), str(destination))
    return target


def evaluated_cell_problem(method: study.Method, seed: int, settings: study.StudySettings) -> str | None:
    """For a method that evaluates another's models (the human-prompt variant): why it cannot run
    yet, if it cannot, since its own steps include no training to check."""
    if method.evaluates is None:
        return None
    source = study.METHODS[method.evaluates]
    trainings = [step for step in study.cell_steps(settings, source, seed) if step.resumable]
    stale, reasons = first_stale_step(trainings)
    if stale is not None or not all(step.marker.exists() for step in trainings):
        why = "\n  ".join(reasons) if reasons else "its trainings have not finished"
        return (f"{method.key} seed {seed} evaluates {source.key}'s models, which are not ready:\n  {why}\n"
                f"Run `--methods {source.key} --seeds {seed}` first (with --retrain-stale if they are out of date).")
    return None


def step_wall_times(steps: list[study.Step]) -> dict[str, dict]:
    """How long each of a cell's steps took, from their done-markers (the compute budget, measured),
    and how fast the machine measured when it ran (`resnet18_img_s`, where recorded)."""
    times = {}
    for step in steps:
        record = provenance.read_marker(step.marker) if step.marker.exists() else {}
        if "wall_s" in record:
            times[step.name] = {"wall_s": record["wall_s"], "resumed": record.get("resumed", False)}
            for key in ("runs", "total_wall_s", "all_runs_recorded", "resnet18_img_s"):
                if key in record:
                    times[step.name][key] = record[key]
    return times


def cell_provenance(method: study.Method, steps: list[study.Step]) -> dict:
    """How the cell's models were trained, from their checkpoints (kitchen.json's `_provenance`)."""
    record: dict = {
        step.name: provenance.training_summary(step.output_dir, step.marker)
        for step in steps
        if step.resumable and step.output_dir is not None and step.marker.exists()
    }
    if method.evaluates is not None:
        record["evaluates"] = method.evaluates
    return record


def reconcile_cell(
    method: study.Method, seed: int, steps: list[study.Step], results: StudyResults, publish: Callable[[], None],
    work_dir: Path, log_dir: Path, retrain_stale: bool, dry_run: bool,
) -> bool:
    """Bring a cell's published outcomes in line with its steps in the work dir, before they run.

    True when the cell is published and current: nothing to run. Otherwise its outcomes are not
    (or no longer) published and its unfinished steps are to be run: a cell published but not
    finished here (a redo that stopped, another work dir) is unpublished; a cell with a stale step
    stops the runner, or with `retrain_stale` has that step and the rest set aside and unpublished.
    """
    stale, reasons = first_stale_step(steps)
    if stale is None and results.has(method.key, seed) and not all(step.marker.exists() for step in steps):
        # Published, yet not all its steps are done here: the published outcomes are not of these steps.
        print(f"{method.key} seed {seed}: in {results.path} but unfinished in {work_dir}; redoing it", file=sys.stderr)
        if not dry_run:
            results.drop(method.key, seed)
            publish()
        return False  # its steps run (a dry run prints them)
    if stale is not None:
        report = f"{method.key} seed {seed} is out of date:\n  " + "\n  ".join(reasons)
        if not (retrain_stale or dry_run):
            raise SystemExit(
                f"{report}\nRerun with --retrain-stale to move it and the rest of its cell to "
                f"{work_dir / 'stale'} (nothing is deleted) and redo them, or use a new --work-dir "
                "and a new --results."
            )
        print(report, file=sys.stderr)
        if not dry_run:
            target = set_aside(steps[stale:], work_dir, log_dir)
            dropped = {"method": method.key, "seed": seed, **results.drop(method.key, seed)}
            target.mkdir(parents=True, exist_ok=True)
            (target / f"results_{method.key}_seed_{seed}.json").write_text(json.dumps(dropped, indent=2))
            if dropped.keys() - {"method", "seed"}:
                publish()  # its outcomes are no longer this recipe's: unpublish them now, not hours later
            print(f"set aside in {target}", file=sys.stderr)
        return False
    if results.has(method.key, seed):
        if results.provenance(method.key, seed) is None and not dry_run:  # a cell from before provenance
            results.set_provenance(method.key, seed, cell_provenance(method, steps))
            publish()
        return True
    return False


def render_only(results_path: Path) -> None:
    """The table, the chart and (for the default file) the README block again from the results
    file, unchanged: for a change to how they are laid out, without rerunning a cell."""
    if not results_path.is_file():
        raise SystemExit(f"No results file at '{results_path}': a run of this script writes it after its first cell.")
    results = StudyResults(results_path)
    results.render()
    if results_path.resolve() == RESULTS.resolve():
        sync_readme(REPO / "README.md", results.table())
    print(f"Rendered {results_path.with_suffix('.md')} and .png from {results_path}", file=sys.stderr)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--methods", default="mimicplay", help=f"comma list or 'all' ({', '.join(study.METHODS)})")
    parser.add_argument("--seeds", default="0", help="training seeds, comma list")
    parser.add_argument("--recipe", default="cpu", choices=("cpu", "paper"))
    parser.add_argument("--work-dir", type=Path, default=REPO / "outputs" / "study")
    parser.add_argument("--results", type=Path, default=RESULTS,
                        help="results file; the default one also rewrites the README's results table")
    parser.add_argument("--demos-per-task", type=int, default=20)
    parser.add_argument("--human-play-minutes", type=float, default=10.0)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--recovery-pushes-hz", type=float, default=0.0,
                        help="robot demos with recovery pushes (pushes per second; 0: none), in folders of their own")
    parser.add_argument(
        "--stage2-recipe", default=None, metavar="STEM",
        help="an experiment: train every MimicPlay controller with configs/policy/STEM.json instead of "
        "controller_RECIPE.json; needs a results file of its own (--results) and is best run in a work dir "
        "of its own",
    )
    parser.add_argument("--data-workers", type=int, default=os.cpu_count() or 1,
                        help="processes generating the robot demos (default: one per CPU core; the demos "
                        "do not depend on it)")
    parser.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    parser.add_argument(
        "--retrain-stale", action="store_true",
        help="set aside (WORK_DIR/stale/) and redo finished runs whose recipe changed, instead of stopping",
    )
    parser.add_argument(
        "--data-only", action="store_true",
        help="generate the shared datasets the chosen methods need (resumably), then stop before any training",
    )
    parser.add_argument(
        "--stop-after", type=float, default=None, metavar="MINUTES",
        help="stop cleanly after this many minutes (exit code 3), keeping the running training's last "
        "checkpoint; the same command resumes",
    )
    parser.add_argument(
        "--speed-probe-s", type=float, default=3.0, metavar="SECONDS",
        help="measure the CPU (ResNet-18 images/s) this long at the start and record it with every step "
        "and cell, so their times can be compared across machines; 0 skips it",
    )
    parser.add_argument(
        "--render-only", action="store_true",
        help="rewrite kitchen.md, kitchen.png and the README's table from the results file as it is; run nothing",
    )
    args = parser.parse_args(argv)
    if args.render_only:
        render_only(args.results)
        return
    if args.stage2_recipe is not None:
        if args.results.resolve() == RESULTS.resolve():
            parser.error(f"--stage2-recipe {args.stage2_recipe} is an experiment: its cells would mix with the "
                         f"study's in {RESULTS}; pass --results PATH (e.g. benchmarks/results/kitchen_{args.stage2_recipe}.json)")
        if not (REPO / "configs" / "policy" / f"{args.stage2_recipe}.json").exists():
            parser.error(f"--stage2-recipe: configs/policy/{args.stage2_recipe}.json does not exist")
    if args.stop_after is not None and args.stop_after <= 0:
        parser.error(f"--stop-after must be a positive number of minutes, not {args.stop_after}")
    deadline = None if args.stop_after is None else time.monotonic() + 60.0 * args.stop_after
    try:
        run_study(args, deadline)
    except DeadlineReached as stopped:
        print(f"Stopped after {args.stop_after:g} min (--stop-after) {stopped}. Run the same command again to "
              "go on from there.", file=sys.stderr)
        sys.exit(STOPPED_AT_DEADLINE)
    except KeyboardInterrupt:  # Ctrl-C or `kill -INT`: the step was stopped and reaped by execute()
        print("Interrupted. Finished steps are kept: run the same command again to go on (an interrupted "
              "training resumes from its last checkpoint; an interrupted evaluation task starts again).", file=sys.stderr)
        sys.exit(INTERRUPTED)


def run_study(args: argparse.Namespace, deadline: float | None) -> None:
    """The datasets, then the cells, of the chosen methods and seeds (see the module docstring)."""

    methods = study.parse_methods(args.methods)
    missing = study.missing_packages(methods)
    if missing and not args.dry_run:
        named = "; ".join(f"{key} needs {', '.join(packages)}" for key, packages in missing.items())
        sys.exit(f"Not installed: {named}. Install the study's extra first: pip install -e '.[study]' "
                 "(in this checkout: .venv/bin/pip install -e '.[study]').")
    seeds = [int(s) for s in args.seeds.split(",")]
    settings = study.StudySettings(
        work_dir=args.work_dir, recipe=args.recipe, demos_per_task=args.demos_per_task,
        human_play_minutes=args.human_play_minutes, eval_episodes=args.eval_episodes,
        configs_dir=REPO / "configs" / "policy", recovery_pushes_hz=args.recovery_pushes_hz,
        stage2_recipe=args.stage2_recipe, data_workers=args.data_workers,
    )
    log_dir = settings.work_dir / "logs"
    needed = study.datasets_needed(methods)
    commit = git_commit(REPO)
    machine = {"machine": machine_description()}
    if not args.dry_run and (speed := resnet18_images_per_s(args.speed_probe_s)) is not None:
        machine["resnet18_img_s"] = speed
    if outdated := outdated_data(study.data_steps(settings, 0, needed)):
        listed = "\n  - ".join(why for problems in outdated.values() for why in problems)
        if not args.retrain_stale:
            sys.exit(f"Datasets made by an older generator (lerobot_mimicplay/datagen/versions.py says what changed):\n"
                     f"  - {listed}\nRerun with --retrain-stale to move them to {settings.work_dir / 'stale'} "
                     "(nothing is deleted) and generate them again (the cells trained on them follow), "
                     "or use a new --work-dir.")
        if not args.dry_run:
            moved = set_aside_outdated_data(outdated, settings)
            print(f"Moved datasets of an older generator to {moved}:\n  - {listed}", file=sys.stderr)
    for step in tqdm(study.data_steps(settings, None, needed), desc="datasets", disable=args.dry_run):
        run(step, log_dir, args.dry_run, commit, deadline, machine)
    extra = 0
    if not args.dry_run:
        human_s, _ = study.dataset_seconds(settings.data("human_play"))
        robot_s, robot_episodes = study.dataset_seconds(settings.data("robot_demos"))
        extra = study.fair_extra_demos_per_task(human_s, robot_s / robot_episodes, len(study.TRAINED_TASKS))
    if "robot_demos_fair" in needed:
        run(study.data_steps(settings, extra)[-1], log_dir, args.dry_run, commit, deadline, machine)
    if not args.dry_run and (problem := study.held_out_problem(settings, needed, seeds)) is not None:
        sys.exit(problem)
    if args.data_only:
        if not args.dry_run:
            ready = ", ".join(m.key for m in methods)
            print(f"Datasets for {ready} ready in {settings.work_dir / 'data'}.", file=sys.stderr)
        return

    results = StudyResults(args.results)
    meta = {
        "recipe": args.recipe, "git_commit": commit, **machine,
        "demos_per_task": args.demos_per_task, "fair_extra_demos_per_task": extra,
        "human_play_minutes": args.human_play_minutes, "eval_episodes_per_task_per_seed": args.eval_episodes,
        "recovery_pushes_hz": args.recovery_pushes_hz, "stage2_recipe": args.stage2_recipe,
        "generator_versions": versions.CURRENT_VERSIONS,  # robot data 2: the arm controller's position-first IK
    }
    readme = REPO / "README.md" if args.results.resolve() == RESULTS.resolve() else None

    def publish() -> None:
        """kitchen.json, .md, .png, and the README's table from them (for the default results file)."""
        results.write(meta, tuple(study.METHODS))
        if readme is not None:
            sync_readme(readme, results.table())

    # A method that evaluates another's models comes after it.
    ordered = sorted(methods, key=lambda m: m.evaluates is not None)
    cells = [(m, s) for m in ordered for s in seeds]
    for method, seed in tqdm(cells, desc="cells", disable=args.dry_run):
        steps = study.cell_steps(settings, method, seed)
        problem = evaluated_cell_problem(method, seed, settings)
        if problem is not None and not args.dry_run:
            raise SystemExit(problem)
        if reconcile_cell(method, seed, steps, results, publish, settings.work_dir, log_dir,
                          retrain_stale=args.retrain_stale, dry_run=args.dry_run):
            continue
        for step in steps:
            run(step, log_dir, args.dry_run, commit, deadline, machine)
        if args.dry_run:
            continue
        run_record = {**meta, "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                      "step_wall_s": step_wall_times(steps)}
        results.add(method.key, seed, study.cell_outcomes(steps), {**cell_provenance(method, steps), RUN_KEY: run_record})
        publish()
        print(f"{method.key} seed {seed}: written to {args.results}", file=sys.stderr)
    if not args.dry_run and readme is not None and results.data["raw"] and readme_block(readme.read_text()) != results.table():
        sync_readme(readme, results.table())  # e.g. cells written by a runner from before the README block


if __name__ == "__main__":
    main()
