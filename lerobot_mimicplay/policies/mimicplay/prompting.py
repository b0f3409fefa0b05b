"""Video prompting at inference (paper Sec. 3.3 "Video prompting", appendix "Video prompting").

A prompt dataset holds task videos (robot teleoperation or human play) tagged with LeRobot task
strings. At each control step the planner gets its goal image from the prompt of the episode's
task, and the prompt index follows the robot's progress the way the authors' release does:

1. `progress` is the prompt frame matched to the robot so far (starts at 0);
2. each step, among the prompt frames [progress, progress + window) the one whose effector
   position is nearest to the robot's effector becomes the new `progress` (frames whose effector
   is invalid, e.g. lost hand tracking, are skipped);
3. when the nearest frame stays the current one for more than `max_wait` steps in a row, progress
   advances by one frame anyway (a bounded wait: a robot stuck short of the prompt's motion does
   not freeze the goal forever);
4. the goal is the frame `goal_gap` after `progress`, clamped to the prompt's last frame.

Differences from the release, on purpose: the wait counter restarts whenever the robot makes
progress (the release only resets it after a forced advance), and progress is updated with the
current observation *before* the goal is chosen, so the goal reacts within the same step.

"fixed_rate" mode is the paper's text instead: the goal starts `goal_gap` frames in and advances
one frame per step whatever the robot does.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import Tensor

from lerobot_mimicplay.policies.common.frames import DatasetFrames


class UnknownTaskError(KeyError):
    """A task string with no prompt video in the prompt dataset."""

    def __str__(self) -> str:  # KeyError would print the message in quotes
        return str(self.args[0])


def normalise_task(task: str) -> str:
    """Case- and whitespace-insensitive form used to match env task strings to prompt tasks."""
    return re.sub(r"\s+", " ", task.strip().lower())


class PromptLibrary:
    """The prompt videos of one dataset, found by task string."""

    def __init__(
        self,
        root: str | Path,
        repo_id: str | None,
        image_keys: list[str],
        effector_key: str,
        effector_valid_key: str | None = None,
        video_backend: str | None = None,
    ) -> None:
        self.image_keys = list(image_keys)
        self.effector_key = effector_key
        info_features = _dataset_features(Path(root))
        self._valid_key = effector_valid_key if effector_valid_key in info_features else None
        lowdim = (effector_key,) + ((self._valid_key,) if self._valid_key else ())
        self.frames = DatasetFrames(root, repo_id, lowdim, video_backend)
        missing = [key for key in self.image_keys if key not in self.frames.meta.camera_keys]
        if missing:
            raise ValueError(f"Prompt dataset '{self.frames.root}' lacks the cameras {missing} the planner needs.")
        episodes = self.frames.meta.episodes
        self._episode_tasks: list[tuple[int, list[str]]] = [
            (int(episode), list(tasks)) for episode, tasks in zip(episodes["episode_index"], episodes["tasks"])
        ]
        # Prompts from `mimicplay-generate prompts` carry the task description as LeRobot's task string
        # and the short task name (`task_2`) in meta/mimicplay.json: both find the episode.
        self._episode_names = _episode_task_names(Path(root))

    @property
    def root(self) -> Path:
        return self.frames.root

    def known_tasks(self) -> list[str]:
        return sorted({task for _, tasks in self._episode_tasks for task in tasks} | set(self._episode_names.values()))

    def episode_for(self, task: str) -> int:
        """The first episode whose task list contains `task` (exact, then case/space-insensitive)."""
        for matches in (lambda t: t == task, lambda t: normalise_task(t) == normalise_task(task)):
            for episode, tasks in self._episode_tasks:
                name = self._episode_names.get(episode)
                if any(matches(t) for t in tasks) or (name is not None and matches(name)):
                    return episode
        raise UnknownTaskError(
            f"No prompt video for task '{task}' in prompt dataset '{self.root}'. Known tasks: {self.known_tasks()}. "
            "Record a prompt for it (`mimicplay-generate prompts`) or point `--policy.prompt_dataset_root` at "
            "a prompt dataset that has one."
        )

    def task_strings(self, episode: int) -> list[str]:
        """The task strings of a prompt episode, and its task name where the dataset records one."""
        tasks = next((list(t) for e, t in self._episode_tasks if e == episode), [])
        name = self._episode_names.get(episode)
        return tasks + ([name] if name is not None else [])

    def frame_indices(self, episode: int) -> Tensor:
        start, end = self.frames.episode_bounds(torch.tensor([episode]))
        return torch.arange(int(start[0]), int(end[0]))

    def effector_path(self, episode: int) -> tuple[Tensor, Tensor]:
        """(L, 3) effector positions of the prompt episode and (L,) validity."""
        index = self.frame_indices(episode)
        path = self.frames.lowdim(self.effector_key, index)
        if self._valid_key is None:
            return path, torch.ones(len(index), dtype=torch.bool)
        return path, self.frames.lowdim(self._valid_key, index)[:, 0] > 0.5

    def images(self, key: str, episode: int) -> Tensor:
        return self.frames.images(key, self.frame_indices(episode))

    def pace(self, demo_lengths: dict[str, float]) -> float | None:
        """The mean `prompt_time_scale` of this library's episodes whose task the training demos
        have: how fast its demonstrator works against the robot demos (about 1/3 for the sim hand).
        It stands in for an episode of a task the demos lack (an unseen task), whose own scale is
        unknown; None if no episode's task is among the demos'."""
        scales = []
        for episode, _ in self._episode_tasks:
            scale = prompt_time_scale(self.task_strings(episode), len(self.frame_indices(episode)), demo_lengths)
            if scale is not None:
                scales.append(scale)
        return sum(scales) / len(scales) if scales else None


@dataclass
class PromptProgress:
    """Where one env is in its prompt video; see the module docstring for the rule."""

    effector_path: Tensor  # (L, 3)
    valid: Tensor  # (L,) bool
    mode: str = "progress"
    goal_gap: int = 100
    search_window: int = 30
    max_wait: int = 5
    episode: int = -1  # the prompt dataset's episode this progress is in
    time_scale: float = 1.0  # prompt length / demos' length (< 1: a faster prompt) the gap, window and wait follow
    progress: int = 0
    waited: int = 0
    steps: int = 0
    history: list[int] = field(default_factory=list)

    @property
    def length(self) -> int:
        return len(self.effector_path)

    def next_goal(self, effector: Tensor) -> int:
        """Advance with the robot's effector position (3,) and return this step's goal frame."""
        last = self.length - 1
        if self.mode == "fixed_rate":
            goal = min(self.goal_gap + self.steps, last)
        else:
            lo, hi = self.progress, min(self.progress + self.search_window, self.length)
            distance = torch.linalg.vector_norm(self.effector_path[lo:hi] - effector.to(self.effector_path), dim=-1)
            distance = torch.where(self.valid[lo:hi], distance, torch.full_like(distance, float("inf")))
            best = lo + int(distance.argmin()) if torch.isfinite(distance).any() else lo
            if best > self.progress:
                self.progress, self.waited = best, 0
            else:
                self.waited += 1
                if self.waited > self.max_wait:
                    self.progress, self.waited = min(self.progress + 1, last), 0
            goal = min(self.progress + self.goal_gap, last)
        self.steps += 1
        self.history.append(goal)
        return goal


def _episode_task_names(root: Path) -> dict[int, str]:
    """{episode index: task name} from the `episodes` records of meta/mimicplay.json, where present."""
    import json

    from lerobot_mimicplay.constants import MIMICPLAY_META_FILE

    meta = root / MIMICPLAY_META_FILE
    records = json.loads(meta.read_text()).get("episodes", []) if meta.is_file() else []
    return {int(r["episode_index"]): str(r["task_name"]) for r in records if "episode_index" in r and "task_name" in r}


def _dataset_features(root: Path) -> dict:
    import json

    info = root / "meta" / "info.json"
    return json.loads(info.read_text()).get("features", {}) if info.is_file() else {}


def prompt_time_scale(prompt_tasks: list[str], prompt_length: int, demo_lengths: dict[str, float]) -> float | None:
    """prompt length / mean training-demo length of the same task (matched like `episode_for`), or
    None when no training task matches."""
    wanted = {normalise_task(t) for t in prompt_tasks}
    for task, length in demo_lengths.items():
        if normalise_task(task) in wanted and length > 0:
            return prompt_length / length
    return None

