"""Video prompts for every kitchen task: one robot prompt and one human prompt per task.

MimicPlay's controller gets its goals at test time from a prompt video of the task (paper Sec. 3.3),
recorded by a robot or by a human. `mimicplay-generate prompts --root DIR` writes, for every task of
the registry (trained and unseen):

- `DIR/robot/`: the scripted expert performing the task, in the robot-demo schema of
  `mimicplay-generate robot-demos` (`dataset_io.robot_demo_features`: three cameras, state,
  effector, action, subgoals completed), from seeds disjoint from any training demo (`prompt_seed`);
- `DIR/human/`: the simulated hand performing the task's subgoals in order, in the human-play
  schema (two cameras, effector, validity, confidence).

Decision: two datasets, not one with a per-episode "prompt source" field. The two sources have
different feature sets (a human has no wrist camera, proprioception or actions) and LeRobot gives
every frame of a dataset the same features; the policy reads one prompt dataset
(`--policy.prompt_dataset_root=DIR/robot` or `DIR/human`) and finds a task's episode by its task
string, so either folder serves. Each folder's `meta/mimicplay.json` (kind `prompts`) records per
episode the task name, task string, seed and `prompt_source`.

Only prompts that complete the whole task in order (the env's subgoal tracker) are kept; a failed
attempt is discarded and retried with the next seed, deterministically. Tasks already present are
skipped, so an interrupted run resumes.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_mimicplay.datagen.versions import PROMPTS_VERSION
from lerobot_mimicplay.constants import (
    CAMERA_LEFT,
    CAMERA_RIGHT,
    CAMERA_WRIST,
    DATA_KIND_PROMPTS,
    OBS_EFFECTOR_POSITION,
    OBS_EFFECTOR_VALID,
    OBS_IMAGE_LEFT,
    OBS_IMAGE_RIGHT,
    OBS_IMAGE_WRIST,
    OBS_ROBOT_STATE,
    ROBOT_ACTION,
)

PROMPT_SOURCES = ("robot", "human")
PROMPT_SEED_BASE = 1_000_000  # prompt scenes come from seeds at and above this (docs/architecture.md)
GENERATOR_VERSION = PROMPTS_VERSION  # datagen/versions.py says when and why it changed


@dataclass(frozen=True)
class PromptSettings:
    seed: int = 0
    tasks: tuple[str, ...] = field(default_factory=tuple)  # empty: every task of the registry
    image_size: tuple[int, int] = (84, 84)
    speed_factor: float = 3.0  # human prompts: the human is this much faster than the robot expert
    robot: str = "parked"  # human prompts: the robot parked or absent, as in human play
    max_attempts: int = 5
    max_robot_steps: int = 1500

    def task_names(self) -> list[str]:
        from lerobot_mimicplay.envs.tasks import TASK_NAMES, parse_task_list

        return parse_task_list(self.tasks) if self.tasks else list(TASK_NAMES)

    def identity(self, source: str) -> dict[str, Any]:
        """What must match to append to an existing prompt dataset (the task list may grow)."""
        identity = {"seed": self.seed, "image_size": list(self.image_size), "generator_version": GENERATOR_VERSION}
        if source == "human":
            identity.update(speed_factor=self.speed_factor, robot=self.robot)
        return identity


def prompt_seed(base_seed: int, task_index: int, attempt: int) -> int:
    """Seed of a prompt attempt: far above the seeds of training demos, unique per task and attempt."""
    return PROMPT_SEED_BASE * (1 + int(base_seed)) + 1000 * int(task_index) + int(attempt)


def robot_prompt_features(height: int, width: int, use_videos: bool = True) -> dict[str, dict]:
    """Robot prompts have exactly the robot demos' features (`datagen/dataset_io.py`)."""
    from lerobot_mimicplay.datagen.dataset_io import robot_demo_features

    return robot_demo_features(height, width, use_videos)


def _stereo_calibration(env):
    from lerobot_mimicplay.hand_tracking.calibration import CameraCalibration, StereoCalibration

    cams = env.camera_calibration()
    return StereoCalibration(*(CameraCalibration(c.width, c.height, c.K, c.dist, c.T_world_camera)
                               for c in (cams[CAMERA_LEFT], cams[CAMERA_RIGHT])))


def _present_tasks(writer) -> set[str]:
    return {record.get("task_name") for record in writer.meta.get("episodes", [])}


def record_robot_prompts(root: Path, settings: PromptSettings, use_videos: bool, tick: Callable[[], None],
                         repo_id: str) -> list[dict[str, Any]]:
    from lerobot_mimicplay.datagen.dataset_io import SUBGOALS_COMPLETED
    from lerobot_mimicplay.datagen.expert import run_expert_episode
    from lerobot_mimicplay.datagen.human_dataset import ContractDatasetWriter
    from lerobot_mimicplay.envs.kitchen_env import CONTROL_HZ, MimicPlayKitchenEnv
    from lerobot_mimicplay.envs.tasks import get_task, task_index

    height, width = settings.image_size
    results = []
    writer = None
    env = None
    try:
        for task in settings.task_names():
            env = MimicPlayKitchenEnv(task, observation_height=height, observation_width=width,
                                      episode_length=settings.max_robot_steps)
            if writer is None:
                writer = ContractDatasetWriter(
                    root, repo_id=repo_id, fps=CONTROL_HZ, image_size=settings.image_size,
                    calibration=_stereo_calibration(env), source="robot", settings=settings.identity("robot"),
                    use_videos=use_videos, kind=DATA_KIND_PROMPTS,
                    features=robot_prompt_features(height, width, use_videos), extra_meta={"prompt_source": "robot"},
                )
            if task in _present_tasks(writer):
                env.close()
                tick()
                continue
            description = get_task(task).description
            for attempt in range(settings.max_attempts):
                seed = prompt_seed(settings.seed, task_index(task), attempt)

                def on_step(obs, action, info, description=description):
                    writer.add_raw_frame({
                        SUBGOALS_COMPLETED: np.array([len(info["completed_subgoals"])], np.int64),
                        OBS_IMAGE_LEFT: obs["pixels"][CAMERA_LEFT],
                        OBS_IMAGE_RIGHT: obs["pixels"][CAMERA_RIGHT],
                        OBS_IMAGE_WRIST: obs["pixels"][CAMERA_WRIST],
                        OBS_ROBOT_STATE: np.asarray(obs["agent_pos"], np.float32),
                        OBS_EFFECTOR_POSITION: np.asarray(obs["effector_position"], np.float32),
                        OBS_EFFECTOR_VALID: np.ones(1, np.float32),
                        ROBOT_ACTION: np.asarray(action, np.float32),
                        "task": description,
                    })

                summary = run_expert_episode(env, seed, max_steps=settings.max_robot_steps, on_step=on_step)
                if summary["is_success"]:
                    writer.save_episode({"task_name": task, "task": description, "seed": seed,
                                         "prompt_source": "robot", "attempt": attempt,
                                         "completed_at_step": summary["completed_at_step"]})
                    results.append({"task": task, "source": "robot", "seed": seed, "frames": summary["num_steps"]})
                    break
                writer.discard_episode()
            else:
                results.append({"task": task, "source": "robot", "failed": True})
            env.close()
            env = None
            tick()
    finally:
        if env is not None:
            env.close()
        if writer is not None:
            writer.close()
    return results


def perform_task_by_hand(scene, task: str, rng: np.random.Generator, speed_factor: float,
                         on_frame: Callable) -> dict[str, Any]:
    """The simulated hand performs `task`'s subgoals in order; returns the env's progress verdict."""
    from lerobot_mimicplay.datagen.human_motion import HumanSpeeds, hold
    from lerobot_mimicplay.datagen.human_primitives import Primitive, front_grasp_rot, plan_primitive
    from lerobot_mimicplay.envs.tasks import SubgoalTracker, get_task

    spec = get_task(task)
    speeds = HumanSpeeds(factor=speed_factor)
    scene.reset(rng, front_grasp_rot())
    tracker = SubgoalTracker(spec)
    tracker.reset(scene.object_state())

    def record(frame):
        tracker.update(scene.object_state(), scene.frames)
        on_frame(frame)

    limit = 10_000
    scene.run(hold(scene.hand_pose(), 0.3, rng, label="start"), record, limit)
    for subgoal in spec.subgoals:
        for segment in plan_primitive(scene, Primitive(subgoal), speeds, rng):
            scene.run(segment, record, limit)
        scene.run(hold(scene.hand_pose(), rng.uniform(0.1, 0.3), rng, label="pause"), record, limit)
    return {"is_success": tracker.is_success, "completed_subgoals": list(tracker.completed),
            "completed_at_frame": list(tracker.completed_at_step), "frames": scene.frames}


def record_human_prompts(root: Path, settings: PromptSettings, use_videos: bool, tick: Callable[[], None],
                         repo_id: str) -> list[dict[str, Any]]:
    from lerobot_mimicplay.datagen.human_dataset import HumanPlayDatasetWriter
    from lerobot_mimicplay.datagen.human_scene import HumanPlayScene
    from lerobot_mimicplay.envs.tasks import get_task, task_index

    scene = HumanPlayScene(settings.image_size, robot=settings.robot)
    results = []
    try:
        writer = HumanPlayDatasetWriter(root, repo_id=repo_id, fps=scene.fps, image_size=settings.image_size,
                                        calibration=scene.calibration(), source="human",
                                        settings=settings.identity("human"), use_videos=use_videos,
                                        kind=DATA_KIND_PROMPTS)
        writer.update_meta(prompt_source="human")
        try:
            for task in settings.task_names():
                if task in _present_tasks(writer):
                    tick()
                    continue
                description = get_task(task).description
                for attempt in range(settings.max_attempts):
                    seed = prompt_seed(settings.seed, task_index(task), attempt)
                    rng = np.random.default_rng(seed)

                    def on_frame(frame, description=description):
                        writer.add_frame(frame.images[CAMERA_LEFT], frame.images[CAMERA_RIGHT], frame.grasp_point,
                                         True, 1.0, task=description)

                    verdict = perform_task_by_hand(scene, task, rng, settings.speed_factor, on_frame)
                    if verdict["is_success"]:
                        writer.save_episode({"task_name": task, "task": description, "seed": seed,
                                             "prompt_source": "human", "attempt": attempt,
                                             "completed_at_frame": verdict["completed_at_frame"]})
                        results.append({"task": task, "source": "human", "seed": seed, "frames": verdict["frames"]})
                        break
                    writer.discard_episode()
                else:
                    results.append({"task": task, "source": "human", "failed": True})
                tick()
        finally:
            writer.close()
    finally:
        scene.close()
    return results


def generate_prompts(root: str | Path, settings: PromptSettings, sources: tuple[str, ...] = PROMPT_SOURCES,
                     use_videos: bool = True, repo_id_prefix: str = "local/prompts",
                     progress: Callable[[int], Any] | None = None) -> list[dict[str, Any]]:
    """Write `root/robot` and/or `root/human`; returns one result per (source, task)."""
    unknown = [s for s in sources if s not in PROMPT_SOURCES]
    if unknown:
        raise ValueError(f"Unknown prompt sources {unknown}; choose from {PROMPT_SOURCES}.")
    root = Path(root)
    tasks = settings.task_names()
    bar = progress(len(tasks) * len(sources)) if progress else None

    def tick() -> None:
        if bar is not None:
            bar.update(1)

    results = []
    try:
        if "robot" in sources:
            results += record_robot_prompts(root / "robot", settings, use_videos, tick, f"{repo_id_prefix}_robot")
        if "human" in sources:
            results += record_human_prompts(root / "human", settings, use_videos, tick, f"{repo_id_prefix}_human")
    finally:
        if bar is not None:
            bar.close()
    return results


# ---- `mimicplay-generate prompts` ---------------------------------------------------------------

def add_prompts_arguments(parser) -> None:
    parser.add_argument("--root", type=Path, required=True, help="folder for robot/ and human/ prompt datasets")
    parser.add_argument("--tasks", default="", help="comma-separated task names (default: all, trained and unseen)")
    parser.add_argument("--sources", default="robot,human", help="which prompts: robot, human or both")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--image-size", type=int, default=84, help="square image size (the training data's)")
    parser.add_argument("--speed-factor", type=float, default=3.0, help="human prompts: human / robot expert speed")
    parser.add_argument("--robot", choices=("parked", "absent"), default="parked", help="human prompts: the robot's place")
    parser.add_argument("--repo-id-prefix", default="local/prompts")
    parser.add_argument("--images", action="store_true", help="store PNG frames instead of videos")


def run_prompts(args) -> int:
    from tqdm import tqdm

    from lerobot_mimicplay.datagen.human_dataset import DatasetSettingsError

    try:
        settings = PromptSettings(seed=args.seed, tasks=tuple(t for t in args.tasks.split(",") if t.strip()),
                                  image_size=(args.image_size, args.image_size), speed_factor=args.speed_factor,
                                  robot=args.robot)
        tasks = settings.task_names()
        sources = tuple(s.strip() for s in args.sources.split(",") if s.strip())
        print(f"prompts for {len(tasks)} tasks ({', '.join(tasks)}) from {', '.join(sources)} -> {args.root}")
        results = generate_prompts(args.root, settings, sources, use_videos=not args.images,
                                   repo_id_prefix=args.repo_id_prefix,
                                   progress=lambda total: tqdm(total=total, desc="prompts", unit="prompt"))
    except (DatasetSettingsError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; prompts saved so far are kept. Run the same command again to resume.", file=sys.stderr)
        return 130
    failed = [f"{r['source']}:{r['task']}" for r in results if r.get("failed")]
    for r in results:
        if not r.get("failed"):
            print(f"  {r['source']:>5} {r['task']}: {r['frames']} frames (seed {r['seed']})")
    if failed:
        print(f"error: no successful prompt after {settings.max_attempts} attempts for {failed}", file=sys.stderr)
        return 1
    return 0
