"""The study runner's plan: every method has its recipes, cells are real commands, outcomes parse."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from policy_data import load_benchmark

from lerobot_mimicplay.evaluation import provenance, study
from lerobot_mimicplay.evaluation.results import LONG_HORIZON, SUBGOAL

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("recipe", ["cpu", "paper"])
def test_every_method_has_its_recipe_files(recipe, tmp_path):
    settings = study.StudySettings(work_dir=tmp_path, recipe=recipe, configs_dir=REPO / "configs" / "policy")
    missing = []
    for method in study.METHODS.values():
        for name in (method.planner_config, method.controller_config):
            if name is not None and not (settings.configs_dir / f"{name.format(recipe=recipe)}.json").exists():
                missing.append(name.format(recipe=recipe))
    assert missing == []


def test_cells_chain_planner_controller_eval(tmp_path):
    settings = study.StudySettings(work_dir=tmp_path, configs_dir=REPO / "configs" / "policy")
    steps = study.cell_steps(settings, study.METHODS["mimicplay"], seed=1)
    evals = [f"eval {task}" for task in study.ALL_TASKS]
    assert [s.name for s in steps] == ["planner", "controller", *evals]
    planner, controller, *evaluations = (" ".join(s.command) for s in steps)
    assert "--policy.kl_robot_dataset_root=" in planner and "--seed=1" in planner
    assert f"--policy.planner_path={study.trained_model(steps[0].output_dir)}" in controller
    assert [s.resumable for s in steps[:2]] == [True, True] and not any(s.resumable for s in steps[2:])
    eval_dir = study.cell_eval_dir(settings, study.METHODS["mimicplay"], 1)
    for task, step, evaluation in zip(study.ALL_TASKS, steps[2:], evaluations, strict=True):
        # One lerobot-eval per task, each in its own folder, so a stopped evaluation keeps finished tasks.
        assert f"--env.task={task} " in evaluation and step.output_dir == eval_dir / task
        assert f"--env.episode_log_dir={eval_dir / task / 'episodes'}" in evaluation and "prompts/robot" in evaluation
        assert "--eval.batch_size=4 --eval.use_async_envs=true" in evaluation  # 20 episodes: four envs
        assert "--seed=101000" in evaluation  # every task starts from the seed's evaluation seed
    assert study.eval_parallelism(3) == ["--eval.batch_size=1"]
    assert study.eval_parallelism(10) == ["--eval.batch_size=2", "--eval.use_async_envs=true"]

    human = study.cell_steps(settings, study.METHODS["mimicplay_human_prompt"], seed=1)
    assert [s.name for s in human] == evals  # evaluates mimicplay's controller, trains nothing
    assert all("prompts/human" in " ".join(s.command) for s in human)
    assert str(study.run_dir(settings, study.METHODS["mimicplay"], 1)) in " ".join(human[0].command)

    act = study.cell_steps(settings, study.METHODS["act"], seed=0)
    assert [s.name for s in act] == ["controller", *evals]
    assert "robot_demos_fair" in " ".join(act[0].command)


def test_parse_methods_rejects_unknown():
    assert [m.key for m in study.parse_methods("act,mimicplay")] == ["act", "mimicplay"]
    with pytest.raises(ValueError, match="known: mimicplay"):
        study.parse_methods("mimicplay,bc_rnn")


def test_a_demo_made_from_an_evaluation_seed_stops_the_study_before_it_evaluates(tmp_path):
    """Demo env seeds are 32-bit hashes, so one may land among the evaluation seeds; then the
    evaluation would not be held out, and the runner must say which episode, not publish."""
    settings = study.StudySettings(work_dir=tmp_path, eval_episodes=20)
    assert study.eval_seeds(settings, 1) == range(101000, 101020)
    records = settings.data("robot_demos_fair") / "meta" / "mimicplay.json"
    records.parent.mkdir(parents=True)
    episodes = [{"episode_index": 0, "seed": 53917133}, {"episode_index": 1, "seed": 101019}]
    records.write_text(json.dumps({"episodes": episodes}))
    assert study.held_out_problem(settings, {"robot_demos_fair"}, [0]) is None  # 101019 is seed 1's
    problem = study.held_out_problem(settings, {"robot_demos_fair", "human_play"}, [0, 1])
    assert "robot_demos_fair episode 1 (env seed 101019)" in problem and "101000-101019" in problem
    assert study.held_out_problem(settings, {"robot_demos"}, [1]) is None  # no records: nothing to compare

    runner = load_runner()
    fake_datasets(settings)
    (settings.data("robot_demos_fair") / "STUDY_DONE").write_text("ok\n")
    results = tmp_path / "k.json"
    with pytest.raises(SystemExit, match="not held out.*episode 1"):
        runner.main(["--methods", "act", "--seeds", "1", "--work-dir", str(tmp_path), "--results", str(results),
                     "--speed-probe-s", "0"])
    assert not results.exists()


def test_fair_extra_demos():
    # 10 min of play, 20 s demos, 3 tasks: 600 / 20 / 3 = 10 extra demos per task.
    assert study.fair_extra_demos_per_task(600.0, 20.0, 3) == 10
    assert study.fair_extra_demos_per_task(601.0, 20.0, 3) == 11


def test_episode_log_parsing(tmp_path):
    records = [
        {"task": "task_1", "num_completed_subgoals": 4, "num_subgoals": 4},
        {"task": "task_1", "num_completed_subgoals": 1, "num_subgoals": 4},
        {"task": "unseen_hard", "num_completed_subgoals": 0, "num_subgoals": 4},
    ]
    (tmp_path / "env_0.jsonl").write_text("\n".join(json.dumps(r) for r in records) + "\n")
    outcomes = study.read_episode_outcomes(tmp_path)
    assert [o[LONG_HORIZON] for o in outcomes["task_1"]] == [True, False]
    assert [o[SUBGOAL] for o in outcomes["task_1"]] == [True, True]
    assert outcomes["unseen_hard"] == [{SUBGOAL: False, LONG_HORIZON: False}]
    with pytest.raises(FileNotFoundError, match="episode_log_dir"):
        study.read_episode_outcomes(tmp_path / "missing")


def test_eval_behaviour_counts_the_first_subgoal_each_episode_achieved(tmp_path, capsys):
    from lerobot_mimicplay.evaluation.behaviour import NOTHING, summarise

    folder = tmp_path / "eval" / "mimicplay" / "seed_0"
    records = {
        "task_2": [
            {"task": "task_2", "achieved_any": [["open_microwave", 40], ["turn_on_top_burner", 300]]},
            {"task": "task_2", "achieved_any": [["turn_on_top_burner", 90]]},
            {"task": "task_2", "achieved_any": []},
            {"task": "task_2"},  # logged before achieved_any existed
        ],
        "task_1": [{"task": "task_1", "achieved_any": [["open_microwave", 50], ["open_microwave", 400]]}],
    }
    for task, lines in records.items():
        (folder / task / "episodes").mkdir(parents=True)
        (folder / task / "episodes" / "env_0.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    tasks = summarise(records["task_2"] + records["task_1"])
    task_2 = tasks["task_2"]
    assert (task_2.episodes, task_2.recorded, task_2.unrecorded) == (4, 3, 1)
    assert task_2.first == {"open_microwave": 1, "turn_on_top_burner": 1, NOTHING: 1}
    assert task_2.first_is_the_tasks == 1 and task_2.achieved["turn_on_top_burner"] == 2
    assert tasks["task_1"].achieved["open_microwave"] == 1  # episodes, not events
    with pytest.raises(ValueError, match="unknown subgoals"):
        summarise([{"task": "task_1", "achieved_any": [["fly_away", 3]]}])

    script = load_benchmark("eval_behaviour")
    script.main(["--work-dir", str(tmp_path), "--json", str(tmp_path / "out.json")])
    table = capsys.readouterr().out
    # No success counts in these records: 0/4; the first "first" column is open_microwave.
    assert "| task_2 (turn_on_top_burner) | 4 | 0/4 | 0/4 | 1/3 |" in table
    written = json.loads((tmp_path / "out.json").read_text())["evaluations"]["mimicplay, seed 0"]
    assert written["tasks"]["task_2"]["first_is_the_tasks"] == 1 and len(written["records"]) == 5
    with pytest.raises(SystemExit, match="kitchen_study.py --methods act"):
        script.main(["--work-dir", str(tmp_path), "--method", "act"])


def test_eval_behaviour_compares_evaluations_on_the_same_env_seeds(tmp_path, capsys):
    script = load_benchmark("eval_behaviour")

    def evaluation(name: str, completed: list[int]) -> Path:
        folder = tmp_path / name
        (folder / "task_1" / "episodes").mkdir(parents=True)
        lines = [{"task": "task_1", "seed": 100000 + i, "num_completed_subgoals": k, "num_subgoals": 4,
                  "achieved_any": [["open_microwave", 10]] * (k > 0)} for i, k in enumerate(completed)]
        (folder / "task_1" / "episodes" / "env_0.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
        return folder

    a = evaluation("a", [1, 0, 4, 2])  # the last episode (seed 100003) is outside the range below
    b = evaluation("b", [0, 0, 1])
    script.main(["--eval", f"a={a}", "--eval", f"b={b}", "--env-seeds", "100000-100002", "--json", str(tmp_path / "c.json")])
    out = capsys.readouterr().out
    assert "| task_1 (open_microwave) | 3 | 2/3 | 1/3 | 2/3 |" in out
    assert "| task_1 (open_microwave) | 3 | 1/3 | 0/3 | 1/3 |" in out
    written = json.loads((tmp_path / "c.json").read_text())
    assert written["evaluations"]["a"]["tasks"]["task_1"]["long_horizon_successes"] == 1
    assert [r["seed"] for r in written["evaluations"]["a"]["records"]] == [100000, 100001, 100002]
    with pytest.raises(SystemExit, match="LOW-HIGH"):
        script.main(["--eval", f"a={a}", "--env-seeds", "10-x"])
    with pytest.raises(SystemExit, match="NAME=DIR"):
        script.main(["--eval", str(a)])
    with pytest.raises(SystemExit, match="No evaluated task"):
        script.main(["--eval", f"x={tmp_path / 'missing'}"])


def test_cell_outcomes_gather_every_task_folder(tmp_path):
    settings = study.StudySettings(work_dir=tmp_path, configs_dir=REPO / "configs" / "policy")
    steps = study.cell_steps(settings, study.METHODS["act"], seed=0)
    for n, step in enumerate(steps[1:]):
        task = step.name.removeprefix("eval ")
        (step.output_dir / "episodes").mkdir(parents=True)
        records = [{"task": task, "num_completed_subgoals": k, "num_subgoals": 4} for k in range(n + 1)]
        (step.output_dir / "episodes" / "env_0.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    outcomes = study.cell_outcomes(steps)
    assert list(outcomes) == list(study.ALL_TASKS)
    assert [len(outcomes[task]) for task in study.ALL_TASKS] == [1, 2, 3, 4, 5, 6]
    assert [o[SUBGOAL] for o in outcomes["task_2"]] == [False, True]


@pytest.mark.parametrize("published_elsewhere", [False, True])
def test_dry_run_prints_the_commands(tmp_path, published_elsewhere):
    """Also when the results file already holds the cell from another work dir (as the committed
    kitchen.json does for a fresh one): a real run would redo it, so a dry run prints its steps,
    and changes nothing."""
    from lerobot_mimicplay.evaluation.results import StudyResults, episode_outcome

    results_path = tmp_path / "results" / "kitchen.json"
    if published_elsewhere:
        results = StudyResults(results_path)
        results.add("mimicplay", 0, {"task_1": [episode_outcome(1, 4)]})
        results.write({"recipe": "cpu"}, tuple(study.METHODS))
    before = results_path.read_text() if published_elsewhere else None
    result = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "kitchen_study.py"), "--methods", "mimicplay", "--seeds", "0",
         "--work-dir", str(tmp_path / "work"), "--results", str(results_path), "--dry-run"],
        capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert any("mimicplay-generate robot-demos" in line for line in lines)
    assert any("lerobot-eval" in line for line in lines)
    if published_elsewhere:
        assert "unfinished in" in result.stderr and results_path.read_text() == before


def test_an_experiments_stage2_recipe_replaces_the_controllers_and_needs_its_own_results(tmp_path):
    command = [sys.executable, str(REPO / "benchmarks" / "kitchen_study.py"), "--methods", "mimicplay_0_human,gcbc_trans",
               "--work-dir", str(tmp_path / "work"), "--stage2-recipe", "controller_cpu_v2", "--dry-run"]
    refused = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert refused.returncode != 0 and "pass --results PATH" in refused.stderr
    result = subprocess.run([*command, "--results", str(tmp_path / "kitchen_v2.json")], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    trainings = [line for line in result.stdout.splitlines() if "lerobot-train" in line]
    controllers = [line for line in trainings if line.split("--output_dir=")[1].split()[0].endswith("/controller")]
    assert any("controller_cpu_v2.json" in line and "mimicplay_0_human" in line for line in controllers)
    assert any("gcbc_cpu.json" in line and "gcbc_trans" in line for line in controllers)  # GC-BC keeps its recipe
    assert not any("configs/policy/controller_cpu.json" in line for line in trainings)
    missing = subprocess.run([*command[:-3], "--stage2-recipe", "no_such_recipe", "--results", str(tmp_path / "k.json"),
                              "--dry-run"], capture_output=True, text=True, timeout=120)
    assert missing.returncode != 0 and "no_such_recipe.json does not exist" in missing.stderr


def test_data_only_prints_the_data_commands_and_no_training(tmp_path):
    result = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "kitchen_study.py"), "--methods", "act", "--work-dir",
         str(tmp_path / "work"), "--results", str(tmp_path / "kitchen.json"), "--dry-run", "--data-only"],
        capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert str(tmp_path / "work" / "data" / "robot_demos_fair") in result.stdout
    assert "lerobot-train" not in result.stdout and "lerobot-eval" not in result.stdout
    assert not (tmp_path / "kitchen.json").exists()


def test_only_the_datasets_the_chosen_methods_need_are_generated(tmp_path):
    settings = study.StudySettings(work_dir=tmp_path, configs_dir=Path("configs/policy"))
    alone = study.datasets_needed(study.parse_methods("mimicplay,mimicplay_human_prompt"))
    assert alone == {"robot_demos", "human_play", "prompts"}
    assert [s.marker.parent.name for s in study.data_steps(settings, None, alone)] == ["robot_demos", "human_play", "prompts"]
    everything = study.datasets_needed(study.parse_methods("all"))
    assert everything == {"robot_demos", "human_play", "human_play_50", "prompts", "robot_demos_fair"}
    assert study.datasets_needed(study.parse_methods("act")) >= {"robot_demos_fair"}


def test_each_cell_step_logs_to_its_own_file(tmp_path):
    """Planners of two methods (both in a folder named `planner`) must not append to one log."""
    settings = study.StudySettings(work_dir=tmp_path, configs_dir=REPO / "configs" / "policy")
    log_dir = tmp_path / "logs"
    logs = [
        study.step_log(step, log_dir)
        for key in ("mimicplay", "mimicplay_no_kl")
        for seed in (0, 1)
        for step in study.cell_steps(settings, study.METHODS[key], seed)
    ]
    assert len(set(logs)) == len(logs)
    assert log_dir / "runs_mimicplay_seed_0_planner_planner.log" in logs
    assert all(log.parent == log_dir for log in logs)


def load_runner():
    return load_benchmark("kitchen_study")


def test_a_half_run_evaluation_starts_again_from_an_empty_folder(tmp_path):
    """A stopped lerobot-eval leaves episodes in its log; rerunning into it would count them twice."""
    runner = load_runner()
    out = tmp_path / "eval" / "task_1"
    (out / "episodes").mkdir(parents=True)
    (out / "episodes" / "env_0.jsonl").write_text('{"task": "task_1"}\n')
    write = f"import pathlib; p = pathlib.Path({str(out)!r}) / 'episodes'; p.mkdir(parents=True); (p / 'env_0.jsonl').write_text('new')"
    step = study.Step("eval task_1", [sys.executable, "-c", write], out / "STUDY_DONE", out)
    runner.run(step, tmp_path / "logs", dry_run=False)
    assert (out / "episodes" / "env_0.jsonl").read_text() == "new" and step.marker.exists()


def test_an_interrupted_training_resumes_from_its_last_checkpoint(tmp_path, capsys):
    runner = load_runner()
    out = tmp_path / "runs" / "controller"
    config = study.trained_model(out) / "train_config.json"
    config.parent.mkdir(parents=True)
    config.write_text("{}")
    step = study.Step("controller", ["lerobot-train", "--config_path=recipe.json"], out / "STUDY_DONE", out, resumable=True)
    runner.run(step, tmp_path / "logs", dry_run=True)
    assert capsys.readouterr().out.split()[1:] == [f"--config_path={config}", "--resume=true"]
    assert config.exists()  # the checkpoint is kept


def dumped_by_lerobot(recipe: dict, tmp_dir: Path) -> dict:
    """The train_config.json `lerobot-train` would write for `recipe` (every field, defaults
    included), as the recipe check compares them; `recipe` itself where LeRobot cannot parse it."""
    path = tmp_dir / "recipe_as_trained.json"
    path.write_text(json.dumps(recipe))
    dumped = provenance.lerobot_train_config(path)
    path.unlink()
    return recipe if dumped is None else json.loads(json.dumps(dumped))


def finish_training(step: study.Step, trained_with: dict) -> dict:
    """Fake a finished `lerobot-train`: its checkpoint's train_config.json and the done-marker.
    Returns what it wrote."""
    config = study.trained_model(step.output_dir) / "train_config.json"
    config.parent.mkdir(parents=True)
    written = dumped_by_lerobot(trained_with, config.parent)
    config.write_text(json.dumps(written))
    step.marker.write_text(provenance.marker_record("abc123"))
    return written


def finish_evaluation(step: study.Step) -> None:
    step.output_dir.mkdir(parents=True)
    step.marker.write_text(provenance.marker_record("abc123"))


def test_recipe_drift_names_the_changed_fields_and_ignores_the_commands_own(tmp_path):
    recipe = tmp_path / "recipe.json"
    recipe.write_text(json.dumps({"steps": 3000, "dataset": {"root": "data/x"},
                                  "policy": {"optimizer_lr": 0.0001, "scheduler_milestones": [0.9]}}))
    out = tmp_path / "run"
    command = ["lerobot-train", f"--config_path={recipe}", "--dataset.root=/elsewhere"]
    config = out / provenance.TRAINED_MODEL / "train_config.json"
    config.parent.mkdir(parents=True)
    trained = {"steps": 3000, "dataset": {"root": "/elsewhere"}, "policy": {"optimizer_lr": 1e-4, "scheduler_milestones": [0.3, 0.6]}}
    config.write_text(json.dumps(trained))
    assert provenance.recipe_drift(command, out) == ["policy.scheduler_milestones: [0.3, 0.6] -> [0.9]"]
    trained["policy"]["scheduler_milestones"] = [0.9]
    config.write_text(json.dumps(trained))
    assert provenance.recipe_drift(command, out) == []  # 1e-4 == 0.0001, and dataset.root is the command's


def test_a_cell_trained_with_an_old_recipe_is_found_and_set_aside_whole(tmp_path):
    runner = load_runner()
    settings = study.StudySettings(work_dir=tmp_path, configs_dir=REPO / "configs" / "policy")
    steps = study.cell_steps(settings, study.METHODS["mimicplay"], seed=0)
    planner, controller, *evaluations = steps
    recipe = {name: json.loads((settings.configs_dir / f"{name}.json").read_text()) for name in ("planner_cpu", "controller_cpu")}
    finish_training(planner, recipe["planner_cpu"])
    finish_training(controller, recipe["controller_cpu"])
    for step in evaluations:
        finish_evaluation(step)
    assert runner.first_stale_step(steps) == (None, [])

    old = json.loads(json.dumps(recipe["controller_cpu"]))
    old["steps"] = recipe["controller_cpu"]["steps"] // 2
    old = dumped_by_lerobot(old, tmp_path)
    (study.trained_model(controller.output_dir) / "train_config.json").write_text(json.dumps(old))
    index, reasons = runner.first_stale_step(steps)
    assert index == 1 and reasons[1] == f"steps: {old['steps']} -> {recipe['controller_cpu']['steps']}"

    log_dir = tmp_path / "logs"
    log_dir.mkdir()
    for step in (planner, controller):
        study.step_log(step, log_dir).write_text(f"{step.name} log\n")
    target = runner.set_aside(steps[index:], tmp_path, log_dir)
    assert planner.marker.exists() and study.step_log(planner, log_dir).exists()  # still matches its recipe: kept
    assert (target / "logs" / study.step_log(controller, log_dir).name).read_text() == "controller log\n"
    assert not study.step_log(controller, log_dir).exists()  # the redone training starts a new log
    assert not controller.output_dir.exists() and not evaluations[0].output_dir.exists()
    kept = target / controller.output_dir.relative_to(tmp_path) / provenance.TRAINED_MODEL / "train_config.json"
    assert json.loads(kept.read_text()) == old  # moved, not deleted


def fake_dataset(root: Path, episodes: int = 2, *, frames: int = 600, fps: int = 20, mimicplay: dict | None = None,
                 **info) -> None:
    """meta/info.json (with `info`'s extra fields) and, where given, meta/mimicplay.json of a
    generated dataset, nothing else: what the runner reads of one."""
    (root / "meta").mkdir(parents=True, exist_ok=True)
    (root / "meta" / "info.json").write_text(json.dumps({"total_episodes": episodes, "total_frames": frames, "fps": fps, **info}))
    if mimicplay is not None:
        (root / "meta" / "mimicplay.json").write_text(json.dumps(mimicplay))


def expert_dataset(root: Path, episodes: int, expert: dict) -> None:
    """A generated dataset of 40-frame episodes whose meta/mimicplay.json records its expert settings."""
    fake_dataset(root, episodes, frames=40 * episodes, features={"action": {"shape": [7]}},
                 mimicplay={"settings": {"expert": expert}, "episodes": [{}] * episodes})


def test_a_dataset_generated_anew_makes_the_steps_that_read_it_stale(tmp_path):
    runner = load_runner()
    settings = study.StudySettings(work_dir=tmp_path, configs_dir=REPO / "configs" / "policy")
    steps = study.cell_steps(settings, study.METHODS["mimicplay"], seed=0)
    planner, controller, *evaluations = steps
    expert_dataset(settings.data("human_play"), 10, {})
    expert_dataset(settings.data("robot_demos"), 60, {"perturbation_rate_hz": 0.0})
    expert_dataset(settings.data("prompts") / "robot", 6, {})
    recipes = {name: json.loads((settings.configs_dir / f"{name}.json").read_text()) for name in ("planner_cpu", "controller_cpu")}
    for step, recipe in ((planner, recipes["planner_cpu"]), (controller, recipes["controller_cpu"])):
        config = study.trained_model(step.output_dir) / "train_config.json"
        config.parent.mkdir(parents=True)
        config.write_text(json.dumps(dumped_by_lerobot(recipe, tmp_path)))
        step.marker.write_text(provenance.marker_record("abc123", provenance.command_datasets(step.command)))
    for step in evaluations:
        step.output_dir.mkdir(parents=True)
        step.marker.write_text(provenance.marker_record("abc123", provenance.command_datasets(step.command)))
    recorded = provenance.read_marker(planner.marker)["datasets"]
    assert set(recorded) == {str(settings.data("human_play")), str(settings.data("robot_demos"))}  # KL reads the demos
    assert runner.first_stale_step(steps) == (None, [])
    expert_dataset(settings.data("robot_demos"), 60, {"perturbation_rate_hz": 0.0})  # rewritten, same content
    assert runner.first_stale_step(steps) == (None, [])

    expert_dataset(settings.data("robot_demos"), 60, {"perturbation_rate_hz": 0.5})  # remade with recovery pushes
    index, reasons = runner.first_stale_step(steps)
    assert index == 0 and "other data" in reasons[0]  # the planner's KL term read them too
    assert reasons[1].startswith(f"{settings.data('robot_demos')}: {recorded[str(settings.data('robot_demos'))]} -> ")
    # The same cell with pushed demos reads other folders: stale too, from the planner on.
    pushed = study.StudySettings(work_dir=tmp_path, configs_dir=REPO / "configs" / "policy", recovery_pushes_hz=0.5)
    assert pushed.data("robot_demos") == tmp_path / "data" / "robot_demos_pushes0.5"
    assert pushed.data("human_play") == settings.data("human_play")
    expert_dataset(settings.data("robot_demos"), 60, {"perturbation_rate_hz": 0.0})
    index, reasons = runner.first_stale_step(study.cell_steps(pushed, study.METHODS["mimicplay"], seed=0))
    assert index == 0 and f"{pushed.data('robot_demos')}: not read then -> missing" in reasons
    assert f"{settings.data('robot_demos')}: {recorded[str(settings.data('robot_demos'))]} -> not read now" in reasons
    (robot_step,) = study.data_steps(pushed, None, {"robot_demos"})
    assert robot_step.command[-2:] == ["--recovery-pushes-hz", "0.5"]
    assert robot_step.command[robot_step.command.index("--workers") + 1] == "1"  # the settings' default
    assert str(tmp_path / "data" / "robot_demo_shards_pushes0.5") in robot_step.command
    # The same data and runs copied to another work dir (`cp -a`, for an experiment): not stale;
    # the data of another folder with other content is (the pushed demos above).
    copy = tmp_path / "copy"
    for name in ("data", "runs", "eval"):
        shutil.copytree(tmp_path / name, copy / name, symlinks=True)
    copied = study.StudySettings(work_dir=copy, configs_dir=REPO / "configs" / "policy")
    copied_steps = study.cell_steps(copied, study.METHODS["mimicplay"], seed=0)
    assert str(copy / "data" / "robot_demos") in " ".join(copied_steps[0].command)
    assert runner.first_stale_step(copied_steps) == (None, [])
    expert_dataset(copied.data("human_play"), 7, {})  # the copy's human play remade otherwise
    index, reasons = runner.first_stale_step(copied_steps)
    assert index == 0 and f"{copied.data('human_play')}: not read then -> " in " ".join(reasons)
    # Markers from before fingerprints: nothing to compare, not stale.
    for step in steps:
        step.marker.write_text(json.dumps({"git_commit": "abc123", "finished": "unknown"}))
    assert runner.first_stale_step(steps) == (None, [])


def test_an_evaluation_of_a_model_retrained_since_is_stale(tmp_path):
    import os

    runner = load_runner()
    settings = study.StudySettings(work_dir=tmp_path, configs_dir=REPO / "configs" / "policy")
    # The human-prompt cell trains nothing: it evaluates mimicplay's controller.
    mimicplay_controller = study.cell_steps(settings, study.METHODS["mimicplay"], seed=0)[1]
    finish_training(mimicplay_controller, json.loads((settings.configs_dir / "controller_cpu.json").read_text()))
    evaluations = study.cell_steps(settings, study.METHODS["mimicplay_human_prompt"], seed=0)
    for step in evaluations:
        finish_evaluation(step)
    assert runner.first_stale_step(evaluations) == (None, [])
    later = evaluations[0].marker.stat().st_mtime + 60
    os.utime(mimicplay_controller.marker, (later, later))  # retrained after the evaluations ran
    index, reasons = runner.first_stale_step(evaluations)
    assert index == 0 and "retrained" in reasons[0]


def test_training_provenance_reads_the_checkpoint_and_marker(tmp_path):
    out = tmp_path / "run"
    step = study.Step("controller", [], out / "STUDY_DONE", out, resumable=True)
    out.mkdir()
    finish_training(step, {"steps": 3000, "batch_size": 16, "policy": {"type": "mimicplay"},
                           "optimizer": {"lr": 1e-4}, "scheduler": {"type": "mimicplay_step_decay", "milestones": [0.9],
                                                                    "decay_factor": 0.1, "num_warmup_steps": None}})
    summary = provenance.training_summary(out, step.marker)
    assert summary["steps"] == 3000 and summary["lr"] == 1e-4 and summary["git_commit"] == "abc123"
    assert summary["scheduler"] == {"type": "mimicplay_step_decay", "milestones": [0.9], "decay_factor": 0.1}
    (out / "STUDY_DONE").write_text("ok\n")  # a marker from before markers held a record
    assert provenance.training_summary(out, step.marker)["git_commit"] == "unknown"


def test_the_runner_stops_on_a_stale_cell_and_names_the_fix(tmp_path):
    runner = load_runner()
    settings = study.StudySettings(work_dir=tmp_path, configs_dir=REPO / "configs" / "policy")
    fake_datasets(settings)
    planner, controller, *_ = study.cell_steps(settings, study.METHODS["mimicplay"], seed=0)
    finish_training(planner, json.loads((settings.configs_dir / "planner_cpu.json").read_text()))
    old = json.loads((settings.configs_dir / "controller_cpu.json").read_text())
    old["batch_size"] += 1
    finish_training(controller, old)
    with pytest.raises(SystemExit, match="(?s)controller was trained with another recipe.*batch_size.*--retrain-stale"):
        runner.main(["--methods", "mimicplay", "--seeds", "0", "--work-dir", str(tmp_path), "--results", str(tmp_path / "k.json"),
                     "--speed-probe-s", "0"])
    assert controller.marker.exists()  # nothing was moved or redone without the flag


def test_an_interrupted_training_under_an_old_recipe_is_not_resumed_silently(tmp_path):
    runner = load_runner()
    settings = study.StudySettings(work_dir=tmp_path, configs_dir=REPO / "configs" / "policy")
    planner = study.cell_steps(settings, study.METHODS["mimicplay"], seed=0)[0]
    old = json.loads((settings.configs_dir / "planner_cpu.json").read_text())
    old["policy"]["optimizer_lr"] = 3e-4
    finish_training(planner, old)
    planner.marker.unlink()  # stopped after a checkpoint: a rerun would resume it
    index, reasons = runner.first_stale_step([planner])
    assert index == 0 and reasons[1] == "policy.optimizer_lr: 0.0003 -> 0.0001"


def test_machine_settings_and_new_unset_fields_are_not_drift(tmp_path):
    recipe = tmp_path / "recipe.json"
    recipe.write_text(json.dumps({"policy": {"device": "cuda", "use_amp": True, "wrist_grad_frames": None, "flag": True}}))
    out = tmp_path / "run"
    config = out / provenance.TRAINED_MODEL / "train_config.json"
    config.parent.mkdir(parents=True)
    config.write_text(json.dumps({"policy": {"device": "cpu", "use_amp": False, "flag": True}}))
    assert provenance.recipe_drift(["lerobot-train", f"--config_path={recipe}"], out) == []
    config.write_text(json.dumps({"policy": {"device": "cpu", "use_amp": False, "flag": 1}}))
    assert provenance.recipe_drift(["lerobot-train", f"--config_path={recipe}"], out) == ["policy.flag: 1 -> true"]

    # The video decoder LeRobot picks is the machine's (torchcodec where FFmpeg's libraries load,
    # else PyAV): a run trained with the other one is not stale.
    real = REPO / "configs" / "policy" / "planner_cpu.json"
    trained = provenance.lerobot_train_config(real)
    here = trained["dataset"]["video_backend"]
    trained["dataset"]["video_backend"] = "pyav" if here != "pyav" else "torchcodec"
    config.write_text(json.dumps(trained))
    assert provenance.recipe_drift(["lerobot-train", f"--config_path={real}"], out) == []


def test_a_field_deleted_from_a_recipe_is_drift_where_its_default_differs(tmp_path):
    """planner_cpu states gmm_modes; a run trained when it said 3 is stale once the line is deleted
    (LeRobot now starts from the default, 5), though no stated field differs; likewise for a field
    whose default is None."""
    data = json.loads((REPO / "configs" / "policy" / "planner_cpu.json").read_text())
    data["policy"]["gmm_modes"] = 3
    then = tmp_path / "then.json"
    then.write_text(json.dumps(data))
    trained = provenance.lerobot_train_config(then)
    assert trained is not None  # a real recipe: resolved, not only read
    out = tmp_path / "run"
    config = out / provenance.TRAINED_MODEL / "train_config.json"
    config.parent.mkdir(parents=True)
    config.write_text(json.dumps(trained))
    assert provenance.recipe_drift(["lerobot-train", f"--config_path={then}"], out) == []
    del data["policy"]["gmm_modes"]
    now = tmp_path / "now.json"
    now.write_text(json.dumps(data))
    assert provenance.recipe_drift(["lerobot-train", f"--config_path={now}"], out) == ["policy.gmm_modes: 3 -> 5"]

    # a default of None too: kl_batch_size 8 trained, its line deleted (LeRobot's own None fields,
    # filled when a training starts, are not drift: the dump of a resumed run has them set)
    trained["policy"]["kl_batch_size"], trained["policy"]["gmm_modes"] = 8, 5
    trained.update(output_dir="/runs/x", job_name="mimicplay_planner", checkpoint_path="/runs/x/checkpoints/last")
    trained["policy"]["pretrained_path"] = "/runs/x/checkpoints/last/pretrained_model"
    config.write_text(json.dumps(trained))
    assert provenance.recipe_drift(["lerobot-train", f"--config_path={now}"], out) == ["policy.kl_batch_size: 8 -> null"]


def test_how_often_a_run_saves_and_logs_is_not_drift(tmp_path):
    """A recipe changed to checkpoint more often trains the same model, and so does a resumed run:
    their runs are kept."""
    recipe = tmp_path / "recipe.json"
    recipe.write_text(json.dumps({"steps": 3000, "save_freq": 500, "log_freq": 50, "wandb": {"enable": True}}))
    out = tmp_path / "run"
    config = out / provenance.TRAINED_MODEL / "train_config.json"
    config.parent.mkdir(parents=True)
    config.write_text(json.dumps({"steps": 3000, "save_freq": 1000, "log_freq": 100, "wandb": {"enable": False}}))
    assert provenance.recipe_drift(["lerobot-train", f"--config_path={recipe}"], out) == []
    # a run stopped and resumed: LeRobot saved `resume: true`, the recipe says false
    config.write_text(json.dumps({"steps": 3000, "resume": True, "save_freq": 500, "log_freq": 50, "wandb": {"enable": True}}))
    assert provenance.recipe_drift(["lerobot-train", f"--config_path={recipe}"], out) == []
    config.write_text(json.dumps({"steps": 2000, "save_freq": 1000, "log_freq": 100, "wandb": {"enable": False}}))
    assert provenance.recipe_drift(["lerobot-train", f"--config_path={recipe}"], out) == ["steps: 2000 -> 3000"]


def test_the_human_prompt_cell_waits_for_the_models_it_evaluates(tmp_path):
    runner = load_runner()
    settings = study.StudySettings(work_dir=tmp_path, configs_dir=REPO / "configs" / "policy")
    human = study.METHODS["mimicplay_human_prompt"]
    problem = runner.evaluated_cell_problem(human, 0, settings)
    assert "Run `--methods mimicplay --seeds 0` first" in problem and "not finished" in problem
    planner, controller = study.cell_steps(settings, study.METHODS["mimicplay"], seed=0)[:2]
    finish_training(planner, json.loads((settings.configs_dir / "planner_cpu.json").read_text()))
    finish_training(controller, json.loads((settings.configs_dir / "controller_cpu.json").read_text()))
    assert runner.evaluated_cell_problem(human, 0, settings) is None
    assert runner.evaluated_cell_problem(study.METHODS["mimicplay"], 0, settings) is None


def test_a_training_whose_checkpoints_were_deleted_still_gets_a_provenance_line(tmp_path):
    from lerobot_mimicplay.evaluation.results import describe_training

    out = tmp_path / "run"
    out.mkdir()
    (out / "STUDY_DONE").write_text(provenance.marker_record("abc123"))
    summary = provenance.training_summary(out, out / "STUDY_DONE")
    assert summary["train_config"].startswith("missing") and describe_training(summary).endswith("commit abc123")


def fake_datasets(settings: study.StudySettings) -> None:
    for name in ("robot_demos", "human_play", "prompts"):  # finished datasets: nothing to generate
        fake_dataset(settings.data(name), fps=30)
        (settings.data(name) / "STUDY_DONE").write_text("ok\n")


def test_retrain_stale_unpublishes_the_old_cell_at_once_and_publishes_the_redone_one(tmp_path, monkeypatch):
    from lerobot_mimicplay.evaluation.results import StudyResults, episode_outcome

    runner = load_runner()
    settings = study.StudySettings(work_dir=tmp_path, configs_dir=REPO / "configs" / "policy")
    fake_datasets(settings)
    steps = study.cell_steps(settings, study.METHODS["mimicplay"], seed=0)
    recipes = [json.loads((settings.configs_dir / f"{n}.json").read_text()) for n in ("planner_cpu", "controller_cpu")]
    old_controller = {**recipes[1], "steps": 10}
    finish_training(steps[0], recipes[0])
    old_controller = finish_training(steps[1], old_controller)
    results_path = tmp_path / "kitchen.json"
    old_results = StudyResults(results_path)
    old_results.add("mimicplay", 0, {"task_1": [episode_outcome(0, 4)]})
    old_results.write({"recipe": "cpu"})

    published_when_redoing = []

    def fake_run(step, log_dir, dry_run, commit="unknown", deadline=None, machine=None):
        if step.marker.exists():
            return
        published_when_redoing.append(StudyResults(results_path).has("mimicplay", 0))
        if step.resumable:
            finish_training(step, recipes[1])
        else:
            step.episode_log.mkdir(parents=True)
            task = step.name.split()[-1]
            (step.episode_log / "env_0.jsonl").write_text(json.dumps({"task": task, "num_completed_subgoals": 4, "num_subgoals": 4}) + "\n")
            step.marker.write_text(provenance.marker_record(commit))

    monkeypatch.setattr(runner, "run", fake_run)
    runner.main(["--methods", "mimicplay", "--seeds", "0", "--work-dir", str(tmp_path), "--results", str(results_path),
                 "--retrain-stale", "--speed-probe-s", "0.2"])
    assert published_when_redoing and not any(published_when_redoing)  # unpublished before the redo began
    (stale,) = (tmp_path / "stale").iterdir()
    assert json.loads((stale / "results_mimicplay_seed_0.json").read_text())["task_1"] == [episode_outcome(0, 4)]
    assert json.loads((stale / "runs" / "mimicplay" / "seed_0" / "controller" / provenance.TRAINED_MODEL / "train_config.json").read_text()) == old_controller
    redone = StudyResults(results_path)
    assert redone.summaries()["mimicplay"]["task_1"]["long_horizon_success"] == 1.0
    assert redone.provenance("mimicplay", 0)["controller"]["steps"] == recipes[1]["steps"]
    run = redone.provenance("mimicplay", 0)["run"]  # the runner's own commit and machine, per cell
    assert run["git_commit"] == runner.git_commit(runner.REPO) and run["machine"] == runner.machine_description()
    assert run["resnet18_img_s"] > 0  # measured (`--speed-probe-s`), so cells' times compare across machines
    assert run["recipe"] == "cpu" and run["finished"][:4].isdigit()


def test_ctrl_c_ends_the_runner_with_a_resume_hint_not_a_traceback(tmp_path, monkeypatch, capsys):
    runner = load_runner()

    def interrupted(args, deadline):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "run_study", interrupted)
    with pytest.raises(SystemExit) as ended:
        runner.main(["--methods", "act", "--seeds", "0", "--work-dir", str(tmp_path)])
    assert ended.value.code == runner.INTERRUPTED == 130
    assert "run the same command again" in capsys.readouterr().err


def test_a_step_marker_records_its_wall_time_machine_and_whether_it_resumed(tmp_path, monkeypatch):
    runner = load_runner()
    step = study.Step("controller", ["true"], tmp_path / "out" / "STUDY_DONE", tmp_path / "out", resumable=True)
    clock = [1000.0]

    def training_that_takes_42_5_s(command, log, deadline=None):
        clock[0] += 42.5
        return 0

    monkeypatch.setattr(runner, "execute", training_that_takes_42_5_s)
    with monkeypatch.context() as patch:  # the runner's clock, for this run only
        patch.setattr(runner.time, "monotonic", lambda: clock[0])
        runner.run(step, tmp_path / "logs", dry_run=False, commit="abc", machine={"machine": "m", "resnet18_img_s": 119.0})
    record = provenance.read_marker(step.marker)
    assert record["git_commit"] == "abc" and record["resumed"] is False and record["wall_s"] == pytest.approx(42.5)
    assert record["machine"] == "m"
    assert runner.step_wall_times([step]) == {"controller": {
        "wall_s": record["wall_s"], "resumed": False, "resnet18_img_s": 119.0,
        "runs": 1, "total_wall_s": record["wall_s"], "all_runs_recorded": True}}

    resumed = study.Step("controller", ["true"], tmp_path / "again" / "STUDY_DONE", tmp_path / "again", resumable=True)
    config = study.trained_model(resumed.output_dir) / "train_config.json"
    config.parent.mkdir(parents=True)
    config.write_text("{}")  # a checkpoint from an interrupted run: the runner resumes it
    runner.run(resumed, tmp_path / "logs", dry_run=False, commit="abc")
    assert provenance.read_marker(resumed.marker)["resumed"] is True


def test_a_training_spread_over_several_runs_reports_their_summed_time(tmp_path, monkeypatch):
    """The done-marker's wall_s is the last run only; the ledger in the run folder sums them all."""
    from lerobot_mimicplay.evaluation.results import describe_run

    runner = load_runner()
    out = tmp_path / "planner"
    step = study.Step("planner", ["unused"], out / "STUDY_DONE", out, resumable=True)
    calls = []

    def fake_execute(command, log, deadline=None):
        calls.append(command)
        if len(calls) == 1:  # the first run leaves a checkpoint, then runs out of time
            config = study.trained_model(out) / "train_config.json"
            config.parent.mkdir(parents=True)
            config.write_text("{}")
            raise runner.DeadlineReached
        return 0

    monkeypatch.setattr(runner, "execute", fake_execute)
    with pytest.raises(runner.DeadlineReached, match="its last checkpoint is kept"):
        runner.run(step, tmp_path / "logs", dry_run=False, commit="abc", machine={"machine": "first"})
    runner.run(step, tmp_path / "logs", dry_run=False, commit="abc", machine={"machine": "second"})
    assert "--resume=true" in calls[1]  # the second run continued the first
    runs = provenance.recorded_runs(out)
    assert [(r["outcome"], r["resumed"], r["machine"]) for r in runs] == [
        ("stopped", False, "first"), ("done", True, "second")]
    record = provenance.read_marker(step.marker)
    assert record["runs"] == 2 and record["all_runs_recorded"] is True
    assert record["total_wall_s"] == round(runs[0]["wall_s"] + runs[1]["wall_s"], 1)
    started = json.dumps({"outcome": "started"}) + "\n"
    (out / provenance.RUNS_LEDGER).write_text(json.dumps({**runs[0], "wall_s": 3000.0}) + "\n" + started
                                              + json.dumps({**runs[1], "wall_s": 2700.0}) + "\ncut sh")
    assert [r["wall_s"] for r in provenance.recorded_runs(out)] == [3000.0, 2700.0]  # a cut line is skipped
    assert provenance.ledger_summary(out) == {"runs": 2, "total_wall_s": 5700.0, "all_runs_recorded": True}
    with open(out / provenance.RUNS_LEDGER, "a") as handle:  # a resumed run killed outright: its start only
        handle.write("\n" + started + started + json.dumps({**runs[1], "wall_s": 10.0}) + "\n")
    assert provenance.ledger_summary(out) == {"runs": 3, "total_wall_s": 5710.0, "all_runs_recorded": False}

    def interrupted(command, log, deadline=None):
        raise KeyboardInterrupt  # Ctrl-C or SIGTERM reached the runner

    again = tmp_path / "again"
    config = study.trained_model(again) / "train_config.json"
    config.parent.mkdir(parents=True)
    config.write_text("{}")
    monkeypatch.setattr(runner, "execute", interrupted)
    with pytest.raises(KeyboardInterrupt):
        runner.run(study.Step("planner", ["unused"], again / "STUDY_DONE", again, resumable=True), tmp_path / "logs",
                   dry_run=False)
    assert [(r["outcome"], r["resumed"]) for r in provenance.recorded_runs(again)] == [("interrupted", True)]
    times = {"planner": {"wall_s": 2700.0, "resumed": True, "runs": 2, "total_wall_s": 5700.0, "all_runs_recorded": True}}
    assert describe_run({"step_wall_s": times}).endswith("took planner 95 min over 2 runs")
    times["planner"]["all_runs_recorded"] = False  # its first recorded run resumed a checkpoint from before the ledger
    assert describe_run({"step_wall_s": times}).endswith("planner 95 min over 2 runs, earlier runs not recorded")
    times = {"planner": {"wall_s": 840.0, "resumed": True}}  # a marker from before the ledger
    assert describe_run({"step_wall_s": times}).endswith("took planner 14 min (its last part)")


def test_a_step_still_running_at_the_deadline_is_interrupted_and_its_checkpoint_kept(tmp_path, monkeypatch):
    """--stop-after: the running step gets Ctrl-C, no done-marker, and its checkpoint stays for the resume."""
    import time

    runner = load_runner()
    pid_file = tmp_path / "pid"
    interrupted_file = tmp_path / "interrupted"
    fake_train = tmp_path / "fake-lerobot-train"  # a training that resumes and runs on: it records its pid
    fake_train.write_text(
        f"#!{sys.executable}\nimport os, time\nopen({str(pid_file)!r}, 'w').write(str(os.getpid()))\n"
        f"try:\n    time.sleep(120)\nexcept KeyboardInterrupt:\n    open({str(interrupted_file)!r}, 'w').write('SIGINT')\n    raise\n"
    )
    fake_train.chmod(0o755)
    monkeypatch.setattr(study, "script", lambda name: str(fake_train))
    out = tmp_path / "planner"
    checkpoint = study.trained_model(out) / "train_config.json"
    checkpoint.parent.mkdir(parents=True)
    checkpoint.write_text("{}")
    step = study.Step("planner", ["unused"], out / "STUDY_DONE", out, resumable=True)
    # SIGINT ignored, as in a runner started with `&` from a script: the step must still get it
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with pytest.raises(runner.DeadlineReached, match=r"during step 'planner' .*: its last checkpoint is kept"):
            runner.run(step, tmp_path / "logs", dry_run=False, deadline=time.monotonic() + 2.0)
    finally:
        signal.signal(signal.SIGINT, previous)
    # Ctrl-C reached the training (its KeyboardInterrupt ran), so it was not killed after GRACE_S.
    assert interrupted_file.read_text() == "SIGINT"
    pid = int(pid_file.read_text())
    assert not Path(f"/proc/{pid}").exists()  # reaped, not left running
    assert checkpoint.exists() and not step.marker.exists()  # nothing cleared, nothing marked done

    with pytest.raises(runner.DeadlineReached, match=r"before step 'planner'"):
        runner.run(step, tmp_path / "logs", dry_run=False, deadline=time.monotonic() - 1.0)
    assert checkpoint.exists() and not step.marker.exists()

    evaluation = study.Step("eval task_1", [str(fake_train)], tmp_path / "eval" / "STUDY_DONE", tmp_path / "eval")
    with pytest.raises(runner.DeadlineReached, match=r"during step 'eval task_1' .*: it starts again from scratch"):
        runner.run(evaluation, tmp_path / "logs", dry_run=False, deadline=time.monotonic() + 2.0)


def test_the_runner_stops_with_exit_code_3_and_says_how_to_go_on(tmp_path, monkeypatch, capsys):
    runner = load_runner()

    def out_of_time(step, log_dir, dry_run, commit="unknown", deadline=None, machine=None):
        assert deadline is not None
        raise runner.DeadlineReached(f"during step '{step.name}' ({step.output_dir}): its last checkpoint is kept")

    monkeypatch.setattr(runner, "run", out_of_time)
    with pytest.raises(SystemExit) as stopped:
        runner.main(["--methods", "mimicplay", "--work-dir", str(tmp_path), "--results", str(tmp_path / "k.json"),
                     "--stop-after", "0.5", "--speed-probe-s", "0"])
    assert stopped.value.code == runner.STOPPED_AT_DEADLINE == 3
    message = capsys.readouterr().err
    assert "Stopped after 0.5 min (--stop-after) during step" in message and "Run the same command again" in message
    with pytest.raises(SystemExit):
        runner.main(["--methods", "mimicplay", "--work-dir", str(tmp_path), "--stop-after", "0"])
    assert "--stop-after must be a positive number of minutes" in capsys.readouterr().err


def test_a_method_whose_packages_are_missing_stops_before_any_data_is_made(tmp_path, monkeypatch):
    import importlib.util

    script = load_benchmark("kitchen_study")
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "diffusers" else real_find_spec(name, *a))
    assert study.missing_packages(study.parse_methods("act,diffusion")) == {"diffusion": ["diffusers"]}
    with pytest.raises(SystemExit, match=r"diffusion needs diffusers.*pip install -e '\.\[study\]'"):
        script.main(["--methods", "act,diffusion", "--work-dir", str(tmp_path / "work"),
                     "--results", str(tmp_path / "kitchen.json")])
    assert not (tmp_path / "work").exists() and not (tmp_path / "kitchen.json").exists()


def test_a_field_newer_than_the_training_is_drift_only_where_the_recipe_states_it(tmp_path):
    """A config field added after a run trained (history_goal, once) takes the old behaviour as its
    default: the run is not stale unless the recipe sets the field."""
    real = REPO / "configs" / "policy" / "controller_cpu.json"
    trained = provenance.lerobot_train_config(real)
    assert trained is not None and "history_goal" in trained["policy"]
    del trained["policy"]["history_goal"]
    out = tmp_path / "run"
    config = out / provenance.TRAINED_MODEL / "train_config.json"
    config.parent.mkdir(parents=True)
    config.write_text(json.dumps(trained))
    assert provenance.recipe_drift(["lerobot-train", f"--config_path={real}"], out) == []
    stated = json.loads(real.read_text())
    stated["policy"]["history_goal"] = "per_step"
    recipe = tmp_path / "recipe.json"
    recipe.write_text(json.dumps(stated))
    assert provenance.recipe_drift(["lerobot-train", f"--config_path={recipe}"], out) == [
        'policy.history_goal: (absent) -> "per_step"'
    ]


def test_an_evaluation_task_that_cannot_finish_in_the_budget_left_is_not_begun(tmp_path, monkeypatch):
    """--stop-after: a stopped evaluation task is thrown away, so one is not started when its cell's
    finished tasks on this machine took longer than the time left; other machines' times do not count."""
    import time

    runner = load_runner()
    started = []
    monkeypatch.setattr(runner, "execute", lambda command, log, deadline=None: started.append(command) or 0)
    cell = tmp_path / "eval" / "mimicplay" / "seed_1"
    here, there = {"machine": "x86_64 AMD EPYC, 2 cores"}, {"machine": "x86_64 Intel Xeon, 2 cores"}
    (cell / "task_1").mkdir(parents=True)
    (cell / "task_1" / "STUDY_DONE").write_text(provenance.marker_record("c", wall_s=1800.0, machine=here))
    (cell / "task_2").mkdir()
    (cell / "task_2" / "STUDY_DONE").write_text(provenance.marker_record("c", wall_s=5000.0, machine=there))

    def evaluation(task: str) -> study.Step:
        out = cell / task
        return study.Step(f"eval {task}", ["lerobot-eval"], out / "STUDY_DONE", out, episode_log=out / "episodes")

    assert runner.expected_evaluation_s(evaluation("task_3"), here) == 1800.0
    assert runner.expected_evaluation_s(evaluation("task_3"), {"machine": "another"}) is None
    with pytest.raises(runner.DeadlineReached, match=r"before step 'eval task_3' .*took up to 30 min on this machine, with 20 min left"):
        runner.run(evaluation("task_3"), tmp_path / "logs", dry_run=False, deadline=time.monotonic() + 1200.0, machine=here)
    assert started == [] and not (cell / "task_3").exists()
    runner.run(evaluation("task_3"), tmp_path / "logs", dry_run=False, deadline=time.monotonic() + 2400.0, machine=here)
    assert started == [["lerobot-eval"]] and (cell / "task_3" / "STUDY_DONE").exists()
    # a training is resumable: it starts whatever the estimate, and keeps its checkpoint when stopped
    training = study.Step("controller", ["lerobot-train"], tmp_path / "runs" / "STUDY_DONE", tmp_path / "runs", resumable=True)
    assert runner.expected_evaluation_s(training, here) is None


def generated_dataset(root: Path, kind: str, version: int) -> None:
    """A dataset of `kind` whose meta/mimicplay.json records generator `version`."""
    fake_dataset(root, mimicplay={"kind": kind, "settings": {"generator_version": version}})


def test_datasets_of_an_older_generator_stop_the_runner_or_are_made_again(tmp_path, monkeypatch, capsys):
    """Robot demos made before the arm controller changed are not what the same command makes today:
    the runner names them, and with --retrain-stale sets them (and the shard cache) aside and
    generates them again, keeping what is still current."""
    from lerobot_mimicplay.datagen import versions

    runner = load_runner()
    settings = study.StudySettings(work_dir=tmp_path, configs_dir=REPO / "configs" / "policy")
    generated_dataset(settings.data("robot_demos"), "robot_demos", versions.ROBOT_DEMOS_VERSION - 1)
    generated_dataset(settings.data("human_play"), "human_play", versions.HUMAN_PLAY_VERSION)
    for source in ("robot", "human"):
        generated_dataset(settings.data("prompts") / source, "prompts", versions.PROMPTS_VERSION - 1)
    for name in ("robot_demos", "human_play", "prompts"):
        (settings.data(name) / "STUDY_DONE").write_text("ok\n")
    (settings.data("robot_demo_shards") / "task_1-0000").mkdir(parents=True)
    assert versions.outdated_datasets(settings.data("human_play")) == []
    arguments = ["--methods", "mimicplay", "--seeds", "0", "--work-dir", str(tmp_path), "--results", str(tmp_path / "k.json"),
                 "--speed-probe-s", "0"]
    with pytest.raises(SystemExit, match="(?s)older generator.*robot_demos: robot_demos generator version 1, current 2"
                                         ".*prompts/human: prompts generator version 1.*--retrain-stale"):
        runner.main(arguments)
    assert (settings.data("robot_demos") / "STUDY_DONE").exists()  # nothing moved without the flag

    generated = []

    def fake_run(step, log_dir, dry_run, commit="unknown", deadline=None, machine=None):
        if step.marker.exists():
            return
        generated.append(step.name)
        raise runner.DeadlineReached("stop after the data steps")

    monkeypatch.setattr(runner, "run", fake_run)
    with pytest.raises(SystemExit):
        runner.main([*arguments, "--retrain-stale", "--stop-after", "60"])
    assert generated == ["robot demos"]  # the first data step to make again; the runner stopped there
    (stale,) = (tmp_path / "stale").iterdir()
    assert (stale / "data" / "robot_demos" / "STUDY_DONE").exists()
    assert (stale / "data" / "prompts" / "robot" / "meta" / "mimicplay.json").exists()
    assert (stale / "data" / "robot_demo_shards" / "task_1-0000").is_dir()  # shards of the old generator too
    assert (settings.data("human_play") / "STUDY_DONE").exists()  # current: kept in place
    assert "Moved datasets of an older generator" in capsys.readouterr().err
