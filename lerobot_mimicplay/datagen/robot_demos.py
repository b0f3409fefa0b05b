"""Scripted robot demonstrations -> one LeRobotDataset (`mimicplay-generate robot-demos`).

Each episode is a *job* (task, index). A job tries seeds `attempt_seed(seed, task, index, 0, 1, ...)`
until the scripted expert completes the whole task (failed attempts are discarded), and writes the
successful episode as its own small LeRobotDataset, a shard, under `ROOT.partial/shards/`; a shard
counts only once its `record.json` exists. `--workers N` runs N processes over the pending jobs.
When every job is done, LeRobot's `aggregate_datasets` merges the shards *in job order* into ROOT,
`meta/mimicplay.json` is written and the staging folder removed. Hence:

- deterministic for a seed: which seed each episode uses and the episode order do not depend on the
  number of workers or on interruptions;
- resumable: rerunning the same command skips the shards already finished (an interrupted episode
  is redone from its first attempt);
- no silent overwrite: ROOT or its staging folder made with other settings is refused, with the
  differences listed;
- reusable: with `--shard-cache DIR` every finished episode is also kept in DIR, and a later run
  with the same content settings (any task list or episode count) copies the episodes it shares
  instead of re-simulating them. An episode depends only on (seed, task, index), so a 27-per-task
  dataset reuses all 20 episodes per task of a 20-per-task one (the study's fair-extra-demos set).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import shutil
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_mimicplay.datagen.versions import ROBOT_DEMOS_VERSION
from lerobot_mimicplay.constants import (
    CAMERA_LEFT,
    CAMERA_RIGHT,
    CAMERA_WRIST,
    DATA_KIND_ROBOT_DEMOS,
    OBS_EFFECTOR_POSITION,
    OBS_EFFECTOR_VALID,
    OBS_IMAGE_LEFT,
    OBS_IMAGE_RIGHT,
    OBS_IMAGE_WRIST,
    OBS_ROBOT_STATE,
    ROBOT_ACTION,
)
from lerobot_mimicplay.datagen.dataset_io import (
    SUBGOALS_COMPLETED,
    jsonable,
    load_mimicplay_meta,
    robot_demo_features,
    save_mimicplay_meta,
    settings_differences,
)
from lerobot_mimicplay.envs.tasks import TASKS, TRAINED_TASKS, parse_task_list, task_index

GENERATOR_VERSION = ROBOT_DEMOS_VERSION  # datagen/versions.py says when and why it changed
ROBOT_TYPE = "franka"
STAGING_SUFFIX = ".partial"
RECORD_FILE = "record.json"


class GenerationError(ValueError):
    """The target folder cannot be written with these settings (the message says why and what to do)."""


@dataclass(frozen=True)
class RobotDemoSettings:
    """Everything that determines the dataset's content (compared before resuming)."""

    tasks: tuple[str, ...] = TRAINED_TASKS
    episodes_per_task: int = 20
    seed: int = 0
    image_size: int = 84
    max_steps: int = 1200  # per attempt, at 20 Hz
    max_attempts: int = 20  # seeds tried per episode before the run stops with an error
    use_videos: bool = True
    expert: dict[str, Any] = field(default_factory=dict)  # ExpertConfig overrides

    def __post_init__(self) -> None:
        object.__setattr__(self, "tasks", tuple(parse_task_list(self.tasks)))
        for name, value, low in (
            ("episodes_per_task", self.episodes_per_task, 1),
            ("image_size", self.image_size, 16),
            ("max_steps", self.max_steps, 10),
            ("max_attempts", self.max_attempts, 1),
        ):
            if int(value) < low:
                raise ValueError(f"{name} must be >= {low}, got {value}.")

    def identity(self) -> dict[str, Any]:
        from lerobot_mimicplay.datagen.expert import ExpertConfig

        expert = asdict(ExpertConfig(**self.expert))
        if expert["perturbation_rate_hz"] == 0:
            # Without pushes the demos are those made before pushes existed: keep their identity, so
            # finished datasets and shard caches still match.
            expert = {k: v for k, v in expert.items() if not k.startswith("perturbation_")}
        return jsonable({**asdict(self), "expert": expert, "generator_version": GENERATOR_VERSION})


@dataclass(frozen=True)
class EpisodeJob:
    task: str
    index: int  # episode index within its task

    @property
    def name(self) -> str:
        return f"{self.task}-{self.index:04d}"


def plan_jobs(settings: RobotDemoSettings) -> list[EpisodeJob]:
    """All episodes in dataset order: task by task, then by index."""
    return [EpisodeJob(task, i) for task in settings.tasks for i in range(settings.episodes_per_task)]


def attempt_seed(seed: int, task: str, index: int, attempt: int) -> int:
    """The env/expert seed of an attempt: a pure function of (seed, task, episode, attempt)."""
    return int(np.random.SeedSequence([seed, task_index(task), index, attempt]).generate_state(1)[0])


# --- one episode -------------------------------------------------------------------------------


def _frame(obs: dict[str, Any], action: np.ndarray, completed: int, description: str) -> dict[str, Any]:
    return {
        OBS_IMAGE_LEFT: obs["pixels"][CAMERA_LEFT],
        OBS_IMAGE_RIGHT: obs["pixels"][CAMERA_RIGHT],
        OBS_IMAGE_WRIST: obs["pixels"][CAMERA_WRIST],
        OBS_ROBOT_STATE: np.asarray(obs["agent_pos"], dtype=np.float32),
        OBS_EFFECTOR_POSITION: np.asarray(obs["effector_position"], dtype=np.float32),
        OBS_EFFECTOR_VALID: np.asarray(obs["effector_valid"], dtype=np.float32),
        ROBOT_ACTION: np.asarray(action, dtype=np.float32),
        SUBGOALS_COMPLETED: np.array([completed], dtype=np.int64),
        "task": description,
    }


def record_episode(env, job: EpisodeJob, settings: RobotDemoSettings) -> tuple[list[dict], dict[str, Any]]:
    """Frames and record of the first successful attempt; raises GenerationError after max_attempts."""
    from lerobot_mimicplay.datagen.expert import ExpertConfig, run_expert_episode

    config = ExpertConfig(**settings.expert)
    description = TASKS[job.task].description
    for attempt in range(settings.max_attempts):
        seed = attempt_seed(settings.seed, job.task, job.index, attempt)
        frames: list[dict] = []

        def on_step(obs, action, info, frames=frames):
            frames.append(_frame(obs, action, int(info["num_completed_subgoals"]), description))

        summary = run_expert_episode(env, seed, config=config, max_steps=settings.max_steps, on_step=on_step)
        if summary["is_success"]:
            record = {
                "task_name": job.task,
                "task": description,
                "job": job.name,
                "seed": seed,
                "attempt": attempt,
                "frames": len(frames),
                "subgoals": list(TASKS[job.task].subgoals),
                "completed_subgoals": summary["completed_subgoals"],
                # The frame whose action completed each subgoal (env step k follows frame k - 1's action).
                "completed_at_frame": [step - 1 for step in summary["completed_at_step"]],
            }
            return frames, record
    raise GenerationError(
        f"The scripted expert failed {job.name} in all {settings.max_attempts} attempts; raise --max-attempts "
        "or check the env (benchmarks/expert_success.py shows per-task success)."
    )


def write_shard(shard_dir: Path, job: EpisodeJob, frames: list[dict], record: dict, settings: RobotDemoSettings) -> None:
    """One finished episode as its own LeRobotDataset; `record.json` is written last (the done marker)."""
    from lerobot.datasets import LeRobotDataset

    from lerobot_mimicplay.envs.kitchen_env import CONTROL_HZ

    if shard_dir.exists():
        shutil.rmtree(shard_dir)
    dataset = LeRobotDataset.create(
        repo_id=f"local/{job.name}",
        fps=CONTROL_HZ,
        features=robot_demo_features(settings.image_size, settings.image_size, settings.use_videos),
        root=shard_dir / "dataset",
        robot_type=ROBOT_TYPE,
        use_videos=settings.use_videos,
    )
    for frame in frames:
        dataset.add_frame(frame)
    dataset.save_episode()
    dataset.finalize()
    tmp = shard_dir / (RECORD_FILE + ".tmp")
    tmp.write_text(json.dumps(jsonable(record), indent=2) + "\n")
    tmp.replace(shard_dir / RECORD_FILE)


def shard_is_done(shard_dir: Path) -> bool:
    return (shard_dir / RECORD_FILE).is_file()


def _cache_identity(settings: RobotDemoSettings) -> dict[str, Any]:
    """What an episode's content depends on: everything but the task list and the episode count."""
    return {k: v for k, v in settings.identity().items() if k not in ("tasks", "episodes_per_task")}


def _open_shard_cache(cache: Path, settings: RobotDemoSettings) -> Path:
    """Create or check a shard cache; one made with other content settings is refused."""
    identity = _cache_identity(settings)
    marker = cache / "settings.json"
    if marker.is_file():
        problems = settings_differences(json.loads(marker.read_text()), identity)
        if problems:
            raise GenerationError(
                f"Shard cache '{cache}' holds episodes made with other settings:\n  - " + "\n  - ".join(problems)
                + "\nPass another --shard-cache (or none) for these settings."
            )
    else:
        cache.mkdir(parents=True, exist_ok=True)
        marker.write_text(json.dumps(identity, indent=2) + "\n")
    return cache


def _copy_shard(source: Path, target: Path) -> None:
    """Copy a finished shard so that `target` only ever appears complete (copy, then rename)."""
    partial = target.with_name(target.name + ".copying")
    if partial.exists():
        shutil.rmtree(partial)
    shutil.copytree(source, partial)
    partial.rename(target)


def _take_from_cache(cache: Path, shards: Path, jobs: list[EpisodeJob]) -> list[EpisodeJob]:
    """Copy the cached shards of `jobs` into the staging folder; returns those it had."""
    reused = [job for job in jobs if shard_is_done(cache / job.name) and not (shards / job.name).exists()]
    for job in reused:
        _copy_shard(cache / job.name, shards / job.name)
    return reused


def _fill_cache(cache: Path, shards: Path, jobs: list[EpisodeJob]) -> None:
    for job in jobs:
        if shard_is_done(shards / job.name) and not shard_is_done(cache / job.name):
            _copy_shard(shards / job.name, cache / job.name)


# --- workers ---------------------------------------------------------------------------------------


def run_jobs(jobs: list[EpisodeJob], settings: RobotDemoSettings, shards: Path, report) -> None:
    """Record and write `jobs` in this process; `report(job_name, record)` after each."""
    from lerobot_mimicplay.envs.kitchen_env import MimicPlayKitchenEnv

    envs: dict[str, Any] = {}
    try:
        for job in jobs:
            env = envs.get(job.task)
            if env is None:
                env = envs[job.task] = MimicPlayKitchenEnv(
                    job.task,
                    observation_height=settings.image_size,
                    observation_width=settings.image_size,
                    episode_length=settings.max_steps,
                )
            frames, record = record_episode(env, job, settings)
            write_shard(shards / job.name, job, frames, record, settings)
            report(job.name, record)
    finally:
        for env in envs.values():
            env.close()


def _worker_main(jobs: list[EpisodeJob], settings: RobotDemoSettings, shards: str, queue) -> None:
    try:
        run_jobs(jobs, settings, Path(shards), lambda name, record: queue.put(("done", name, record)))
        queue.put(("exit", None, None))
    except BaseException:  # noqa: BLE001 - report everything to the parent, which re-raises
        queue.put(("error", None, traceback.format_exc()))


def _run_in_workers(jobs: list[EpisodeJob], settings: RobotDemoSettings, shards: Path, workers: int, on_done) -> None:
    context = mp.get_context("spawn")  # fresh processes: each creates its own GL context
    queue = context.Queue()
    processes = [
        # Not daemonic: LeRobot's save_episode encodes videos in a process pool of its own, and a
        # daemonic process may not have children. The `finally` below terminates them on error.
        context.Process(target=_worker_main, args=(jobs[w::workers], settings, str(shards), queue), daemon=False)
        for w in range(workers)
        if jobs[w::workers]
    ]
    for process in processes:
        process.start()
    running = len(processes)
    try:
        while running:
            kind, name, payload = queue.get()
            if kind == "done":
                on_done(name, payload)
            elif kind == "exit":
                running -= 1
            else:
                raise GenerationError(f"A worker failed:\n{payload}")
    finally:
        for process in processes:
            if process.is_alive():
                process.terminate()
            process.join(timeout=10)


# --- the dataset ---------------------------------------------------------------------------------


def staging_dir(root: Path) -> Path:
    return root.with_name(root.name + STAGING_SUFFIX)


def _prepare(root: Path, settings: RobotDemoSettings) -> tuple[Path, bool]:
    """Check ROOT and its staging folder against the settings; returns (staging, already_complete)."""
    staging = staging_dir(root)
    identity = settings.identity()
    fix = "Pass another --root for a dataset with these settings, or delete the old folder to start over."
    staged_settings = None
    if (staging / "settings.json").is_file():
        staged_settings = json.loads((staging / "settings.json").read_text())
        problems = settings_differences(staged_settings, identity)
        if problems:
            raise GenerationError(
                f"'{staging}' holds an unfinished run with other settings; refusing to mix them:\n  - "
                + "\n  - ".join(problems) + f"\n{fix}"
            )
    if (root / "meta" / "info.json").is_file():
        try:
            meta = load_mimicplay_meta(root)
        except ValueError:
            meta = None
        if meta is None and staged_settings is not None:
            shutil.rmtree(root)  # a merge of ours that was interrupted: redo it from the shards
        elif meta is None or meta.get("kind") != DATA_KIND_ROBOT_DEMOS:
            raise GenerationError(
                f"'{root}' is a LeRobotDataset not written by `mimicplay-generate robot-demos` "
                f"(kind: {None if meta is None else meta.get('kind')!r}); refusing to overwrite it. {fix}"
            )
        else:
            problems = settings_differences(meta.get("settings", {}), identity)
            if problems:
                raise GenerationError(
                    f"'{root}' was generated with other settings; refusing to overwrite it:\n  - "
                    + "\n  - ".join(problems) + f"\n{fix}"
                )
            if staging.exists():  # finished, but interrupted before the staging folder was removed
                shutil.rmtree(staging)
            return staging, True
    elif root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise GenerationError(f"'{root}' exists and is not a dataset; refusing to write into it. {fix}")
    (staging / "shards").mkdir(parents=True, exist_ok=True)
    if staged_settings is None:
        (staging / "settings.json").write_text(json.dumps(identity, indent=2) + "\n")
    return staging, False


def _calibration(settings: RobotDemoSettings) -> dict[str, Any]:
    from lerobot_mimicplay.envs.kitchen_env import MimicPlayKitchenEnv

    env = MimicPlayKitchenEnv(settings.tasks[0], observation_height=settings.image_size,
                              observation_width=settings.image_size, obs_type="agent_pos")
    try:
        return env.stereo_calibration().to_dict()
    finally:
        env.close()


def merge_shards(root: Path, staging: Path, settings: RobotDemoSettings, repo_id: str) -> None:
    """Aggregate the shards in job order into ROOT and write `meta/mimicplay.json`."""
    from lerobot.datasets.aggregate import aggregate_datasets

    from lerobot_mimicplay.envs.kitchen_env import CONTROL_HZ

    jobs = plan_jobs(settings)
    shard_dirs = [staging / "shards" / job.name for job in jobs]
    missing = [d.name for d in shard_dirs if not shard_is_done(d)]
    if missing:
        raise GenerationError(f"Cannot merge: shards {missing[:5]}... are not finished.")
    if root.exists():
        shutil.rmtree(root)  # only an empty folder or our own interrupted merge reach this point
    aggregate_datasets(
        repo_ids=[f"local/{job.name}" for job in jobs],
        aggr_repo_id=repo_id,
        roots=[d / "dataset" for d in shard_dirs],
        aggr_root=root,
    )
    episodes = []
    for index, shard in enumerate(shard_dirs):
        record = json.loads((shard / RECORD_FILE).read_text())
        episodes.append({"episode_index": index, **record})
    meta = {
        "version": GENERATOR_VERSION,
        "kind": DATA_KIND_ROBOT_DEMOS,
        "source": "sim",
        "generator": "mimicplay-generate robot-demos",
        "fps": CONTROL_HZ,
        "robot_type": ROBOT_TYPE,
        "calibration": _calibration(settings),
        "settings": settings.identity(),
        "subgoal_feature": SUBGOALS_COMPLETED,
        "tasks": {name: {"task": TASKS[name].description, "subgoals": list(TASKS[name].subgoals)} for name in settings.tasks},
        "episodes": episodes,
    }
    save_mimicplay_meta(root, meta)
    shutil.rmtree(staging)


def generate_robot_demos(
    root: str | Path,
    settings: RobotDemoSettings,
    workers: int = 1,
    repo_id: str | None = None,
    progress: bool = True,
    shard_cache: str | Path | None = None,
) -> dict[str, Any]:
    """Generate (or finish) the robot-demo dataset at ROOT; returns a summary with timings.
    `shard_cache`: a folder of finished episodes shared between runs (see the module docstring)."""
    import os

    from tqdm import tqdm

    # The AV1 encoder prints a block of info lines per video; keep the progress bar readable
    # (inherited by the worker processes). Errors and warnings still show.
    os.environ.setdefault("SVT_LOG", "2")
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}.")
    root = Path(root).expanduser().resolve()
    repo_id = repo_id or f"local/{root.name}"
    staging, complete = _prepare(root, settings)
    jobs = plan_jobs(settings)
    if complete:
        return {"root": str(root), "episodes": len(jobs), "new_episodes": 0, "seconds": 0.0, "already_complete": True}
    shards = staging / "shards"
    for leftover in shards.iterdir():  # an episode interrupted before its record: redo it
        if leftover.is_dir() and not shard_is_done(leftover):
            shutil.rmtree(leftover)
    cache = _open_shard_cache(Path(shard_cache).expanduser().resolve(), settings) if shard_cache else None
    reused = _take_from_cache(cache, shards, jobs) if cache else []
    pending = [job for job in jobs if not shard_is_done(shards / job.name)]
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(pending), desc="robot demos", unit="demo", disable=not progress)
    discarded = 0

    def on_done(name: str, record: dict) -> None:
        nonlocal discarded
        discarded += int(record["attempt"])
        bar.set_postfix_str(f"{name} seed {record['seed']} ({record['frames']} frames)")
        bar.update()

    started = time.perf_counter()
    try:
        if workers == 1 or len(pending) <= 1:
            run_jobs(pending, settings, shards, on_done)
        else:
            _run_in_workers(pending, settings, shards, min(workers, len(pending)), on_done)
    finally:
        bar.close()
        if cache:
            _fill_cache(cache, shards, jobs)  # also after an interruption: finished episodes are kept
    generation_s = time.perf_counter() - started
    merge_started = time.perf_counter()
    merge_shards(root, staging, settings, repo_id)
    merge_s = time.perf_counter() - merge_started
    return {
        "root": str(root),
        "episodes": len(jobs),
        "new_episodes": len(pending),
        "reused_episodes": len(reused),
        "discarded_attempts": discarded,
        "generation_seconds": generation_s,
        "merge_seconds": merge_s,
        "seconds": generation_s + merge_s,
        "demos_per_minute": len(pending) / max(generation_s + merge_s, 1e-9) * 60.0,
        "already_complete": False,
    }
