"""Simulated human play in the kitchen -> a human-play LeRobotDataset (`mimicplay-generate human-play`).

Play, not tasks: the hand picks what to do next at random among the kitchen's subgoals ("do" what is
not done, "undo" what is), idles and explores in between, and never stops for a task boundary. The
choice of the next subgoal favours transitions (previous subgoal -> next) seen least so far in the
episode, so play covers the orderings no trained robot task contains; every episode's subgoal
sequence and transitions are recorded in `meta/mimicplay.json`.

Amount: by default the paper's 10 minutes of play at the recording rate (20 Hz, 12 000 frames),
cut into episodes of `episode_seconds` (uncut within an episode; each starts from a fresh random
initial state); `fraction` scales it (0.5 for the paper's 50% ablation; the episodes of a 50%
dataset are the first half of the full one). Episode i is generated from seed (seed, i) alone, so a
run is deterministic, and an interrupted run resumes at the first missing episode.
"""

from __future__ import annotations

import sys
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_mimicplay.datagen.versions import HUMAN_PLAY_VERSION
from lerobot_mimicplay.constants import CAMERA_LEFT, CAMERA_RIGHT

GENERATOR_VERSION = HUMAN_PLAY_VERSION  # datagen/versions.py says when and why it changed


@dataclass(frozen=True)
class HumanPlaySettings:
    seed: int = 0
    minutes: float = 10.0  # the paper's amount of play per scene
    fraction: float = 1.0  # of `minutes`; 0.5 = the 50% ablation
    episode_seconds: float = 120.0
    fps: int = 20
    image_size: tuple[int, int] = (84, 84)  # (height, width), the robot data's default
    speed_factor: float = 3.0  # the human is this many times faster than the robot expert
    robot: str = "parked"  # "parked" out of the objects' way, or "absent"
    idle_probability: float = 0.12
    explore_probability: float = 0.18
    undo_weight: float = 0.35  # relative weight of undoing a done subgoal vs doing one not done

    def __post_init__(self) -> None:
        if self.minutes <= 0 or not 0 < self.fraction <= 1:
            raise ValueError(f"minutes must be > 0 and fraction in (0, 1], got {self.minutes} and {self.fraction}.")
        if self.episode_seconds <= 0 or self.fps <= 0:
            raise ValueError("episode_seconds and fps must be positive.")
        if self.idle_probability + self.explore_probability >= 1:
            raise ValueError("idle_probability + explore_probability must leave room for manipulation (< 1).")

    @property
    def total_frames(self) -> int:
        return int(round(self.minutes * 60.0 * self.fraction * self.fps))

    @property
    def episode_frames(self) -> list[int]:
        """Frames per episode: full episodes, then the remainder."""
        per = max(1, int(round(self.episode_seconds * self.fps)))
        total = self.total_frames
        return [per] * (total // per) + ([total % per] if total % per else [])

    def as_settings(self) -> dict[str, Any]:
        return {**asdict(self), "image_size": list(self.image_size), "generator_version": GENERATOR_VERSION}


def episode_rng(seed: int, episode: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(episode)]))


class PlayChooser:
    """Picks the next activity: idle, explore, or a subgoal primitive (favouring new transitions)."""

    def __init__(self, settings: HumanPlaySettings) -> None:
        self.settings = settings
        self.transitions: Counter[tuple[str, str]] = Counter()
        self.last_subgoal: str | None = None

    def choose(self, state, rng: np.random.Generator):
        from lerobot_mimicplay.datagen.human_primitives import available_primitives

        r = rng.random()
        s = self.settings
        if r < s.idle_probability:
            return "idle"
        if r < s.idle_probability + s.explore_probability:
            return "explore"
        candidates = available_primitives(state)
        weights = []
        for primitive in candidates:
            if primitive.undo:
                weights.append(s.undo_weight)
            else:
                weights.append(1.0 / (1.0 + self.transitions[(self.last_subgoal, primitive.subgoal)]))
        weights = np.asarray(weights) / np.sum(weights)
        return candidates[int(rng.choice(len(candidates), p=weights))]

    def record(self, primitive) -> None:
        if primitive.undo:
            return
        if self.last_subgoal is not None and self.last_subgoal != primitive.subgoal:
            self.transitions[(self.last_subgoal, primitive.subgoal)] += 1
        self.last_subgoal = primitive.subgoal


def play_episode(scene, settings: HumanPlaySettings, rng: np.random.Generator, frames: int,
                 on_frame: Callable) -> dict[str, Any]:
    """Run one uncut stretch of play of `frames` frames; returns the episode's record."""
    from lerobot_mimicplay.datagen.human_motion import HumanSpeeds
    from lerobot_mimicplay.datagen.human_primitives import front_grasp_rot, plan_explore, plan_idle, plan_primitive
    from lerobot_mimicplay.envs.tasks import SUBGOALS

    speeds = HumanSpeeds(factor=settings.speed_factor)
    scene.reset(rng, front_grasp_rot())
    chooser = PlayChooser(settings)
    activities: list[dict[str, Any]] = []
    completed: list[str] = []
    running = True
    while running:
        choice = chooser.choose(scene.object_state(), rng)
        start = scene.frames
        if choice == "idle":
            segments, name = plan_idle(scene, rng), "idle"
        elif choice == "explore":
            segments, name = plan_explore(scene, rng, speeds), "explore"
        else:
            segments, name = plan_primitive(scene, choice, speeds, rng), choice.name
        for segment in segments:
            running = scene.run(segment, on_frame, frames)
            if not running:
                break
        entry: dict[str, Any] = {"activity": name, "start_frame": int(start), "end_frame": int(scene.frames)}
        if choice not in ("idle", "explore"):
            done = SUBGOALS[choice.subgoal].is_done(scene.object_state())
            entry["achieved"] = bool(done != choice.undo) if running else None
            if running:
                chooser.record(choice)
                if entry["achieved"] and not choice.undo:
                    completed.append(choice.subgoal)
        activities.append(entry)
    if scene.hand.holding is not None:
        scene.hand.release()
    transitions = [f"{a}->{b}" for a, b in zip(completed[:-1], completed[1:], strict=True) if a != b]
    return {"activities": activities, "subgoal_sequence": completed, "transitions": transitions}


def untrained_transitions(transitions: list[str]) -> list[str]:
    """The episode's transitions that no trained robot task contains."""
    from lerobot_mimicplay.envs.tasks import trained_transitions

    trained = {f"{a}->{b}" for a, b in trained_transitions()}
    return sorted({t for t in transitions if t not in trained})


def generate_human_play(root: str | Path, settings: HumanPlaySettings, repo_id: str = "local/human_play_sim",
                        use_videos: bool = True, progress: Callable[[int, int], Any] | None = None) -> dict[str, Any]:
    """Create or resume the dataset at `root`; returns a summary. `progress(total, initial)` -> tqdm-like bar."""
    from lerobot_mimicplay.datagen.human_dataset import HumanPlayDatasetWriter
    from lerobot_mimicplay.datagen.human_scene import HumanPlayScene

    scene = HumanPlayScene(settings.image_size, settings.fps, robot=settings.robot)
    try:
        writer = HumanPlayDatasetWriter(
            root, repo_id=repo_id, fps=settings.fps, image_size=settings.image_size,
            calibration=scene.calibration(), source="sim", settings=settings.as_settings(), use_videos=use_videos,
            robot_type=None,
        )
        plan = settings.episode_frames
        done = writer.num_episodes
        if done > len(plan):
            writer.close()
            raise ValueError(f"'{root}' holds {done} episodes, more than these settings make ({len(plan)}).")
        bar = progress(sum(plan), sum(plan[:done])) if progress else None
        try:
            for episode in range(done, len(plan)):
                def on_frame(frame, bar=bar):
                    writer.add_frame(frame.images[CAMERA_LEFT], frame.images[CAMERA_RIGHT], frame.grasp_point, True, 1.0)
                    if bar is not None:
                        bar.update(1)

                record = play_episode(scene, settings, episode_rng(settings.seed, episode), plan[episode], on_frame)
                record["seed"] = [settings.seed, episode]
                record["untrained_transitions"] = untrained_transitions(record["transitions"])
                writer.save_episode(record)
        finally:
            if bar is not None:
                bar.close()
            writer.close()
        return summarise(writer.meta)
    finally:
        scene.close()


def summarise(meta: dict[str, Any]) -> dict[str, Any]:
    episodes = meta.get("episodes", [])
    transitions = sorted({t for e in episodes for t in e.get("transitions", [])})
    untrained = sorted({t for e in episodes for t in e.get("untrained_transitions", [])})
    subgoals = Counter(s for e in episodes for s in e.get("subgoal_sequence", []))
    return {
        "episodes": len(episodes),
        "frames": int(sum(e.get("frames", 0) for e in episodes)),
        "subgoals_completed": dict(subgoals),
        "distinct_transitions": len(transitions),
        "untrained_transitions": untrained,
    }


def _minutes_label(settings: HumanPlaySettings) -> str:
    return f"{settings.total_frames / settings.fps / 60:.1f} min ({settings.total_frames} frames at {settings.fps} Hz)"


# ---- `mimicplay-generate human-play` -------------------------------------------------------------

def add_human_play_arguments(parser) -> None:
    parser.add_argument("--root", type=Path, required=True, help="dataset folder to create or resume")
    parser.add_argument("--repo-id", default="local/human_play_sim", help="LeRobot repo id recorded in the dataset")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--minutes", type=float, default=10.0, help="minutes of play at the recording rate (paper: 10)")
    parser.add_argument("--fraction", type=float, default=1.0, help="share of --minutes to make (0.5: the 50%% ablation)")
    parser.add_argument("--episode-seconds", type=float, default=120.0, help="length of each uncut stretch of play")
    parser.add_argument("--fps", type=int, default=20, help="recording rate (the robot data's control rate)")
    parser.add_argument("--image-size", type=int, default=84, help="square image size of both views")
    parser.add_argument("--speed-factor", type=float, default=3.0, help="human speed / robot expert speed")
    parser.add_argument("--robot", choices=("parked", "absent"), default="parked", help="robot parked out of the way, or removed")
    parser.add_argument("--images", action="store_true", help="store PNG frames instead of videos")


def run_human_play(args) -> int:
    from tqdm import tqdm

    from lerobot_mimicplay.datagen.human_dataset import DatasetSettingsError

    try:
        settings = HumanPlaySettings(seed=args.seed, minutes=args.minutes, fraction=args.fraction,
                                     episode_seconds=args.episode_seconds, fps=args.fps,
                                     image_size=(args.image_size, args.image_size), speed_factor=args.speed_factor,
                                     robot=args.robot)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"human play: {_minutes_label(settings)} in {len(settings.episode_frames)} episodes -> {args.root}")

    def progress(total: int, initial: int):
        return tqdm(total=total, initial=initial, desc="human play", unit="frame", dynamic_ncols=True)

    try:
        summary = generate_human_play(args.root, settings, repo_id=args.repo_id, use_videos=not args.images,
                                      progress=progress)
    except (DatasetSettingsError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; the episodes saved so far are kept. Run the same command again to resume.", file=sys.stderr)
        return 130
    print(f"{summary['episodes']} episodes, {summary['frames']} frames; subgoals completed {summary['subgoals_completed']}; "
          f"{summary['distinct_transitions']} distinct transitions, untrained ones: {summary['untrained_transitions']}")
    return 0

