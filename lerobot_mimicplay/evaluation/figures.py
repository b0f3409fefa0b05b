"""The figures of the kitchen study (issue 6, "Evidence"; paper Fig. 6): shared pieces and index.

One module per figure, each importable on its own:

- `evaluation/plots.py`: `results_bar_chart` (kitchen.png beside kitchen.json / kitchen.md);
- `evaluation/plans.py`: decoded latent plans projected onto both cameras (Fig. 6a);
- `evaluation/embeddings.py`: t-SNE of latent plans by task (Fig. 6b), of visual features by domain
  with / without KL (Fig. 7), and the kNN domain-mixing score;
- `evaluation/rollouts.py`: rollout | prompt GIFs from `lerobot-eval` videos.

This module holds what they share: the lazy matplotlib import (matplotlib and scikit-learn are the
optional `study` extra, so the study runner and the policies never need them), loading a planner
checkpoint for inspection, and reading frames of a project dataset. `benchmarks/kitchen_figures.py`
is the command that draws them all from the study's work dir.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

STUDY_EXTRA_HINT = "pip install 'lerobot_policy_mimicplay[study]'"


class FigureDependencyError(ImportError):
    """matplotlib or scikit-learn (the `study` extra) is not installed."""


def require(module: str) -> Any:
    """Import an optional figure dependency, or fail naming the extra that provides it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise FigureDependencyError(
            f"The study figures need {module.split('.')[0]}, which is not installed: {STUDY_EXTRA_HINT}"
        ) from err


def new_figure(width_in: float, height_in: float, dpi: int = 100) -> Any:
    """A matplotlib Figure drawn off-screen (Agg), without pyplot's global state: the figures are
    written from long-running commands and tests, where a GUI backend or leaked figures would hurt."""
    figure_module = require("matplotlib.figure")
    backend = require("matplotlib.backends.backend_agg")
    figure = figure_module.Figure(figsize=(width_in, height_in), dpi=dpi)
    backend.FigureCanvasAgg(figure)
    return figure


def save_figure(figure: Any, out_path: str | Path) -> Path:
    """Write a figure as PNG at its own size (no tight bbox: sizes stay predictable)."""
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out_path, format="png")
    return out_path


# ------------------------------------------------------------------------------------- planners
def load_planner(path: str | Path) -> Any:
    """A trained `MimicPlayPlannerPolicy` in eval mode on the CPU, from its `pretrained_model/` folder
    (or the lerobot-train output holding it).

    The planner's pre-processor is LeRobot's default pipeline with identity normalisation for images
    and the effector (its config refuses anything else), so inputs are [0, 1] float images and the
    effector in world metres, and trajectories come out in world metres: the dataset's frame.
    """
    from lerobot.configs import NormalizationMode

    from lerobot_mimicplay.hub import require_local_checkpoint
    from lerobot_mimicplay.policies.mimicplay_planner.modeling_mimicplay_planner import MimicPlayPlannerPolicy

    folder = require_local_checkpoint(path, "planner checkpoint")
    config = json.loads((folder / "config.json").read_text())
    if config.get("type") != "mimicplay_planner":
        raise ValueError(
            f"'{folder}' is a '{config.get('type')}' checkpoint, not a mimicplay_planner one: pass the planner's "
            "pretrained_model/ folder (the study's runs/METHOD/seed_S/planner/checkpoints/last/pretrained_model)."
        )
    policy = MimicPlayPlannerPolicy.from_pretrained(folder)
    for kind in ("VISUAL", "STATE"):
        mode = NormalizationMode(policy.config.normalization_mapping.get(kind, NormalizationMode.IDENTITY))
        if mode is not NormalizationMode.IDENTITY:
            raise ValueError(f"Planner '{folder}' normalises {kind} ({mode}); the figures assume identity.")
    return policy.to("cpu").eval()


# ------------------------------------------------------------------------------------- datasets
@dataclass
class FrameSource:
    """Frames, effector columns, tasks and calibration of one project dataset, by absolute index."""

    frames: Any  # policies.common.frames.DatasetFrames
    effector_key: str
    valid_key: str | None
    meta: dict[str, Any]  # meta/mimicplay.json
    # Decoded frames by (camera, indices): every planner variant is fed the same frames, and video
    # decoding (random access into AV1) costs more than encoding them.
    _decoded: dict[tuple[str, bytes], Any] = field(default_factory=dict, repr=False)

    @classmethod
    def open(cls, root: str | Path, effector_key: str, valid_key: str | None) -> FrameSource:
        from lerobot_mimicplay.constants import MIMICPLAY_META_FILE
        from lerobot_mimicplay.policies.common.frames import DatasetFrames

        root = Path(root).expanduser()
        if not (root / "meta" / "info.json").is_file():
            raise FileNotFoundError(
                f"No LeRobotDataset at '{root}' (no meta/info.json): pass a folder written by `mimicplay-generate` "
                "(robot-demos, human-play or prompts/robot, prompts/human)."
            )
        columns = json.loads((root / "meta" / "info.json").read_text()).get("features", {})
        valid_key = valid_key if valid_key in columns else None
        frames = DatasetFrames(root, None, (effector_key,) + ((valid_key,) if valid_key else ()))
        meta_file = root / MIMICPLAY_META_FILE
        meta = json.loads(meta_file.read_text()) if meta_file.is_file() else {}
        return cls(frames, effector_key, valid_key, meta)

    @property
    def root(self) -> Path:
        return self.frames.root

    @property
    def fps(self) -> int:
        return int(self.frames.meta.fps)

    def episode_ranges(self) -> list[tuple[int, int]]:
        """(first, one-past-last) absolute frame index of every episode."""
        episodes = self.frames.meta.episodes
        return list(zip((int(i) for i in episodes["dataset_from_index"]), (int(i) for i in episodes["dataset_to_index"])))

    def effector(self, index: np.ndarray) -> np.ndarray:
        import torch

        return self.frames.lowdim(self.effector_key, torch.as_tensor(index, dtype=torch.int64)).numpy()

    def valid(self, index: np.ndarray) -> np.ndarray:
        import torch

        if self.valid_key is None:
            return np.ones(np.shape(index), dtype=bool)
        column = self.frames.lowdim(self.valid_key, torch.as_tensor(index, dtype=torch.int64)).numpy()
        return column[..., 0] > 0.5

    def images(self, key: str, index: np.ndarray) -> Any:
        """float32 (N, 3, H, W) in [0, 1], as the planner was trained on (decoded once per request)."""
        import torch

        index = np.asarray(index, dtype=np.int64).reshape(-1)
        cache_key = (key, index.tobytes())
        if cache_key not in self._decoded:
            self._decoded[cache_key] = self.frames.images(key, torch.from_numpy(index))
        return self._decoded[cache_key]

    def tasks(self, index: np.ndarray) -> list[str]:
        """LeRobot task string of each frame."""
        import torch

        column = self.frames.dataset.hf_dataset.data.column("task_index").to_numpy()
        rows = self.frames.rows(torch.as_tensor(np.asarray(index).reshape(-1)))
        by_index = {int(i): str(t) for t, i in zip(self.frames.meta.tasks.index, self.frames.meta.tasks["task_index"])}
        return [by_index[int(column[row])] for row in rows]


def task_label(task_string: str) -> str:
    """The registry name of a kitchen task string (`task_1`, `unseen_easy`, ...), else the string."""
    from lerobot_mimicplay.envs.tasks import TASKS
    from lerobot_mimicplay.policies.mimicplay.prompting import normalise_task

    for name, spec in TASKS.items():
        if normalise_task(task_string) in (normalise_task(name), normalise_task(spec.description)):
            return name
    return task_string


def goal_index(index: np.ndarray, episode_end: np.ndarray, horizon: int) -> np.ndarray:
    """The goal frame `horizon` steps ahead, clamped to the episode's last frame (as in training)."""
    return np.minimum(np.asarray(index) + horizon, np.asarray(episode_end) - 1)


def episode_start_frames(ranges: list[tuple[int, int]], per_episode: int, within: int) -> tuple[np.ndarray, np.ndarray]:
    """Up to `per_episode` frame indices evenly over the first `within` frames of each episode
    (`ranges`: (first, one-past-last) per episode, in order), and the position in `ranges` of each:
    where the trained tasks start alike and only the goal tells them apart."""
    index, episode = [], []
    for number, (start, end) in enumerate(ranges):
        picks = np.unique(np.linspace(start, min(end, start + within) - 1, per_episode).round().astype(np.int64))
        index.append(picks)
        episode.append(np.full(len(picks), number))
    return np.concatenate(index), np.concatenate(episode)


def evenly_spaced_frames(source: FrameSource, count: int, horizon: int, min_future: int) -> list[tuple[int, int]]:
    """`count` (frame index, episode end) pairs spread over the dataset, from frames whose effector is
    known and whose goal `horizon` ahead and `min_future` future points lie inside the episode.

    Fewer rows than episodes: episodes spread evenly over the dataset (so over its tasks, which
    generated datasets store in blocks), row r at (r + 0.5) / count of its episode's usable frames
    (different phases of the task, never the idle first frame). More: every episode gives frames
    evenly spread over its usable range, episodes taken in turn."""
    usable: list[tuple[int, np.ndarray]] = []
    for start, end in source.episode_ranges():
        candidates = np.arange(start, max(start, end - max(horizon, min_future)))
        candidates = candidates[source.valid(candidates)] if len(candidates) else candidates
        if len(candidates):
            usable.append((end, candidates))
    if not usable:
        raise ValueError(
            f"No frame of '{source.root}' has {max(horizon, min_future)} frames left in its episode: its episodes are "
            "shorter than the goal horizon. Pass a smaller goal horizon or a dataset with longer episodes."
        )

    def at(candidates: np.ndarray, fraction: float) -> int:
        return int(candidates[int(round(fraction * (len(candidates) - 1)))])

    if count <= len(usable):
        chosen = np.unique(np.linspace(0, len(usable) - 1, count).round().astype(int))
        return [(at(usable[i][1], (r + 0.5) / len(chosen)), usable[i][0]) for r, i in enumerate(chosen)]
    per_episode = -(-count // len(usable))
    spread = [
        sorted({(at(candidates, (j + 0.5) / per_episode), end) for j in range(per_episode)}) for end, candidates in usable
    ]
    interleaved = [episode[j] for j in range(per_episode) for episode in spread if j < len(episode)]
    return interleaved[:count]


# ------------------------------------------------------------------------------ planner outputs
def check_planner_fits(policy: Any, source: FrameSource, name: str) -> None:
    """Refuse a dataset whose cameras or image size differ from what the planner was trained on."""
    for key in policy.config.image_keys:
        if key not in source.frames.meta.camera_keys:
            raise ValueError(f"Dataset '{source.root}' has no camera '{key}', which planner '{name}' needs.")
        data_hw = tuple(source.frames.meta.features[key]["shape"][:2])
        planner_hw = tuple(policy.config.input_features[key].shape[-2:])
        if data_hw != planner_hw:
            raise ValueError(
                f"Dataset '{source.root}' has {key} frames of {data_hw}, planner '{name}' was trained on {planner_hw}: "
                "use data generated at the planner's image size (`--image-size`)."
            )


def encode_frames(policy: Any, source: FrameSource, index: np.ndarray, chunk: int = 64) -> Any:
    """Per-view visual features (N, V, F) of frames, the planner's encoders in eval mode."""
    import torch

    parts = []
    with torch.no_grad():
        for start in range(0, len(index), chunk):
            part = np.asarray(index[start : start + chunk])
            parts.append(policy.planner.encode({key: source.images(key, part) for key in policy.config.image_keys}))
    return torch.cat(parts)


def latent_plans(policy: Any, source: FrameSource, index: np.ndarray, goal: np.ndarray) -> Any:
    """Latent plans (N, D) for current frames `index` and goal frames `goal` (absolute indices)."""
    import torch

    effector = torch.from_numpy(source.effector(index))
    with torch.no_grad():
        return policy.planner.plan(encode_frames(policy, source, index), encode_frames(policy, source, goal), effector)


def default_horizon(policy: Any) -> int:
    """The middle of the planner's training goal-horizon range, in frames of its training data."""
    return (policy.config.goal_horizon_min + policy.config.goal_horizon_max) // 2
