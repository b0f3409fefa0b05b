"""The kitchen study (docs/benchmark.md) as data: datasets, methods, and the commands of one cell.

A cell is (method, training seed). Its steps are real commands a user could type
(`mimicplay-generate`, `lerobot-train --config_path=...`, `lerobot-eval`), so the study exercises
exactly what users run. Each step has a marker file written only after it succeeded; a rerun skips
finished steps and resumes interrupted training with `lerobot-train --resume=true`.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

TRAINED_TASKS = ("task_1", "task_2", "task_3")
UNSEEN_TASKS = ("unseen_easy", "unseen_medium", "unseen_hard")
ALL_TASKS = TRAINED_TASKS + UNSEEN_TASKS
# Evaluation env seeds of training seed S: EVAL_SEED_BASE + 1000 * S + episode. Robot demos reset the
# same env with 32-bit hashed seeds (datagen/robot_demos.attempt_seed), so the two could meet by
# chance; `held_out_problem` checks that they do not before a cell is evaluated.
EVAL_SEED_BASE = 100_000


def script(name: str) -> str:
    """A console script of this environment (beside the running interpreter)."""
    path = Path(sys.executable).parent / name
    return str(path) if path.exists() else name


@dataclass(frozen=True)
class StudySettings:
    work_dir: Path
    recipe: str = "cpu"  # configs/policy/*_{recipe}.json
    demos_per_task: int = 20
    human_play_minutes: float = 10.0
    eval_episodes: int = 20
    image_size: int = 84
    configs_dir: Path = Path("configs/policy")
    # Robot demos with recovery pushes (datagen/expert.py, DART's idea), pushes per second; 0: none.
    # Their datasets get folders of their own, so demos with and without pushes never mix.
    recovery_pushes_hz: float = 0.0
    # An experiment's stage-2 recipe (a file stem in configs_dir) in place of `controller_{recipe}`
    # for every MimicPlay controller; None: the study's own. GC-BC and LeRobot's policies keep theirs.
    stage2_recipe: str | None = None
    # Processes generating the robot demos (`mimicplay-generate robot-demos --workers`); the episodes
    # do not depend on it. The runner runs one step at a time, so the generator may take every core.
    data_workers: int = 1

    def data(self, name: str) -> Path:
        """The folder of dataset `name` (a logical name: `robot_demos`, `human_play`, ...)."""
        if self.recovery_pushes_hz > 0 and name in ROBOT_DEMO_DATA:
            return self.work_dir / "data" / f"{name}_pushes{self.recovery_pushes_hz:g}"
        return self.work_dir / "data" / name


ROBOT_DEMO_DATA = ("robot_demos", "robot_demos_fair", "robot_demo_shards")  # made by the scripted expert


PLANNER = "planner_{recipe}"
CONTROLLER = "controller_{recipe}"
GCBC = "gcbc_{recipe}"
PROMPTED = (CONTROLLER, GCBC)  # controllers that take their goals from a prompt video


@dataclass(frozen=True)
class Method:
    """One row of the results table."""

    key: str
    controller_config: str  # file stem in configs/policy/, with "{recipe}" filled in
    planner_config: str | None = None  # None: no planner (GC-BC, ACT, Diffusion)
    planner_data: str = "human_play"  # human_play | human_play_50 | robot_demos_fair
    robot_data: str = "robot_demos"  # robot_demos | robot_demos_fair
    prompt_source: str = "robot"
    evaluates: str | None = None  # evaluate another method's trained controller (prompt variants)
    extra_controller_args: tuple[str, ...] = field(default_factory=tuple)
    packages: tuple[str, ...] = ()  # modules its training imports beyond the core install


METHODS: dict[str, Method] = {
    m.key: m
    for m in (
        Method("mimicplay", CONTROLLER, PLANNER),
        Method("mimicplay_0_human", CONTROLLER, "planner_{recipe}_0pct_human", "robot_demos_fair", "robot_demos_fair"),
        Method("mimicplay_50_human", CONTROLLER, PLANNER, "human_play_50"),
        Method("mimicplay_no_kl", CONTROLLER, "planner_{recipe}_wo_kl"),
        Method("mimicplay_no_gmm", CONTROLLER, "planner_{recipe}_wo_gmm"),
        Method("gcbc_trans", GCBC, robot_data="robot_demos_fair"),
        Method("act", "act_{recipe}", robot_data="robot_demos_fair"),
        Method("diffusion", "diffusion_{recipe}", robot_data="robot_demos_fair", packages=("diffusers",)),
        Method("mimicplay_human_prompt", CONTROLLER, PLANNER, prompt_source="human", evaluates="mimicplay"),
    )
}


def parse_methods(text: str) -> list[Method]:
    names = list(METHODS) if text == "all" else [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in METHODS]
    if unknown:
        raise ValueError(f"Unknown method(s) {unknown}; known: {', '.join(METHODS)}")
    return [METHODS[n] for n in names]


def missing_packages(methods: list[Method]) -> dict[str, list[str]]:
    """Modules a chosen method needs that are not installed, by method: checked before any data is
    made, so a run does not stop at its training step an hour in."""
    missing = {m.key: [p for p in m.packages if importlib.util.find_spec(p) is None] for m in methods}
    return {key: packages for key, packages in missing.items() if packages}


def fair_extra_demos_per_task(human_play_seconds: float, mean_demo_seconds: float, n_tasks: int = 3) -> int:
    """Extra robot demos per task equal in collection time to the human play a method does not use."""
    if mean_demo_seconds <= 0:
        raise ValueError("mean robot-demo duration must be positive")
    return math.ceil(human_play_seconds / mean_demo_seconds / n_tasks)


@dataclass
class Step:
    """One command of a cell, done when `marker` exists."""

    name: str
    command: list[str]
    marker: Path
    output_dir: Path | None = None  # the command's --output_dir, cleared if the step died before `marker`
    resumable: bool = False  # lerobot-train: continue from the last checkpoint instead of clearing
    episode_log: Path | None = None  # lerobot-eval's --env.episode_log_dir: the outcomes it wrote


def step_log(step: Step, log_dir: Path) -> Path:
    """The log file of `step`, named after its place in the work dir (`log_dir`'s parent), e.g.
    `runs_mimicplay_seed_0_planner_planner.log`, so two cells' planners never share a log."""
    folder = step.marker.parent
    try:
        parts = folder.relative_to(log_dir.parent).parts
    except ValueError:  # a step outside the work dir
        parts = (folder.name,)
    return log_dir / f"{'_'.join(parts)}_{step.name.replace(' ', '_')}.log"


def config_path(settings: StudySettings, name: str) -> Path:
    path = settings.configs_dir / f"{name.format(recipe=settings.recipe)}.json"
    if not path.exists():
        raise FileNotFoundError(f"No recipe '{settings.recipe}' for {name}: {path} is missing.")
    return path


def run_dir(settings: StudySettings, method: Method, seed: int) -> Path:
    return settings.work_dir / "runs" / f"{method.evaluates or method.key}" / f"seed_{seed}"


def trained_model(output_dir: Path) -> Path:
    return output_dir / "checkpoints" / "last" / "pretrained_model"


def train_step(settings: StudySettings, name: str, config: str, dataset: str, output_dir: Path, seed: int, extra: list[str]) -> Step:
    command = [
        script("lerobot-train"), f"--config_path={config_path(settings, config)}",
        f"--dataset.repo_id=local/{dataset}", f"--dataset.root={settings.data(dataset)}",
        f"--output_dir={output_dir}", f"--seed={seed}", "--policy.push_to_hub=false", *extra,
    ]
    return Step(name, command, output_dir / "STUDY_DONE", output_dir, resumable=True)


EVAL_ENVS = (4, 2)  # async env counts tried in this order; the first that divides the episodes is used


def eval_parallelism(n_episodes: int) -> list[str]:
    """Envs in subprocesses, as many as `EVAL_ENVS` allows for the episode count. On 2 cores two
    async envs gave 3.3x the env-steps/s of one env in the policy's process (the renderer and
    torch's spinning OpenMP threads compete there), and four gave 1.34x two (the policy's batch of
    4 costs less per image; ten were no faster); `python benchmarks/bench_eval.py`, docs/benchmark.md
    "Compute budget". The episodes and their env seeds are the same whatever the count."""
    for envs in EVAL_ENVS:
        if n_episodes % envs == 0:
            return [f"--eval.batch_size={envs}", "--eval.use_async_envs=true"]
    return ["--eval.batch_size=1"]


def cell_eval_dir(settings: StudySettings, method: Method, seed: int) -> Path:
    """WORK_DIR/eval/METHOD/seed_S: one `lerobot-eval` output folder per task inside it."""
    return settings.work_dir / "eval" / method.key / f"seed_{seed}"


def eval_seeds(settings: StudySettings, seed: int) -> range:
    """The env seeds `lerobot-eval` resets with for training seed `seed`: `--seed` and the next
    n_episodes - 1 (LeRobot seeds episode i of a run with seed + i)."""
    start = EVAL_SEED_BASE + 1000 * seed
    return range(start, start + settings.eval_episodes)


def held_out_problem(settings: StudySettings, datasets: set[str], seeds: list[int]) -> str | None:
    """Why evaluating training seeds `seeds` would not be held out, or None: an episode of a robot
    dataset in `datasets` that was made from an env seed the evaluation resets with, i.e. the same
    initial scene. Datasets without the generator's episode records (meta/mimicplay.json) have no
    seeds to compare and are passed."""
    import json

    evaluated = [eval_seeds(settings, seed) for seed in seeds]
    clashes = []
    for name in sorted(datasets & set(ROBOT_DEMO_DATA)):
        records = settings.data(name) / "meta" / "mimicplay.json"
        if not records.exists():
            continue
        for episode in json.loads(records.read_text()).get("episodes", []):
            env_seed = episode.get("seed")
            if isinstance(env_seed, int) and any(env_seed in r for r in evaluated):
                clashes.append(f"{name} episode {episode.get('episode_index')} (env seed {env_seed})")
    if not clashes:
        return None
    return (f"Evaluation is not held out: {', '.join(clashes)} starts from a scene the evaluation of "
            f"training seed(s) {seeds} resets to (env seeds {', '.join(f'{r.start}-{r.stop - 1}' for r in evaluated)}). "
            "Regenerate the robot demos with another --seed, or evaluate other training seeds; no result was written.")


def eval_step(settings: StudySettings, method: Method, seed: int, task: str) -> Step:
    """`lerobot-eval` of one task. One command per task, so an interrupted evaluation (~2 h for
    six tasks of `mimicplay` on a 2-core CPU) keeps its finished tasks. Every task starts from the
    same evaluation seed, as a multi-task `lerobot-eval` run does."""
    output_dir = cell_eval_dir(settings, method, seed) / task
    policy = trained_model(run_dir(settings, method, seed) / "controller")
    command = [
        script("lerobot-eval"), f"--policy.path={policy}",
        "--env.type=mimicplay_kitchen", f"--env.task={task}",
        f"--env.observation_height={settings.image_size}", f"--env.observation_width={settings.image_size}",
        f"--env.episode_log_dir={output_dir / 'episodes'}",
        f"--eval.n_episodes={settings.eval_episodes}", *eval_parallelism(settings.eval_episodes),
        f"--seed={eval_seeds(settings, seed).start}", f"--output_dir={output_dir}",
    ]
    if method.controller_config in PROMPTED:
        command.append(f"--policy.prompt_dataset_root={settings.data('prompts') / method.prompt_source}")
    return Step(f"eval {task}", command, output_dir / "STUDY_DONE", output_dir, episode_log=output_dir / "episodes")


def cell_outcomes(steps: list[Step]) -> dict[str, list[dict[str, bool]]]:
    """Per task, the episode outcomes of a finished cell, from the episode logs of its eval steps."""
    outcomes: dict[str, list[dict[str, bool]]] = {}
    for step in steps:
        if step.episode_log is not None:
            for task, episodes in read_episode_outcomes(step.episode_log).items():
                outcomes.setdefault(task, []).extend(episodes)
    return outcomes


def cell_steps(settings: StudySettings, method: Method, seed: int) -> list[Step]:
    """Train (planner, controller) unless the method evaluates another's, then evaluate each task."""
    base = run_dir(settings, method, seed)
    steps: list[Step] = []
    controller_dir = base / "controller"
    if method.evaluates is None:
        controller_args: list[str] = list(method.extra_controller_args)
        if method.planner_config is not None:
            planner_dir = base / "planner"
            planner_args = [f"--policy.kl_robot_dataset_root={settings.data(method.robot_data)}"]
            steps.append(train_step(settings, "planner", method.planner_config, method.planner_data, planner_dir, seed, planner_args))
            controller_args.append(f"--policy.planner_path={trained_model(planner_dir)}")
        if method.controller_config in PROMPTED:
            controller_args.append(f"--policy.prompt_dataset_root={settings.data('prompts') / 'robot'}")
        config = method.controller_config
        if settings.stage2_recipe is not None and config == CONTROLLER:
            config = settings.stage2_recipe
        steps.append(train_step(settings, "controller", config, method.robot_data, controller_dir, seed, controller_args))
    steps.extend(eval_step(settings, method, seed, task) for task in ALL_TASKS)
    return steps


ALWAYS_NEEDED = ("robot_demos", "human_play", "prompts")  # the fair extra count reads the first two


def datasets_needed(methods: list[Method]) -> set[str]:
    """The shared datasets the chosen methods train on, so a first run of `mimicplay` alone does
    not wait for the fair-extra and 50% sets first (they are generated when a method needs them)."""
    needed = set(ALWAYS_NEEDED)
    for method in methods:
        source = METHODS[method.evaluates] if method.evaluates else method
        if source.planner_config is not None:
            needed.add(source.planner_data)
        needed.add(source.robot_data)
    return needed


def data_steps(settings: StudySettings, extra_demos_per_task: int | None, needed: set[str] | None = None) -> list[Step]:
    """Shared datasets (those in `needed`, default all). The fair robot dataset needs the extra
    count, known once the others exist."""
    generate = script("mimicplay-generate")
    tasks = ",".join(TRAINED_TASKS)
    size = ["--image-size", str(settings.image_size)]
    # Both robot sets share episodes (seed 0): the fair set copies the first 20 per task from the cache.
    robot = [*size, "--shard-cache", str(settings.data("robot_demo_shards")), "--workers", str(settings.data_workers)]
    if settings.recovery_pushes_hz > 0:
        robot += ["--recovery-pushes-hz", f"{settings.recovery_pushes_hz:g}"]

    def step(name: str, label: str, arguments: list[str]) -> tuple[str, Step]:
        return name, Step(label, [generate, *arguments], settings.data(name) / "STUDY_DONE")

    steps = [
        step("robot_demos", "robot demos", ["robot-demos", "--root", str(settings.data("robot_demos")), "--tasks", tasks,
                                            "--episodes-per-task", str(settings.demos_per_task), "--seed", "0", *robot]),
        step("human_play", "human play", ["human-play", "--root", str(settings.data("human_play")),
                                          "--minutes", str(settings.human_play_minutes), "--seed", "0", *size]),
        step("human_play_50", "human play 50%", ["human-play", "--root", str(settings.data("human_play_50")),
                                                 "--minutes", str(settings.human_play_minutes / 2), "--seed", "0", *size]),
        step("prompts", "prompts", ["prompts", "--root", str(settings.data("prompts")), "--tasks", ",".join(ALL_TASKS),
                                    "--seed", str(EVAL_SEED_BASE // 2), *size]),
    ]
    if extra_demos_per_task is not None:
        steps.append(step("robot_demos_fair", "robot demos + fair extra",
                          ["robot-demos", "--root", str(settings.data("robot_demos_fair")), "--tasks", tasks,
                           "--episodes-per-task", str(settings.demos_per_task + extra_demos_per_task), "--seed", "0",
                           *robot]))
    return [s for name, s in steps if needed is None or name in needed]


def dataset_seconds(root: Path) -> tuple[float, int]:
    """(total duration in seconds, number of episodes) from a LeRobotDataset's meta/info.json."""
    import json

    info = json.loads((root / "meta" / "info.json").read_text())
    return info["total_frames"] / info["fps"], info["total_episodes"]


def read_episode_records(log_dir: Path) -> list[dict]:
    """Every episode record (one JSON line per finished episode) of the env's episode log folder."""
    import json

    files = sorted(log_dir.glob("*.jsonl"))
    if not files:
        raise FileNotFoundError(f"No episode log in {log_dir}: was lerobot-eval run with --env.episode_log_dir?")
    return [json.loads(line) for file in files for line in file.read_text().splitlines() if line.strip()]


def read_episode_outcomes(log_dir: Path) -> dict[str, list[dict[str, bool]]]:
    """Per task, the paper's two metrics for every evaluated episode, from the env's episode log."""
    from lerobot_mimicplay.evaluation.results import episode_outcome

    outcomes: dict[str, list[dict[str, bool]]] = {}
    for record in read_episode_records(log_dir):
        outcomes.setdefault(record["task"], []).append(
            episode_outcome(record["num_completed_subgoals"], record["num_subgoals"])
        )
    return outcomes
