"""Reuse of the frozen planner's image features during stage-2 training.

Stage 2 needs a latent plan at every step of every T-step window, i.e. planner features of T
frames per view plus the goal frames. Consecutive windows overlap in T - 1 frames and goal frames
recur, so the same frame is encoded again and again although the frozen encoders give the same
output each time. `FrameFeatureCache` stores per-frame view features keyed by absolute frame index
of one dataset; a training step encodes only frames never seen before.

Valid because the planner is frozen and in eval mode (no dropout, fixed BatchNorm statistics) and
the planner's views are not augmented; with `--dataset.image_transforms.enable=true` use
`planner_feature_reuse=batch` (or `none`), since augmented views differ from step to step.
"""

from __future__ import annotations

import torch
from torch import Tensor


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
