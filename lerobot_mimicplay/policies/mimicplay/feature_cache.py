"""Reuse of the frozen planner's image features during stage-2 training.

Stage 2 needs a latent plan at every step of every T-step window, i.e. planner features of T
frames per view plus the goal frames. Consecutive windows overlap in T - 1 frames and goal frames
recur, so the same frame is encoded again and again although the frozen encoders give the same
output each time. `FrameFeatureCache` stores per-frame view features keyed by absolute frame index
of one dataset; a training step encodes only frames never seen before.

Valid because the planner is frozen and in eval mode (no dropout, fixed BatchNorm statistics) and
the planner's views are not augmented; with `--dataset.image_transforms.enable=true` use
`planner_feature_reuse=batch` (or `none`), since augmented views differ from step to step.

A cache lives in memory, so a run resumed from a checkpoint would encode every frame again (~20
min of CPU per resume on the study's data here). With `persist_feature_caches` the caches are
written beside each LeRobot checkpoint (`checkpoints/NNNNNN/feature_cache/`, not inside
`pretrained_model`, so an exported or uploaded model is unchanged) and read back on `--resume`;
the policy checks a few stored frames against a fresh encoding before it trusts the file.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from lerobot.utils.constants import CHECKPOINTS_DIR, PRETRAINED_MODEL_DIR
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file
from torch import Tensor

CACHE_FOLDER = "feature_cache"
CACHE_FORMAT = "1"


def cache_metadata(source: str, capacity: int, views: int, dim: int) -> dict[str, str]:
    """What a cache file says it was made for: the dataset folder and the cache's shape."""
    return {"format": CACHE_FORMAT, "source": source, "capacity": str(capacity), "views": str(views), "dim": str(dim)}


def checkpoint_cache_folder(pretrained_dir: str | Path) -> Path | None:
    """`checkpoints/NNNNNN/feature_cache` for a training checkpoint's `pretrained_model` folder;
    None for any other folder (a model saved or copied elsewhere carries no caches)."""
    pretrained_dir = Path(pretrained_dir)
    if pretrained_dir.name != PRETRAINED_MODEL_DIR or pretrained_dir.parent.parent.name != CHECKPOINTS_DIR:
        return None
    return pretrained_dir.parent / CACHE_FOLDER


def first_positions(frames: Tensor) -> dict[int, int]:
    """Each frame index's first position in `frames` (flattened): where a cache miss can take the
    frame's image from a batch whose windows already hold it, instead of decoding it again."""
    positions: dict[int, int] = {}
    for position, frame in enumerate(frames.flatten().tolist()):
        positions.setdefault(frame, position)
    return positions


class FrameFeatureCache:
    """Dense per-frame store: `features[i]` is valid where `filled[i]`."""

    def __init__(self, capacity: int, views: int, dim: int, device: torch.device | str = "cpu") -> None:
        self.features = torch.zeros(capacity, views, dim, device=device)
        self.filled = torch.zeros(capacity, dtype=torch.bool, device=device)
        self.hits = 0
        self.misses = 0

    def missing(self, index: Tensor) -> Tensor:
        """The unique indices among `index` that have no features yet."""
        unique = torch.unique(index)
        return unique[~self.filled[unique.to(self.filled.device)].cpu()]

    def store(self, index: Tensor, features: Tensor) -> None:
        index = index.to(self.features.device)
        self.features[index] = features.to(self.features.device, self.features.dtype)
        self.filled[index] = True

    def lookup(self, index: Tensor) -> Tensor:
        index = index.to(self.features.device)
        if not bool(self.filled[index].all()):
            raise KeyError("FrameFeatureCache.lookup of frames that were never stored.")
        return self.features[index]

    def count(self, requested: int, encoded: int) -> None:
        self.hits += requested - encoded
        self.misses += encoded

    def stored_index(self) -> Tensor:
        """The frame indices that have features, ascending."""
        return self.filled.nonzero().flatten().cpu()

    def save(self, path: Path, source: str) -> None:
        """Write the stored frames' features for the dataset folder `source`; atomically (a new
        file replaces the old one whole), so an interrupted save leaves the previous file."""
        index = self.stored_index()
        metadata = cache_metadata(source, *self.features.shape)
        partial = path.with_name(path.name + ".partial")
        save_file({"index": index, "features": self.features[index.to(self.features.device)].cpu().contiguous()}, str(partial), metadata)
        os.replace(partial, path)

    @classmethod
    def load(
        cls, path: Path, capacity: int, views: int, dim: int, source: str, device: torch.device | str = "cpu"
    ) -> tuple[FrameFeatureCache | None, str]:
        """The cache saved at `path` if it was made for this dataset folder and shape, else None;
        and a sentence saying which (for the log)."""
        if not path.is_file():
            return None, f"no cache file {path}"
        try:
            with safe_open(str(path), framework="pt") as file:
                metadata = file.metadata() or {}
                wanted = cache_metadata(source, capacity, views, dim)
                differing = {k: (metadata.get(k), v) for k, v in wanted.items() if metadata.get(k) != v}
                if differing:
                    found = ", ".join(f"{k} {got!r} (this run: {want!r})" for k, (got, want) in differing.items())
                    return None, f"{path} was made for another dataset or model: {found}"
                index, features = file.get_tensor("index").long(), file.get_tensor("features")
        except (OSError, SafetensorError) as err:  # unreadable: encode again rather than stop the run
            return None, f"{path} cannot be read ({err})"
        cache = cls(capacity, views, dim, device)
        cache.store(index, features)
        return cache, f"{len(index)} of {capacity} frames' features read from {path}"
