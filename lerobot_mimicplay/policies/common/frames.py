"""Episode-aware random access to a LeRobotDataset on disk, for what LeRobot's loader cannot give.

LeRobot's `resolve_delta_timestamps` applies ONE list of frame offsets to every `observation.*`
key. MimicPlay needs, per sample, a goal frame a *random* H steps ahead (H ~ U[min, max]) and a
10-point future effector trajectory. Expressing either through delta indices would decode every
camera at every offset (11+ image decodes per camera per sample for the trajectory alone, and no
fixed offset list can express a random H). Instead the policy reads them itself by absolute frame
index, from the sample's `index`/`episode_index` that LeRobot's batch carries:

- low-dimensional columns (effector position and validity) are loaded once into memory (a few
  bytes per frame), so the trajectory target costs an array gather;
- goal images are decoded for exactly the frames and cameras needed (one frame per planner view).

Frames come out as float32 (N, 3, H, W) in [0, 1], exactly as lerobot-train feeds cameras to the
policy (uint8 / 255), so features computed from them match features of loader-delivered frames.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from lerobot_mimicplay.hub import require_local_dataset


def _column_as_array(hf_dataset, key: str) -> np.ndarray:
    """A numeric column as a dense float32 array (N, D), without going through Python objects."""
    column = hf_dataset.data.column(key).combine_chunks()
    if hasattr(column, "flatten") and hasattr(column.type, "value_type"):
        values = column.flatten().to_numpy(zero_copy_only=False)
        return values.reshape(len(column), -1).astype(np.float32)
    return column.to_numpy(zero_copy_only=False).reshape(len(column), -1).astype(np.float32)


def torchcodec_loads() -> bool:
    """Whether LeRobot can decode with torchcodec here: it needs FFmpeg's shared libraries, without
    which LeRobot falls back to PyAV (the same frames, slower; `tools/ensure_ffmpeg.sh`)."""
    try:
        import torchcodec.decoders  # noqa: F401
    except (ImportError, OSError, RuntimeError):
        return False
    return True


class DatasetFrames:
    """Random access by *absolute* frame index to one LeRobotDataset folder.

    Args:
        root: the dataset folder (the one with `meta/info.json`).
        repo_id: LeRobot's name for it; any local name works offline.
        lowdim_keys: numeric columns to keep in memory (e.g. effector position / validity).
        video_backend: LeRobot's decoder choice (None = LeRobot's default).
    """

    def __init__(
        self,
        root: str | Path,
        repo_id: str | None = None,
        lowdim_keys: tuple[str, ...] = (),
        video_backend: str | None = None,
        tolerance_s: float = 1e-4,
    ) -> None:
        from lerobot.datasets import LeRobotDataset

        repo_id = repo_id or f"local/{Path(root).name}"
        self.root = require_local_dataset(repo_id, root)
        self.dataset = LeRobotDataset(
            repo_id, root=self.root, video_backend=video_backend, return_uint8=True, tolerance_s=tolerance_s
        )
        self.meta = self.dataset.meta
        self._video_backend = self.dataset._video_backend
        self._tolerance_s = tolerance_s
        hf = self.dataset.hf_dataset
        absolute = _column_as_array(hf, "index")[:, 0].astype(np.int64)
        self.num_frames = len(absolute)
        self._row_of_index = np.full(int(absolute.max()) + 1, -1, dtype=np.int64)
        self._row_of_index[absolute] = np.arange(len(absolute))
        self._index_of_row = absolute
        self._timestamps = _column_as_array(hf, "timestamp")[:, 0]
        self._episode_of_row = _column_as_array(hf, "episode_index")[:, 0].astype(np.int64)
        episodes = self.meta.episodes
        self._episode_start = np.asarray(episodes["dataset_from_index"], dtype=np.int64)
        self._episode_end = np.asarray(episodes["dataset_to_index"], dtype=np.int64)
        self._episode_tasks = [[str(task) for task in tasks] for tasks in episodes["tasks"]]
        missing = [key for key in lowdim_keys if key not in hf.column_names]
        if missing:
            raise KeyError(
                f"Dataset '{self.root}' has no column(s) {missing}; its columns are {hf.column_names}. "
                "See docs/architecture.md for the MimicPlay schema."
            )
        self._lowdim = {key: torch.from_numpy(_column_as_array(hf, key)) for key in lowdim_keys}

    # ----------------------------------------------------------------------------------------- rows
    @property
    def index_capacity(self) -> int:
        """One more than the largest absolute frame index (size of a table keyed by frame index)."""
        return len(self._row_of_index)

    def has_lowdim(self, key: str) -> bool:
        return key in self._lowdim

    def rows(self, absolute_index: Tensor) -> np.ndarray:
        index = np.asarray(absolute_index.detach().cpu(), dtype=np.int64).reshape(-1)
        if index.size and (index.min() < 0 or index.max() >= len(self._row_of_index)):
            raise IndexError(f"Frame index out of range for dataset '{self.root}' ({self.num_frames} frames).")
        rows = self._row_of_index[index]
        if (rows < 0).any():
            raise IndexError(f"Some frame indices are not in dataset '{self.root}'.")
        return rows

    def episode_bounds(self, episode_index: Tensor) -> tuple[Tensor, Tensor]:
        """(first, one-past-last) absolute frame index of each episode, as int64 tensors."""
        episodes = np.asarray(episode_index.detach().cpu(), dtype=np.int64).reshape(-1)
        return torch.from_numpy(self._episode_start[episodes]), torch.from_numpy(self._episode_end[episodes])

    def frame_tasks(self, absolute_index: Tensor) -> list[list[str]]:
        """The task strings of each frame's episode (meta/episodes' `tasks`), for a 1-D index."""
        episodes = self._episode_of_row[self.rows(absolute_index)]
        return [self._episode_tasks[int(e)] for e in episodes]

    def lowdim(self, key: str, absolute_index: Tensor) -> Tensor:
        """Rows of an in-memory column for any-shaped index tensor: shape (*index.shape, D)."""
        rows = torch.from_numpy(self.rows(absolute_index))
        return self._lowdim[key][rows].reshape(*absolute_index.shape, -1)

    def random_indices(self, count: int, generator: torch.Generator | None = None) -> Tensor:
        """`count` absolute frame indices drawn uniformly over the whole dataset."""
        rows = torch.randint(0, self.num_frames, (count,), generator=generator)
        return torch.from_numpy(self._index_of_row[rows.numpy()])

    # --------------------------------------------------------------------------------------- images
    def images(self, key: str, absolute_index: Tensor) -> Tensor:
        """Frames of camera `key` at absolute indices (N,), float32 (N, 3, H, W) in [0, 1]."""
        if key not in self.meta.camera_keys:
            raise KeyError(f"Dataset '{self.root}' has no camera '{key}'; cameras: {self.meta.camera_keys}.")
        rows = self.rows(absolute_index)
        if key in self.meta.video_keys:
            return self._decode_video(key, rows)
        column = self.dataset.hf_dataset.select_columns([key])
        frames = column[rows.tolist()][key]
        return torch.stack([frame.float() for frame in frames])

    def _decode_video(self, key: str, rows: np.ndarray) -> Tensor:
        """Decode the frames of `rows`, one decoder call per run of nearby frames.

        LeRobot's decoders read every frame between the first and the last requested timestamp of a
        call, so frames far apart (random goals of one episode) are decoded in separate calls; only
        frames within `VIDEO_RUN_GAP_S` of each other share one (e.g. a window's consecutive frames).
        """
        from lerobot.datasets.video_utils import decode_video_frames

        out: list[Tensor | None] = [None] * len(rows)
        by_episode: dict[int, list[int]] = defaultdict(list)
        for position, row in enumerate(rows):
            by_episode[int(self._episode_of_row[row])].append(position)
        for episode, positions in by_episode.items():
            offset = self.meta.episodes[episode][f"videos/{key}/from_timestamp"]
            path = self.root / self.meta.get_video_file_path(episode, key)
            unique_rows = sorted({int(rows[p]) for p in positions}, key=lambda r: self._timestamps[r])
            frame_of_row: dict[int, Tensor] = {}
            for run in _runs(unique_rows, lambda r: float(self._timestamps[r]), VIDEO_RUN_GAP_S):
                stamps = video_timestamps(offset, self._timestamps[run])
                decoded = decode_video_frames(path, stamps, self._tolerance_s, self._video_backend, return_uint8=True)
                frame_of_row.update({row: decoded[i] for i, row in enumerate(run)})
            for p in positions:
                out[p] = frame_of_row[int(rows[p])]
        return torch.stack(out).float() / 255.0  # type: ignore[arg-type]


VIDEO_RUN_GAP_S = 0.25  # frames closer than this are decoded in one call (cheaper than two seeks)


def video_timestamps(offset: float, timestamps: np.ndarray) -> list[float]:
    """Times in a (possibly concatenated) video file of frames at episode `timestamps`, in float64.

    The dataset stores timestamps as float32. Added to a file offset of a few hundred seconds in
    float32, they land a float32 step (1.2e-4 s past 1024 s) away from the frame, which is more than
    LeRobot's 1e-4 s decoding tolerance. So both are widened before they are added.
    """
    return [float(offset) + float(t) for t in np.asarray(timestamps, dtype=np.float64).reshape(-1)]


def _runs(items: list[int], time_of, max_gap: float) -> list[list[int]]:
    """Split time-sorted `items` where consecutive times are more than `max_gap` apart."""
    runs: list[list[int]] = []
    for item in items:
        if runs and time_of(item) - time_of(runs[-1][-1]) <= max_gap:
            runs[-1].append(item)
        else:
            runs.append([item])
    return runs


def sample_goal_indices(
    index: Tensor, episode_end: Tensor, horizon_min: int, horizon_max: int, generator: torch.Generator | None = None
) -> Tensor:
    """Goal = the frame H ~ U[horizon_min, horizon_max] steps ahead, clamped to the episode's last
    frame (the paper's "frame H steps after the current time step in the demonstration")."""
    horizon = torch.randint(horizon_min, horizon_max + 1, index.shape, generator=generator)
    return torch.minimum(index.cpu() + horizon, episode_end.cpu() - 1)


def future_indices(index: Tensor, episode_end: Tensor, points: int, stride: int) -> tuple[Tensor, Tensor]:
    """Indices of the `points` future frames `stride` apart, clamped to the episode, and a mask that
    is False where the unclamped index ran past the episode's end."""
    offsets = torch.arange(1, points + 1, dtype=torch.int64) * stride
    wanted = index.cpu()[:, None] + offsets[None, :]
    inside = wanted < episode_end.cpu()[:, None]
    return torch.minimum(wanted, episode_end.cpu()[:, None] - 1), inside
